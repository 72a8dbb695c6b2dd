//! The weight registry: every trained model is a version with its lineage (parent, floorplans,
//! strategy), hold-out metrics on every task, the SHA-256 of its weight file and an ed25519
//! signature by the cloud's key over its [`ModelManifest`] (the form the fleet is told about).
//!
//! On disk, one folder: `v00000007.weights` (the weight file as `planloc_model::to_bytes` writes
//! it) and `v00000007.json` (a [`RegistryEntry`]) per version, each written atomically (temporary
//! file, fsync, rename, fsync of the folder), weights first, so a version exists once its JSON
//! does. Versions only grow: a rollback publishes a *new* version carrying the earlier
//! version's weights (`rollback_of`), so robots, which take only newer versions, follow it, and
//! a replayed old manifest can never downgrade them.
//!
//! The signing key is a text file of 64 hex digits (the 32-byte ed25519 secret), mode 0600,
//! created on first start if missing, with the public key beside it in `<key>.pub` for
//! provisioning robots.

use std::collections::BTreeMap;
use std::io;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};

use ed25519_dalek::{Signature, Signer, SigningKey, VerifyingKey};
use planloc_model::FastScnn;
use planloc_protocol::{FloorplanId, Message, ModelManifest, WIRE_SCHEMA};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::fsutil::{lock_dir, write_atomically};

#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    #[error("signing key {path}: {action} failed: {source}")]
    Io {
        path: PathBuf,
        action: &'static str,
        #[source]
        source: io::Error,
    },
    #[error("signing key {path} is not 64 hex digits (a 32-byte ed25519 secret key)")]
    Malformed { path: PathBuf },
    #[error("signing key {path} is readable by others (mode {mode:o}); run `chmod 600 {path}`")]
    Permissions { path: PathBuf, mode: u32 },
    #[error(
        "signing key {path} is missing, but the registry {registry} holds {versions} versions signed with it: \
         restore the key from its backup; or, to sign from now on with a new key (every robot then needs the new \
         public key), start the cloud once with --new-signing-key"
    )]
    Lost { path: PathBuf, registry: PathBuf, versions: usize },
}

/// The cloud's ed25519 identity: it signs every model version.
#[derive(Clone)]
pub struct CloudKey {
    signing: SigningKey,
}

impl std::fmt::Debug for CloudKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CloudKey").field("public", &self.public_hex()).finish_non_exhaustive()
    }
}

impl CloudKey {
    /// The key of a cloud whose registry is `registry`: loaded from `path`; made there if there
    /// is none and the registry is empty (a new cloud) or `new_key` says so. A key that is
    /// missing while the registry holds versions it signed is an error, never silently
    /// replaced: robots would refuse every later version.
    pub fn for_registry(path: &Path, registry: &Path, new_key: bool) -> Result<Self, KeyError> {
        if path.exists() || new_key {
            return Self::load_or_generate(path);
        }
        let versions = std::fs::read_dir(registry)
            .map(|entries| {
                entries
                    .filter_map(Result::ok)
                    .filter(|e| e.file_name().to_str().is_some_and(|n| version_of(n).is_some() && n.ends_with(".json")))
                    .count()
            })
            .unwrap_or(0);
        if versions > 0 {
            return Err(KeyError::Lost { path: path.into(), registry: registry.into(), versions });
        }
        Self::load_or_generate(path)
    }

    /// Loads the key at `path`, or makes a new one there (and `<path>.pub`) if there is none.
    pub fn load_or_generate(path: &Path) -> Result<Self, KeyError> {
        match std::fs::metadata(path) {
            Ok(_) => Self::load(path),
            Err(e) if e.kind() == io::ErrorKind::NotFound => Self::generate_at(path),
            Err(source) => Err(KeyError::Io { path: path.into(), action: "reading metadata", source }),
        }
    }

