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
    #[error("version {version}: signed for fleet {found:?}, this robot is in fleet {expected:?}")]
    OtherFleet { version: u64, found: String, expected: String },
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

#[derive(Debug, thiserror::Error)]
pub enum VersionFileError {
    #[error("model version file {path}: {action} failed: {source}")]
    Io {
        path: PathBuf,
        action: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("model version file {path}: writing failed: {source}")]
    Write {
        path: PathBuf,
        #[source]
        source: Box<crate::outbox::OutboxError>,
    },
    #[error("model version file {path} holds {content:?}, not a version number; restore or delete it")]
    Malformed { path: PathBuf, content: String },
}

/// The highest model version a robot verified and installed, in a file of its own (written to
/// a temporary name, synced, renamed, the folder synced), so it survives restarts and power
/// loss. Versions only grow (a rollback is a new version), so an older one is a replay.
#[derive(Debug)]
pub struct HighestVersion {
    path: PathBuf,
    version: u64,
}

impl HighestVersion {
    /// Reads `path` (0 if it does not exist yet).
    pub fn open(path: &Path) -> Result<HighestVersion, VersionFileError> {
        let io = |action| move |source| VersionFileError::Io { path: path.into(), action, source };
        let version = match std::fs::read_to_string(path) {
            Ok(text) => text.trim().parse().map_err(|_| VersionFileError::Malformed {
                path: path.into(),
                content: text.chars().take(40).collect(),
            })?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => 0,
            Err(e) => return Err(io("read")(e)),
        };
        Ok(HighestVersion { path: path.into(), version })
    }

    pub fn version(&self) -> u64 {
        self.version
    }

    /// Records `version` if it is higher, durably, before the robot runs it.
    pub fn raise(&mut self, version: u64) -> Result<(), VersionFileError> {
        if version <= self.version {
            return Ok(());
        }
        let folder = self.path.parent().unwrap_or(Path::new("."));
        std::fs::create_dir_all(folder).map_err(|source| VersionFileError::Io {
            path: self.path.clone(),
            action: "create folder",
            source,
        })?;
        crate::outbox::write_atomically(&self.path, version.to_string().as_bytes())
            .map_err(|e| VersionFileError::Write { path: self.path.clone(), source: Box::new(e) })?;
        self.version = version;
        Ok(())
    }
}

/// What to make of a burst of announcements.
#[derive(Debug)]
pub struct Choice<T> {
    /// The manifest to try (and when it arrived), if any.
    pub chosen: Option<(ModelManifest, T)>,
    /// Manifests refused for their signature, with why.
    pub refused: Vec<(u64, T, String)>,
}

/// Which of a burst of announcements (manifest, when it arrived) to try: the highest version
/// whose signature checks, if it is newer than the `running` one and not older than the
/// `highest` this robot ever ran. Signatures are checked on every one before any is dropped,
/// so a forged high version cannot push a real one out. With no key, none is verified and the
/// highest is chosen, to be refused with that reason.
pub fn choose_manifest<T>(
    burst: Vec<(ModelManifest, T)>,
    cloud_key: Option<&VerifyingKey>,
    fleet: &str,
    running: Option<u64>,
    highest: u64,
    robot: &str,
) -> Choice<T> {
    let Some(key) = cloud_key else {
        return Choice { chosen: burst.into_iter().max_by_key(|(m, _)| m.version), refused: Vec::new() };
    };
    let (mut signed, mut refused) = (Vec::new(), Vec::new());
    for (manifest, at) in burst {
        match check_manifest(&manifest, key, fleet) {
            Ok(()) => signed.push((manifest, at)),
            Err(e) => refused.push((manifest.version, at, e.to_string())),
        }
    }
    let chosen = signed.into_iter().max_by_key(|(m, _)| m.version).filter(|(manifest, _)| {
        if running.is_some_and(|running| manifest.version <= running) {
            return false;
        }
        if manifest.version < highest {
            tracing::warn!(
                "{robot}: model version {} refused: this robot ran version {highest} before (versions only grow; \
                 a rollback is a new version)",
                manifest.version
            );
            return false;
        }
        true
    });
    Choice { chosen, refused }
}

/// Reads the cloud's public key: 64 hex digits in a text file (what the cloud writes beside
/// its signing key as `<key>.pub`).
pub fn read_public_key(path: &Path) -> Result<VerifyingKey, KeyFileError> {
    let text = std::fs::read_to_string(path).map_err(|source| KeyFileError::Io { path: path.into(), source })?;
    let malformed = || KeyFileError::Malformed { path: path.into() };
    let bytes: [u8; 32] = hex::decode(text.trim()).ok().and_then(|b| b.try_into().ok()).ok_or_else(malformed)?;
    // A weak (small-order) key, all zeros for one, verifies nothing the cloud signs: the robot
    // would never update, silently.
    VerifyingKey::from_bytes(&bytes).ok().filter(|key| !key.is_weak()).ok_or_else(malformed)
}

