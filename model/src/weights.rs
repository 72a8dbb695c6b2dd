//! Weight files: one file per model, a JSON header and the burn record.
//!
//! Layout (all integers little-endian):
//!
//! ```text
//! offset 0        8 bytes   magic "PLNWGHT1"
//! offset 8        4 bytes   header length L (u32)
//! offset 12       L bytes   header: WeightsManifest as UTF-8 JSON
//! offset 12 + L   R bytes   burn record (burnpack, f32, full precision); R = manifest.record_bytes
//! ```
//!
//! Loading refuses, with a [`ModelError`] naming the file: a wrong magic, a truncated file or
//! trailing bytes, a header that is not the manifest, another architecture, a record whose
//! SHA-256 differs from the header's, a record that does not fit the network, a parameter count
//! other than the header's, and any NaN or infinite weight. The fleet's model manifest hashes
//! the whole file (the bytes [`to_bytes`] returns).

use std::io::Write;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::error::ModelError;
use crate::model::{ARCHITECTURE, FastScnn, FastScnnConfig, trainable_parameter_count};

const MAGIC: &[u8; 8] = b"PLNWGHT1";
/// Headers are a few hundred bytes; anything this large is not one.
const MAX_HEADER_BYTES: usize = 1 << 20;

/// The header of a weight file.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WeightsManifest {
    /// [`ARCHITECTURE`] of the network, e.g. `fast-scnn-gn/2`.
    pub architecture: String,
    /// The network's configuration (classes, groups, intended input size, ...).
    pub config: FastScnnConfig,
    /// Intended input height in pixels (copied from `config` for readers of the header alone).
    pub input_height: u32,
    /// Intended input width in pixels.
    pub input_width: u32,
    /// Trainable scalars in the record.
    pub parameter_count: u64,
    /// Hex SHA-256 of the record bytes.
    pub record_sha256: String,
    /// Length of the record in bytes.
    pub record_bytes: u64,
}

/// Serialises `model` into one weight file's bytes (header and record).
pub fn to_bytes(model: &FastScnn) -> Result<Vec<u8>, ModelError> {
    let record = model
        .valid()
        .into_record()
        .into_bytes()
        .map_err(|e| ModelError::BadRecord { origin: "<bytes>".into(), what: e.to_string() })?;
    let record: &[u8] = &record;
    let config = model.config().clone();
    let manifest = WeightsManifest {
        architecture: ARCHITECTURE.to_string(),
        input_height: config.input_height as u32,
        input_width: config.input_width as u32,
        config,
        parameter_count: trainable_parameter_count(model) as u64,
        record_sha256: hex::encode(Sha256::digest(record)),
        record_bytes: record.len() as u64,
    };
    let header = serde_json::to_vec(&manifest).map_err(|e| ModelError::input(format!("manifest: {e}")))?;
    let mut out = Vec::with_capacity(12 + header.len() + record.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    out.extend_from_slice(&header);
    out.extend_from_slice(record);
    Ok(out)
}

/// Writes `model` to `path` (through a temporary file in the same folder and a rename, so a
/// crash never leaves half a file under the name).
pub fn save(model: &FastScnn, path: impl AsRef<Path>) -> Result<(), ModelError> {
    let path = path.as_ref();
    let bytes = to_bytes(model)?;
    let io = |action: &'static str| move |source| ModelError::Io { path: path.to_path_buf(), action, source };
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".partial");
    let tmp = std::path::PathBuf::from(tmp);
    let mut file = std::fs::File::create(&tmp).map_err(io("creating"))?;
    file.write_all(&bytes).map_err(io("writing"))?;
    file.sync_all().map_err(io("syncing"))?;
    drop(file);
    std::fs::rename(&tmp, path).map_err(io("renaming into place"))
}

/// Reads and checks a weight file; the model lives on `device`.
pub fn load(path: impl AsRef<Path>, device: &Device) -> Result<FastScnn, ModelError> {
    let path = path.as_ref();
    let bytes =
        std::fs::read(path).map_err(|source| ModelError::Io { path: path.to_path_buf(), action: "reading", source })?;
    decode(&bytes, &path.display().to_string(), device)
}

/// Checks and decodes weight-file bytes (e.g. received over the network).
pub fn from_bytes(bytes: &[u8], device: &Device) -> Result<FastScnn, ModelError> {
    decode(bytes, "<bytes>", device)
}