    /// Loads a key file; refuses one that group or others can read.
    pub fn load(path: &Path) -> Result<Self, KeyError> {
        let io = |action| move |source| KeyError::Io { path: path.into(), action, source };
        let mode = std::fs::metadata(path).map_err(io("reading metadata"))?.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(KeyError::Permissions { path: path.into(), mode });
        }
        let text = std::fs::read_to_string(path).map_err(io("reading"))?;
        let bytes = hex::decode(text.trim()).map_err(|_| KeyError::Malformed { path: path.into() })?;
        let secret: [u8; 32] = bytes.try_into().map_err(|_| KeyError::Malformed { path: path.into() })?;
        let key = CloudKey { signing: SigningKey::from_bytes(&secret) };
        let public = public_path(path);
        if !public.exists() {
            write_atomically(&public, format!("{}\n", key.public_hex()).as_bytes(), 0o644)
                .map_err(io("writing the public key"))?;
        }
        Ok(key)
    }

    /// Draws a new key from the operating system's generator and saves it (mode 0600).
    pub fn generate_at(path: &Path) -> Result<Self, KeyError> {
        use rand::TryRngCore;
        let io = |action| move |source| KeyError::Io { path: path.into(), action, source };
        let mut secret = [0u8; 32];
        rand::rngs::OsRng.try_fill_bytes(&mut secret).map_err(|e| io("drawing random bytes")(io::Error::other(e)))?;
        let key = CloudKey { signing: SigningKey::from_bytes(&secret) };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io("creating its folder"))?;
        }
        write_atomically(path, format!("{}\n", hex::encode(secret)).as_bytes(), 0o600).map_err(io("writing"))?;
        write_atomically(&public_path(path), format!("{}\n", key.public_hex()).as_bytes(), 0o644)
            .map_err(io("writing the public key"))?;
        tracing::info!(path = %path.display(), public = %key.public_hex(), "generated a new cloud signing key");
        Ok(key)
    }

    /// A key from its 32 secret bytes (tests, tools).
    pub fn from_secret(secret: [u8; 32]) -> Self {
        CloudKey { signing: SigningKey::from_bytes(&secret) }
    }

    pub fn verifying_key(&self) -> VerifyingKey {
        self.signing.verifying_key()
    }

    /// The public key, 64 hex digits: what robots are given to check manifests.
    pub fn public_hex(&self) -> String {
        hex::encode(self.verifying_key().to_bytes())
    }

    pub fn sign(&self, message: &[u8]) -> Signature {
        self.signing.sign(message)
    }
}

fn public_path(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(".pub");
    PathBuf::from(name)
}

/// Checks `manifest`'s signature against `key` (what a robot does before fetching weights).
pub fn verify_manifest_signature(manifest: &ModelManifest, key: &VerifyingKey) -> bool {
    Signature::from_slice(&manifest.signature)
        .is_ok_and(|signature| key.verify_strict(&manifest.signed_bytes(), &signature).is_ok())
}

#[derive(Debug, thiserror::Error)]
pub enum RegistryError {
    #[error("weight registry {path}: {action} failed: {source}")]
    Io {
        path: PathBuf,
        action: &'static str,
        #[source]
        source: io::Error,
    },
    #[error("weight registry {dir} is used by another process (it holds {dir}/LOCK)")]
    Locked { dir: PathBuf },
    #[error(transparent)]
    Key(#[from] KeyError),
    #[error("weights to register are not a valid weight file: {0}")]
    BadWeights(#[source] planloc_model::ModelError),
    #[error("no version {0} in the registry")]
    UnknownVersion(u64),
    #[error("version {version}: {what}")]
    Tampered { version: u64, what: String },
    #[error("version {version}: the signature does not verify with this cloud's key {public}")]
    BadSignature { version: u64, public: String },
    #[error("manifest of version {version} is invalid: {reason}")]
    InvalidManifest { version: u64, reason: String },
}

fn io_err<'a>(path: &'a Path, action: &'static str) -> impl FnOnce(io::Error) -> RegistryError + 'a {
    move |source| RegistryError::Io { path: path.to_path_buf(), action, source }
}

/// Where a new version comes from.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Lineage {
    /// The version it was trained from (`None`: from scratch or the initial model).
    pub parent: Option<u64>,
    /// The tasks it has been trained on, in order.
    pub floorplans: Vec<FloorplanId>,
    /// The continual-learning strategy, e.g. `replay` (the config's spelling).
    pub strategy: String,
    /// Hold-out figures, e.g. `<task>/miou` (see [`crate::evaluate_tasks`]).
    pub metrics: BTreeMap<String, f64>,
}

/// One version as the registry keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegistryEntry {
    /// The signed manifest, as announced to the fleet.
    pub manifest: ModelManifest,
    /// If this version is a rollback: the version whose weights it republishes.
    pub rollback_of: Option<u64>,
}

/// The signed, versioned weight store. See the module docs.
#[derive(Debug)]
pub struct Registry {
    dir: PathBuf,
    key: CloudKey,
    /// The fleet every manifest is signed for.
    fleet: String,
    entries: BTreeMap<u64, RegistryEntry>,
    /// The highest version number any file in the folder uses, readable or not.
    highest: u64,
    _lock: std::fs::File,
}