/// Whether the manifest is signed by `cloud_key`, for this `fleet`, for this network (before any
/// weights are fetched).
pub fn check_manifest(manifest: &ModelManifest, cloud_key: &VerifyingKey, fleet: &str) -> Result<(), Refused> {
    let signed = Signature::from_slice(&manifest.signature)
        .is_ok_and(|signature| cloud_key.verify_strict(&manifest.signed_bytes(), &signature).is_ok());
    if !signed {
        return Err(Refused::BadSignature { version: manifest.version });
    }
    // The fleet is signed: a version of another fleet that shares the key is not for this one.
    if manifest.fleet != fleet {
        return Err(Refused::OtherFleet {
            version: manifest.version,
            found: manifest.fleet.clone(),
            expected: fleet.to_owned(),
        });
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

#[cfg(test)]
mod tests {
    use super::*;
    use ed25519_dalek::{Signer, SigningKey};

    fn manifest(version: u64, signer: &SigningKey) -> ModelManifest {
        manifest_for("f", version, signer)
    }

    fn manifest_for(fleet: &str, version: u64, signer: &SigningKey) -> ModelManifest {
        let mut m = ModelManifest {
            schema: planloc_protocol::WIRE_SCHEMA,
            fleet: fleet.into(),
            version,
            parent: None,
            created_ns: version,
            architecture: planloc_model::ARCHITECTURE.into(),
            input_height: 64,
            input_width: 64,
            parameter_count: 1,
            weights_sha256: "0f".repeat(32),
            weights_bytes: 1,
            floorplans: Vec::new(),
            strategy: "replay".into(),
            metrics: Default::default(),
            signature: Vec::new(),
        };
        m.signature = signer.sign(&m.signed_bytes()).to_bytes().to_vec();
        m
    }

    #[test]
    fn a_forged_high_version_does_not_push_out_a_signed_one_and_older_ones_are_replays() {
        let (cloud, forger) = (SigningKey::from_bytes(&[7; 32]), SigningKey::from_bytes(&[8; 32]));
        let key = cloud.verifying_key();
        let versions = |burst: Vec<ModelManifest>, running, highest| {
            let burst = burst.into_iter().map(|m| (m, ())).collect();
            choose_manifest(burst, Some(&key), "f", running, highest, "r").chosen.map(|(m, ())| m.version)
        };
        assert_eq!(versions(vec![manifest(3, &cloud), manifest(99, &forger)], None, 0), Some(3));
        assert_eq!(versions(vec![manifest(99, &forger)], None, 0), None);
        let choice = choose_manifest(vec![(manifest(99, &forger), ())], Some(&key), "f", None, 0, "r");
        assert_eq!(choice.refused.len(), 1, "a refused manifest is reported");
        // After a restart (nothing running) the version it ran last is taken again, an older
        // one is not.
        assert_eq!(versions(vec![manifest(3, &cloud)], None, 3), Some(3));
        assert_eq!(versions(vec![manifest(1, &cloud)], None, 3), None);
        assert_eq!(versions(vec![manifest(3, &cloud)], Some(3), 3), None);
        assert_eq!(versions(vec![manifest(4, &cloud), manifest(2, &cloud)], Some(3), 3), Some(4));
    }

    #[test]
    fn a_version_signed_for_another_fleet_is_refused_even_with_the_same_key() {
        let cloud = SigningKey::from_bytes(&[7; 32]);
        let key = cloud.verifying_key();
        check_manifest(&manifest_for("f", 2, &cloud), &key, "f").unwrap();
        let other = check_manifest(&manifest_for("g", 2, &cloud), &key, "f");
        assert!(matches!(other, Err(Refused::OtherFleet { .. })), "{other:?}");
        // Renaming the fleet after signing breaks the signature.
        let mut renamed = manifest_for("g", 2, &cloud);
        renamed.fleet = "f".into();
        assert!(matches!(check_manifest(&renamed, &key, "f"), Err(Refused::BadSignature { .. })));
        // A burst: the other fleet's higher version does not displace this fleet's.
        let burst = vec![(manifest_for("f", 2, &cloud), ()), (manifest_for("g", 9, &cloud), ())];
        let choice = choose_manifest(burst, Some(&key), "f", None, 0, "r");
        assert_eq!(choice.chosen.map(|(m, ())| m.version), Some(2));
        assert_eq!(choice.refused.len(), 1);
    }

    #[test]
    fn the_highest_version_survives_a_restart_and_never_goes_down() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("robot").join("highest_model_version");
        let mut highest = HighestVersion::open(&path).unwrap();
        assert_eq!(highest.version(), 0);
        highest.raise(3).unwrap();
        highest.raise(2).unwrap();
        assert_eq!(HighestVersion::open(&path).unwrap().version(), 3);
        std::fs::write(&path, "three").unwrap();
        assert!(matches!(HighestVersion::open(&path), Err(VersionFileError::Malformed { .. })));
    }

    #[test]
    fn an_all_zero_public_key_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cloud.pub");
        std::fs::write(&path, "00".repeat(32)).unwrap();
        assert!(matches!(read_public_key(&path), Err(KeyFileError::Malformed { .. })));
        std::fs::write(&path, hex::encode(SigningKey::from_bytes(&[7; 32]).verifying_key().to_bytes())).unwrap();
        assert!(read_public_key(&path).is_ok());
    }
}
