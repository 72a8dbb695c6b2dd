//! Model updates on the robot: a weight bundle is loaded only when its manifest's signature
//! checks out with the cloud's key, the bytes hash to the signed sha256, the architecture is
//! this build's and every tensor is finite. The slot keeps the model before it for rollback.

use crate::segmenter::ModelSegmenter;
use crate::sensors::CameraImage;
use ed25519_dalek::{Signature, VerifyingKey};
use planloc_model::{IouAccumulator, ModelError};
use planloc_protocol::ModelManifest;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

#[derive(Debug, thiserror::Error)]
pub enum Refused {
    #[error("version {version}: the signature does not verify with the cloud's key")]
    BadSignature { version: u64 },
    #[error("version {version}: architecture {found:?}, this robot runs {expected:?}")]
    WrongArchitecture { version: u64, found: String, expected: String },
    #[error("version {version}: the bundle's sha256 is {found}, the signed manifest says {expected}")]
    HashMismatch { version: u64, found: String, expected: String },
    #[error("version {version}: the weights do not load: {source}")]
    Weights {
        version: u64,
        #[source]
        source: planloc_model::ModelError,
    },
    #[error("version {version}: not newer than the running version {running}")]
    NotNewer { version: u64, running: u64 },
    #[error("version {version}: mIoU {new:.3} on recent pseudolabels against {current:.3} for the running model")]
    Gate { version: u64, new: f64, current: f64 },
}

#[derive(Debug, thiserror::Error)]
pub enum KeyFileError {
    #[error("cloud public key {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cloud public key {path} is not 64 hex digits of an ed25519 public key")]
    Malformed { path: PathBuf },
}

/// Reads the cloud's public key: 64 hex digits in a text file (what the cloud writes beside
/// its signing key as `<key>.pub`).
pub fn read_public_key(path: &Path) -> Result<VerifyingKey, KeyFileError> {
    let text = std::fs::read_to_string(path).map_err(|source| KeyFileError::Io { path: path.into(), source })?;
    let malformed = || KeyFileError::Malformed { path: path.into() };
    let bytes: [u8; 32] = hex::decode(text.trim()).ok().and_then(|b| b.try_into().ok()).ok_or_else(malformed)?;
    VerifyingKey::from_bytes(&bytes).map_err(|_| malformed())
}

/// Whether the manifest is signed by `cloud_key` (before any weights are fetched).
pub fn check_manifest(manifest: &ModelManifest, cloud_key: &VerifyingKey) -> Result<(), Refused> {
    let signed = Signature::from_slice(&manifest.signature)
        .is_ok_and(|signature| cloud_key.verify_strict(&manifest.signed_bytes(), &signature).is_ok());
    if !signed {
        return Err(Refused::BadSignature { version: manifest.version });
    }
    if manifest.architecture != planloc_model::ARCHITECTURE {
        return Err(Refused::WrongArchitecture {
            version: manifest.version,
            found: manifest.architecture.clone(),
            expected: planloc_model::ARCHITECTURE.into(),
        });
    }
    Ok(())
}

/// Checks a fetched bundle against its (already checked) manifest and loads it.
pub fn load_bundle(manifest: &ModelManifest, weights: &[u8]) -> Result<ModelSegmenter, Refused> {
    let version = manifest.version;
    let found = hex::encode(Sha256::digest(weights));
    if found != manifest.weights_sha256 {
        return Err(Refused::HashMismatch { version, found, expected: manifest.weights_sha256.clone() });
    }
    // from_bytes checks the architecture in the file, the record hash and finite tensors.
    ModelSegmenter::from_bytes(weights).map_err(|source| Refused::Weights { version, source })
}

/// One of the robot's own recent pseudolabelled images, kept for the model gate.
#[derive(Debug, Clone)]
pub struct GateFrame {
    pub image: CameraImage,
    /// 0 background, 1 foreground, 255 ignore, at the image's size.
    pub labels: Vec<u8>,
}

/// mIoU of `segmenter` against the pseudolabels of `frames` (pixels labelled 255 do not count);
/// `None` if no pixel is labelled. The images run in batches of three, as the cameras do.
pub fn miou_on_frames(segmenter: &ModelSegmenter, frames: &[GateFrame]) -> Result<Option<f64>, ModelError> {
    let mut iou = IouAccumulator::new(2);
    for batch in frames.chunks(3) {
        let images: Vec<Option<CameraImage>> = batch.iter().map(|f| Some(f.image.clone())).collect();
        for (mask, frame) in segmenter.segment(&images)?.into_iter().zip(batch) {
            if let Some(mask) = mask
                && mask.len() == frame.labels.len()
            {
                iou.update(&mask, &frame.labels, None);
            }
        }
    }
    Ok(iou.miou())
}

/// The model gate: refuses `new` if its mIoU on the robot's recent pseudolabels is more than
/// `max_miou_drop` below the running model's. Nothing to compare (no running model, no
/// labelled pixels) lets it through. Returns both scores when it compared.
pub fn gate(
    version: u64,
    new: &ModelSegmenter,
    current: Option<&ModelSegmenter>,
    frames: &[GateFrame],
    max_miou_drop: f64,
) -> Result<Option<(f64, f64)>, Refused> {
    let Some(current) = current else { return Ok(None) };
    let score = |s: &ModelSegmenter| miou_on_frames(s, frames).map_err(|source| Refused::Weights { version, source });
    let (Some(new), Some(current)) = (score(new)?, score(current)?) else { return Ok(None) };
    if new < current - max_miou_drop {
        return Err(Refused::Gate { version, new, current });
    }
    Ok(Some((new, current)))
}

/// A model the robot runs: the cloud's version number, or `None` for its initial local model.
#[derive(Debug, Clone)]
pub struct Installed {
    pub version: Option<u64>,
    pub segmenter: Arc<ModelSegmenter>,
}

/// The running model and the one before it. The pipeline takes the current model once per
/// frame, so a swap never interrupts a frame.
#[derive(Debug, Default)]
pub struct ModelSlot {
    state: Mutex<SlotState>,
}

#[derive(Debug, Default)]
struct SlotState {
    current: Option<Installed>,
    /// What ran before the last install (`Some(None)`: no model), until rolled back to.
    previous: Option<Option<Installed>>,
}

impl ModelSlot {
    pub fn new(initial: Option<Installed>) -> ModelSlot {
        ModelSlot { state: Mutex::new(SlotState { current: initial, previous: None }) }
    }

    pub fn current(&self) -> Option<Installed> {
        self.lock().current.clone()
    }

    pub fn version(&self) -> Option<u64> {
        self.lock().current.as_ref().and_then(|m| m.version)
    }

    /// Runs `model`, keeping the running one to roll back to.
    pub fn install(&self, model: Installed) {
        let mut state = self.lock();
        let previous = state.current.replace(model);
        state.previous = Some(previous);
    }

    /// Goes back to what ran before the last install; false if nothing was installed since.
    pub fn rollback(&self) -> bool {
        let mut state = self.lock();
        match state.previous.take() {
            Some(previous) => {
                state.current = previous;
                true
            }
            None => false,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, SlotState> {
        // A panic elsewhere while holding the lock leaves valid data: two Option<Arc>s.
        self.state.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }
}