fn weights_name(version: u64) -> String {
    format!("v{version:08}.weights")
}

fn entry_name(version: u64) -> String {
    format!("v{version:08}.json")
}

/// The version a registry file name stands for.
fn version_of(name: &str) -> Option<u64> {
    let stem = name.strip_prefix('v')?;
    let digits = stem.strip_suffix(".json").or_else(|| stem.strip_suffix(".weights"))?;
    digits.parse().ok()
}

impl Registry {
    /// Opens (or creates) the registry in `dir`, signing with `key`. Entries that do not parse
    /// are logged and left out (their version numbers are never reused).
    pub fn open(dir: impl Into<PathBuf>, key: CloudKey, fleet: &str) -> Result<Self, RegistryError> {
        let dir = dir.into();
        std::fs::create_dir_all(&dir).map_err(io_err(&dir, "creating the folder"))?;
        let Some(lock) = lock_dir(&dir).map_err(io_err(&dir, "locking"))? else {
            return Err(RegistryError::Locked { dir });
        };
        let mut entries = BTreeMap::new();
        let mut highest = 0;
        for item in std::fs::read_dir(&dir).map_err(io_err(&dir, "listing"))? {
            let path = item.map_err(io_err(&dir, "listing"))?.path();
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
            let Some(version) = version_of(name) else {
                continue;
            };
            highest = highest.max(version);
            if !name.ends_with(".json") {
                continue;
            }
            let parsed = std::fs::read(&path)
                .map_err(|e| e.to_string())
                .and_then(|bytes| serde_json::from_slice::<RegistryEntry>(&bytes).map_err(|e| e.to_string()));
            match parsed {
                Ok(entry) if entry.manifest.version == version => {
                    entries.insert(version, entry);
                }
                Ok(entry) => tracing::warn!(
                    path = %path.display(), found = entry.manifest.version,
                    "registry entry names another version than its file; left out"
                ),
                Err(e) => tracing::warn!(path = %path.display(), error = %e, "unreadable registry entry; left out"),
            }
        }
        Ok(Registry { dir, key, fleet: fleet.to_owned(), entries, highest, _lock: lock })
    }

    /// The registry of a cloud configuration: `<cloud.data_dir>/registry`, signed with the key
    /// at `cloud.signing_key` (generated there on first start).
    pub fn open_for(config: &planloc_config::CloudConfig) -> Result<Self, RegistryError> {
        let dir = config.cloud.data_dir.join("registry");
        let key = CloudKey::for_registry(&config.cloud.signing_key, &dir, false)?;
        Self::open(dir, key, &config.fleet.name)
    }

    /// Registers a model as the newest version.
    pub fn register_model(&mut self, model: &FastScnn, lineage: Lineage) -> Result<ModelManifest, RegistryError> {
        let bytes = planloc_model::to_bytes(model).map_err(RegistryError::BadWeights)?;
        self.register(&bytes, lineage)
    }

    /// Registers weight-file bytes as the newest version: checks them, hashes, signs, writes.
    pub fn register(&mut self, weights: &[u8], lineage: Lineage) -> Result<ModelManifest, RegistryError> {
        let manifest = self.signed_manifest(weights, lineage)?;
        self.write(RegistryEntry { manifest: manifest.clone(), rollback_of: None }, weights)?;
        Ok(manifest)
    }

    /// The manifest of the next version for these weights, signed.
    fn signed_manifest(&self, weights: &[u8], lineage: Lineage) -> Result<ModelManifest, RegistryError> {
        if let Some(parent) = lineage.parent.filter(|p| !self.entries.contains_key(p)) {
            return Err(RegistryError::UnknownVersion(parent));
        }
        let header = planloc_model::read_manifest(weights).map_err(RegistryError::BadWeights)?;
        let version = self.highest + 1;
        let created_ns =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
        let mut manifest = ModelManifest {
            schema: WIRE_SCHEMA,
            fleet: self.fleet.clone(),
            version,
            parent: lineage.parent,
            created_ns,
            architecture: header.architecture,
            input_height: header.input_height,
            input_width: header.input_width,
            parameter_count: header.parameter_count,
            weights_sha256: hex::encode(Sha256::digest(weights)),
            weights_bytes: weights.len() as u64,
            floorplans: lineage.floorplans,
            strategy: lineage.strategy,
            metrics: lineage.metrics,
            signature: Vec::new(),
        };
        manifest.signature = self.key.sign(&manifest.signed_bytes()).to_bytes().to_vec();
        manifest.validate().map_err(|e| RegistryError::InvalidManifest { version, reason: e.0 })?;
        Ok(manifest)
    }

