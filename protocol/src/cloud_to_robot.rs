//! What the cloud sends: acknowledgements and the model manifest.

use crate::codec::{Invalid, Message, encode_unchecked};
use crate::floorplan::FloorplanId;
use crate::keys::validate_name;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The cloud's answer to pseudolabel frames of one robot incarnation (key
/// `robot/<robot>/ack`): which are on disk (stored now or before) and which it will never
/// store, with why. It names frames, not a prefix, so one frame that is refused or lost never
/// holds back the acks of the frames after it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Ack {
    pub schema: u16,
    pub robot: String,
    /// The robot's incarnation the frames came from (0: not known, the frame did not decode).
    pub incarnation: u64,
    /// Inclusive ranges `[first, last]` of stored sequence numbers.
    pub stored: Vec<[u64; 2]>,
    /// Frames refused for good: the robot moves them to its dead letters.
    pub refused: Vec<Refusal>,
    /// ed25519 signature by the cloud key over [`Ack::signed_bytes`]: an ack makes a robot
    /// delete frames, so one from anyone but the cloud must not count. Empty: unsigned.
    #[serde(with = "serde_bytes", default)]
    pub signature: Vec<u8>,
}

/// A frame the cloud will never store, and why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Refusal {
    pub seq: u64,
    pub reason: String,
}

impl Ack {
    /// At most this many ranges and refusals in one ack.
    pub const MAX_ENTRIES: usize = 64;
    /// Refusal reasons are cut to this many bytes.
    pub const MAX_REASON_BYTES: usize = 512;

    /// Frame `seq` is stored.
    pub fn stored(robot: &str, incarnation: u64, seq: u64) -> Ack {
        Ack {
            schema: crate::codec::WIRE_SCHEMA,
            robot: robot.into(),
            incarnation,
            stored: vec![[seq, seq]],
            refused: Vec::new(),
            signature: Vec::new(),
        }
    }

    /// Frame `seq` is refused for `reason` (cut to [`Ack::MAX_REASON_BYTES`]).
    pub fn refused(robot: &str, incarnation: u64, seq: u64, reason: &str) -> Ack {
        let mut end = reason.len().min(Ack::MAX_REASON_BYTES);
        while !reason.is_char_boundary(end) {
            end -= 1;
        }
        Ack {
            schema: crate::codec::WIRE_SCHEMA,
            robot: robot.into(),
            incarnation,
            stored: Vec::new(),
            refused: vec![Refusal { seq, reason: reason[..end].into() }],
            signature: Vec::new(),
        }
    }

    /// The bytes the signature covers: the ack's CBOR with the signature left empty.
    pub fn signed_bytes(&self) -> Vec<u8> {
        encode_unchecked(&Ack { signature: Vec::new(), ..self.clone() })
    }
}

impl Message for Ack {
    const NAME: &'static str = "ack";
    const MAX_BYTES: usize = 64 << 10;
    fn schema(&self) -> u16 {
        self.schema
    }
    fn validate(&self) -> Result<(), Invalid> {
        validate_name("robot", &self.robot).map_err(|e| Invalid(e.to_string()))?;
        if self.stored.len() > Ack::MAX_ENTRIES || self.refused.len() > Ack::MAX_ENTRIES {
            return Err(Invalid(format!("more than {} ranges or refusals", Ack::MAX_ENTRIES)));
        }
        if self.stored.iter().any(|[first, last]| *first == 0 || first > last) {
            return Err(Invalid("a stored range is empty or starts at 0".into()));
        }
        if self.refused.iter().any(|r| r.seq == 0 || r.reason.len() > Ack::MAX_REASON_BYTES) {
            return Err(Invalid("a refusal names seq 0 or has an over-long reason".into()));
        }
        if !self.signature.is_empty() && self.signature.len() != 64 {
            return Err(Invalid(format!("signature has {} bytes, ed25519 needs 64", self.signature.len())));
        }
        Ok(())
    }
}

/// The newest model of the fleet (key `model/manifest`); the weights themselves are fetched
/// from `model/weights/<version>` and must hash to `weights_sha256`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelManifest {
    pub schema: u16,
    /// The fleet this version is for (`fleet.name`): a robot of another fleet refuses it, even
    /// one that trusts the same key. Empty in manifests of before it, which robots refuse.
    #[serde(default)]
    pub fleet: String,
    pub version: u64,
    pub parent: Option<u64>,
    /// When the cloud signed it (issue time), nanoseconds since the Unix epoch.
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
        if !self.fleet.is_empty() {
            validate_name("fleet", &self.fleet).map_err(|e| Invalid(e.to_string()))?;
        }
        Ok(())
    }
}
