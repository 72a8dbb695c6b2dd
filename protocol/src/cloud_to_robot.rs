//! What the cloud sends: acknowledgements and the model manifest.

use crate::codec::{Invalid, Message, encode_unchecked};
use crate::floorplan::FloorplanId;
use crate::keys::validate_name;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// "Every frame of `robot` up to and including `highest_contiguous_seq` is on disk" (key
/// `robot/<robot>/ack`). 0 means none yet, since sequence numbers start at 1.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Ack {
    pub schema: u16,
    pub robot: String,
    pub highest_contiguous_seq: u64,
}

impl Message for Ack {
    const NAME: &'static str = "ack";
    const MAX_BYTES: usize = 4 << 10;
    fn schema(&self) -> u16 {
        self.schema
    }
    fn validate(&self) -> Result<(), Invalid> {
        validate_name("robot", &self.robot).map_err(|e| Invalid(e.to_string()))
    }
}

/// The newest model of the fleet (key `model/manifest`); the weights themselves are fetched
/// from `model/weights/<version>` and must hash to `weights_sha256`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelManifest {
    pub schema: u16,
    pub version: u64,
    pub parent: Option<u64>,
    pub created_ns: u64,
    /// Network name and shape, e.g. `fast-scnn-gn/2`; a robot refuses any other.
    pub architecture: String,
    pub input_height: u32,
    pub input_width: u32,
    pub parameter_count: u64,
    /// Hex SHA-256 of the weight bundle bytes.
    pub weights_sha256: String,
    pub weights_bytes: u64,
    /// The buildings (tasks) this version has been trained on, in order.
    pub floorplans: Vec<FloorplanId>,
    /// Continual-learning strategy, e.g. `replay`.
    pub strategy: String,
    /// Hold-out figures, e.g. `"<floorplan>/miou_pseudo" -> 0.81`.
    pub metrics: BTreeMap<String, f64>,
    /// ed25519 signature by the cloud key over [`ModelManifest::signed_bytes`].
    #[serde(with = "serde_bytes")]
    pub signature: Vec<u8>,
}

impl ModelManifest {
    /// The bytes the signature covers: the manifest's CBOR with the signature left empty. They
    /// include the weights' hash, so signing the manifest signs the weights.
    pub fn signed_bytes(&self) -> Vec<u8> {
        let unsigned = ModelManifest { signature: Vec::new(), ..self.clone() };
        encode_unchecked(&unsigned)
    }
}

impl Message for ModelManifest {
    const NAME: &'static str = "model manifest";
    const MAX_BYTES: usize = 1 << 20;
    fn schema(&self) -> u16 {
        self.schema
    }
    fn validate(&self) -> Result<(), Invalid> {
        let is_hex = |s: &str| s.len() == 64 && s.bytes().all(|b| b.is_ascii_hexdigit());
        if !is_hex(&self.weights_sha256) {
            return Err(Invalid("weights_sha256 is not 64 hex digits".into()));
        }
        if self.signature.len() != 64 {
            return Err(Invalid(format!("signature has {} bytes, ed25519 needs 64", self.signature.len())));
        }
        if self.version == 0 || self.parent.is_some_and(|p| p >= self.version) {
            return Err(Invalid("version must be positive and newer than its parent".into()));
        }
        if self.metrics.values().any(|v| !v.is_finite()) {
            return Err(Invalid("metrics must be finite".into()));
        }
        Ok(())
    }
}