    fn write(&mut self, entry: RegistryEntry, weights: &[u8]) -> Result<(), RegistryError> {
        let version = entry.manifest.version;
        let weights_path = self.dir.join(weights_name(version));
        write_atomically(&weights_path, weights, 0o644).map_err(io_err(&weights_path, "writing"))?;
        let entry_path = self.dir.join(entry_name(version));
        let json = serde_json::to_vec_pretty(&entry).expect("invariant: plain data serialises");
        write_atomically(&entry_path, &json, 0o644).map_err(io_err(&entry_path, "writing"))?;
        self.highest = self.highest.max(version);
        self.entries.insert(version, entry);
        Ok(())
    }

    /// Publishes version `to`'s weights again as a new, newest version (after checking them),
    /// with `to` as its parent and `rollback_of`, and `to`'s floorplans, strategy and metrics.
    pub fn rollback(&mut self, to: u64) -> Result<ModelManifest, RegistryError> {
        let weights = self.weights(to)?;
        let old = &self.entries[&to].manifest;
        let lineage = Lineage {
            parent: Some(to),
            floorplans: old.floorplans.clone(),
            strategy: old.strategy.clone(),
            metrics: old.metrics.clone(),
        };
        let manifest = self.signed_manifest(&weights, lineage)?;
        self.write(RegistryEntry { manifest: manifest.clone(), rollback_of: Some(to) }, &weights)?;
        Ok(manifest)
    }

    /// The newest version's manifest.
    pub fn latest(&self) -> Option<&ModelManifest> {
        self.entries.values().next_back().map(|e| &e.manifest)
    }

    /// Every version, oldest first.
    pub fn entries(&self) -> impl DoubleEndedIterator<Item = &RegistryEntry> {
        self.entries.values()
    }

    pub fn entry(&self, version: u64) -> Option<&RegistryEntry> {
        self.entries.get(&version)
    }

    /// `version`, its parent, its parent's parent, ... back to a version without a parent.
    pub fn ancestry(&self, version: u64) -> Vec<u64> {
        let mut chain = Vec::new();
        let mut next = Some(version);
        while let Some(v) = next {
            let Some(entry) = self.entries.get(&v) else { break };
            chain.push(v);
            next = entry.manifest.parent.filter(|p| *p < v);
        }
        chain
    }

    /// Re-hashes `version`'s weight file and checks the manifest's signature with this cloud's
    /// key.
    pub fn verify(&self, version: u64) -> Result<(), RegistryError> {
        self.weights(version).map(drop)
    }

    /// `version`'s weight-file bytes, after the checks of [`Registry::verify`].
    pub fn weights(&self, version: u64) -> Result<Vec<u8>, RegistryError> {
        let entry = self.entries.get(&version).ok_or(RegistryError::UnknownVersion(version))?;
        let manifest = &entry.manifest;
        manifest.validate().map_err(|e| RegistryError::InvalidManifest { version, reason: e.0 })?;
        if !verify_manifest_signature(manifest, &self.key.verifying_key()) {
            return Err(RegistryError::BadSignature { version, public: self.key.public_hex() });
        }
        let path = self.dir.join(weights_name(version));
        let bytes = std::fs::read(&path).map_err(|e| RegistryError::Tampered {
            version,
            what: format!("weight file {} cannot be read: {e}", path.display()),
        })?;
        if bytes.len() as u64 != manifest.weights_bytes {
            return Err(RegistryError::Tampered {
                version,
                what: format!("weight file has {} bytes, the manifest says {}", bytes.len(), manifest.weights_bytes),
            });
        }
        let sha = hex::encode(Sha256::digest(&bytes));
        if sha != manifest.weights_sha256 {
            return Err(RegistryError::Tampered {
                version,
                what: format!("weight file SHA-256 is {sha}, the manifest says {}", manifest.weights_sha256),
            });
        }
        Ok(bytes)
    }