/// The header of weight-file bytes, checked up to the record hash, without building the network.
pub fn read_manifest(bytes: &[u8]) -> Result<WeightsManifest, ModelError> {
    split(bytes, "<bytes>").map(|(manifest, _)| manifest)
}

fn split<'a>(bytes: &'a [u8], origin: &str) -> Result<(WeightsManifest, &'a [u8]), ModelError> {
    let origin_s = || origin.to_string();
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        if bytes.len() < MAGIC.len() && MAGIC.starts_with(bytes) {
            return Err(ModelError::Truncated {
                origin: origin_s(),
                what: format!("{} bytes, no header", bytes.len()),
            });
        }
        return Err(ModelError::NotWeights { origin: origin_s(), expected: String::from_utf8_lossy(MAGIC).into() });
    }
    let Some(len_bytes) = bytes.get(8..12) else {
        return Err(ModelError::Truncated { origin: origin_s(), what: "ends inside the header length".into() });
    };
    let header_len = u32::from_le_bytes([len_bytes[0], len_bytes[1], len_bytes[2], len_bytes[3]]) as usize;
    if header_len > MAX_HEADER_BYTES {
        return Err(ModelError::BadHeader { origin: origin_s(), what: format!("header length {header_len} bytes") });
    }
    let Some(header) = bytes.get(12..12 + header_len) else {
        return Err(ModelError::Truncated {
            origin: origin_s(),
            what: format!("header of {header_len} bytes, {} present", bytes.len() - 12),
        });
    };
    let manifest: WeightsManifest = serde_json::from_slice(header)
        .map_err(|e| ModelError::BadHeader { origin: origin_s(), what: format!("not a weights manifest: {e}") })?;
    if manifest.architecture != ARCHITECTURE {
        return Err(ModelError::WrongArchitecture {
            origin: origin_s(),
            found: manifest.architecture,
            expected: ARCHITECTURE.into(),
        });
    }
    let record = &bytes[12 + header_len..];
    let expected_len = manifest.record_bytes;
    if (record.len() as u64) < expected_len {
        return Err(ModelError::Truncated {
            origin: origin_s(),
            what: format!("record of {expected_len} bytes, {} present", record.len()),
        });
    }
    if record.len() as u64 > expected_len {
        return Err(ModelError::BadHeader {
            origin: origin_s(),
            what: format!("{} bytes after the {expected_len}-byte record", record.len() as u64 - expected_len),
        });
    }
    let found = hex::encode(Sha256::digest(record));
    if !found.eq_ignore_ascii_case(&manifest.record_sha256) {
        return Err(ModelError::HashMismatch { origin: origin_s(), found, expected: manifest.record_sha256 });
    }
    Ok((manifest, record))
}

fn decode(bytes: &[u8], origin: &str, device: &Device) -> Result<FastScnn, ModelError> {
    let (manifest, record) = split(bytes, origin)?;
    let bad = |what: String| ModelError::BadRecord { origin: origin.to_string(), what };
    manifest.config.check().map_err(|e| bad(format!("header config: {e}")))?;
    if manifest.input_height as usize != manifest.config.input_height
        || manifest.input_width as usize != manifest.config.input_width
    {
        return Err(bad("header input size differs from its config".into()));
    }
    // A record that hashes right but is malformed must still not take the process down.
    let loaded = catch_unwind(AssertUnwindSafe(|| {
        let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(record.to_vec())).map_err(|e| e.to_string())?;
        manifest.config.init_for_loading(device).try_load_record(record).map_err(|e| e.to_string())
    }))
    .map_err(|_| bad("the record decoder panicked".into()))?
    .map_err(bad)?;
    let count = trainable_parameter_count(&loaded) as u64;
    if count != manifest.parameter_count {
        return Err(bad(format!("{count} parameters, the header says {}", manifest.parameter_count)));
    }
    let mut finite = FiniteCheck::default();
    loaded.visit(&mut finite);
    if let Some((tensor, count)) = finite.first_bad {
        return Err(ModelError::NonFinite { origin: origin.to_string(), tensor, count });
    }
    Ok(loaded)
}

/// Finds the first parameter holding NaN or infinity.
#[derive(Default)]
struct FiniteCheck {
    path: Vec<String>,
    first_bad: Option<(String, usize)>,
}

impl ModuleVisitor for FiniteCheck {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if self.first_bad.is_some() {
            return;
        }
        let data = param.val().into_data().convert::<f32>();
        let count = data.iter::<f32>().filter(|v| !v.is_finite()).count();
        if count > 0 {
            self.first_bad = Some((self.path.join("."), count));
        }
    }
}