    pub fn verifying_key(&self) -> VerifyingKey {
        self.key.verifying_key()
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::tiny_model;

    fn lineage(parent: Option<u64>, task: &str) -> Lineage {
        Lineage {
            parent,
            floorplans: vec![FloorplanId::from_mesh_bytes(task.as_bytes())],
            strategy: "replay".into(),
            metrics: BTreeMap::from([(format!("{task}/miou"), 0.5)]),
        }
    }

    fn key() -> CloudKey {
        CloudKey::from_secret([7; 32])
    }

    #[test]
    fn versions_record_lineage_and_survive_a_reopen() {
        let dir = tempfile::tempdir().unwrap();
        let weights = planloc_model::to_bytes(&tiny_model(1)).unwrap();
        {
            let mut registry = Registry::open(dir.path(), key(), "test").unwrap();
            let v1 = registry.register(&weights, lineage(None, "a")).unwrap();
            let v2 = registry.register_model(&tiny_model(2), lineage(Some(v1.version), "b")).unwrap();
            assert_eq!((v1.version, v2.version, v2.parent), (1, 2, Some(1)));
            assert_eq!(v1.weights_sha256, hex::encode(Sha256::digest(&weights)));
            assert_eq!(v2.architecture, planloc_model::ARCHITECTURE);
            assert_eq!((v2.input_height, v2.input_width), (32, 32));
            assert!(verify_manifest_signature(&v2, &key().verifying_key()));
        }
        let registry = Registry::open(dir.path(), key(), "test").unwrap();
        assert_eq!(registry.latest().unwrap().version, 2);
        assert_eq!(registry.ancestry(2), vec![2, 1]);
        assert_eq!(registry.entries().count(), 2);
        assert_eq!(registry.entry(2).unwrap().manifest.metrics["b/miou"], 0.5);
        registry.verify(1).unwrap();
        registry.verify(2).unwrap();
        assert_eq!(registry.weights(1).unwrap(), weights);
        let model = planloc_model::from_bytes(&registry.weights(2).unwrap(), &planloc_model::cpu_device()).unwrap();
        assert_eq!(model.config().seed, 2);
    }

    /// The registry keeps manifests as JSON, and a signature covers the exact bits of every
    /// metric: a float that comes back one unit in the last place off breaks the signature, and
    /// no robot could verify that version (seen in the fault tests: "version 3: the signature
    /// does not verify"). serde_json parses floats exactly only with its `float_roundtrip`.
    #[test]
    fn every_metric_value_survives_the_registry_file_bit_for_bit() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let dir = tempfile::tempdir().unwrap();
        let weights = planloc_model::to_bytes(&tiny_model(1)).unwrap();
        let mut metrics = BTreeMap::new();
        for i in 0..2000 {
            // Losses and mIoUs as training makes them, and floats of every magnitude.
            let value = match i % 3 {
                0 => rng.random::<f64>(),
                1 => rng.random::<f64>() * 3.0,
                _ => f64::from_bits(rng.random::<u64>() >> 2).abs().min(1e300),
            };
            metrics.insert(format!("t{i}/loss"), value);
        }
        let lineage = Lineage { metrics: metrics.clone(), ..lineage(None, "a") };
        Registry::open(dir.path(), key(), "test").unwrap().register(&weights, lineage).unwrap();
        let registry = Registry::open(dir.path(), key(), "test").unwrap();
        let reread = &registry.entry(1).unwrap().manifest.metrics;
        let changed: Vec<_> = metrics.iter().filter(|(k, v)| reread[*k].to_bits() != v.to_bits()).collect();
        assert!(changed.is_empty(), "{} of 2000 metrics changed, e.g. {:?}", changed.len(), changed.first());
        registry.verify(1).unwrap();
    }

    #[test]
    fn a_weight_file_changed_on_disk_fails_verification() {
        let dir = tempfile::tempdir().unwrap();
        let mut registry = Registry::open(dir.path(), key(), "test").unwrap();
        registry.register_model(&tiny_model(1), lineage(None, "a")).unwrap();
        let path = dir.path().join(weights_name(1));
        let mut bytes = std::fs::read(&path).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 1;
        std::fs::write(&path, &bytes).unwrap();
        assert!(matches!(registry.verify(1), Err(RegistryError::Tampered { version: 1, .. })));
        bytes.pop();
        std::fs::write(&path, &bytes).unwrap();
        assert!(matches!(registry.verify(1), Err(RegistryError::Tampered { version: 1, .. })));
        std::fs::remove_file(&path).unwrap();
        assert!(matches!(registry.weights(1), Err(RegistryError::Tampered { .. })));
    }

    #[test]
    fn a_manifest_signed_by_another_key_or_edited_after_signing_fails_verification() {
        let dir = tempfile::tempdir().unwrap();
        {
            let mut registry = Registry::open(dir.path(), CloudKey::from_secret([9; 32]), "test").unwrap();
            registry.register_model(&tiny_model(1), lineage(None, "a")).unwrap();
        }
        let registry = Registry::open(dir.path(), key(), "test").unwrap();
        assert!(matches!(registry.verify(1), Err(RegistryError::BadSignature { version: 1, .. })));
        drop(registry);

        let dir = tempfile::tempdir().unwrap();
        let mut registry = Registry::open(dir.path(), key(), "test").unwrap();
        registry.register_model(&tiny_model(1), lineage(None, "a")).unwrap();
        drop(registry);
        let path = dir.path().join(entry_name(1));
        let mut entry: RegistryEntry = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        entry.manifest.metrics.insert("a/miou".into(), 0.99);
        std::fs::write(&path, serde_json::to_vec(&entry).unwrap()).unwrap();
        let registry = Registry::open(dir.path(), key(), "test").unwrap();
        assert!(matches!(registry.verify(1), Err(RegistryError::BadSignature { .. })));
    }

    #[test]
    fn rollback_makes_an_earlier_versions_weights_the_newest_version() {
        let dir = tempfile::tempdir().unwrap();
        let mut registry = Registry::open(dir.path(), key(), "test").unwrap();
        let v1 = registry.register_model(&tiny_model(1), lineage(None, "a")).unwrap();
        registry.register_model(&tiny_model(2), lineage(Some(1), "b")).unwrap();
        registry.register_model(&tiny_model(3), lineage(Some(2), "c")).unwrap();
        let back = registry.rollback(1).unwrap();
        assert_eq!((back.version, back.parent), (4, Some(1)));
        let latest = registry.latest().unwrap();
        assert_eq!(latest.weights_sha256, v1.weights_sha256);
        assert_eq!((&latest.floorplans, &latest.metrics), (&v1.floorplans, &v1.metrics));
        assert_eq!(registry.entry(4).unwrap().rollback_of, Some(1));
        registry.verify(4).unwrap();
        drop(registry);
        let registry = Registry::open(dir.path(), key(), "test").unwrap();
        assert_eq!(registry.entry(4).unwrap().rollback_of, Some(1));
        assert_eq!(registry.ancestry(4), vec![4, 1]);
        assert!(matches!(Registry::open(dir.path(), key(), "test"), Err(RegistryError::Locked { .. })));
    }

    #[test]
    fn an_unknown_parent_or_bytes_that_are_not_weights_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let mut registry = Registry::open(dir.path(), key(), "test").unwrap();
        assert!(matches!(registry.register(b"junk", lineage(None, "a")), Err(RegistryError::BadWeights(_))));
        assert!(matches!(
            registry.register_model(&tiny_model(1), lineage(Some(5), "a")),
            Err(RegistryError::UnknownVersion(5))
        ));
        assert!(registry.latest().is_none());
        assert!(matches!(registry.rollback(1), Err(RegistryError::UnknownVersion(1))));
    }

    #[test]
    fn a_lost_key_is_an_error_unless_a_new_one_is_asked_for() {
        let dir = tempfile::tempdir().unwrap();
        let (path, registry_dir) = (dir.path().join("signing.key"), dir.path().join("registry"));
        let first = CloudKey::for_registry(&path, &registry_dir, false).unwrap();
        let mut registry = Registry::open(&registry_dir, first.clone(), "test").unwrap();
        registry.register_model(&tiny_model(1), lineage(None, "a")).unwrap();
        drop(registry);
        std::fs::remove_file(&path).unwrap();
        let err = CloudKey::for_registry(&path, &registry_dir, false).unwrap_err();
        assert!(matches!(err, KeyError::Lost { versions: 1, .. }), "{err}");
        assert!(!path.exists(), "no key was made in its place");
        let new = CloudKey::for_registry(&path, &registry_dir, true).unwrap();
        assert_ne!(new.public_hex(), first.public_hex());
    }

    #[test]
    fn the_key_is_generated_once_with_mode_0600_and_loaded_after() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys/signing.key");
        let first = CloudKey::load_or_generate(&path).unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        let public = std::fs::read_to_string(dir.path().join("keys/signing.key.pub")).unwrap();
        assert_eq!(public.trim(), first.public_hex());
        let again = CloudKey::load_or_generate(&path).unwrap();
        assert_eq!(again.public_hex(), first.public_hex());
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        assert!(matches!(CloudKey::load(&path), Err(KeyError::Permissions { mode: 0o644, .. })));
        std::fs::write(&path, "not hex").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert!(matches!(CloudKey::load(&path), Err(KeyError::Malformed { .. })));
    }
}
