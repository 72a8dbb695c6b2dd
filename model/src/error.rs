//! The crate's one error type.

use std::path::PathBuf;

/// What went wrong, naming the weight file (or `<bytes>` for in-memory weights) or the input.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// Reading or writing a weight file failed.
    #[error("weights {path}: {action} failed: {source}")]
    Io {
        path: PathBuf,
        action: &'static str,
        #[source]
        source: std::io::Error,
    },
    /// The bytes do not start with the weight-file magic: not a planloc weight file.
    #[error("weights {origin}: not a planloc weight file (the first bytes are not {expected:?})")]
    NotWeights { origin: String, expected: String },
    /// The file ends before the length its header announces.
    #[error("weights {origin}: truncated: {what}")]
    Truncated { origin: String, what: String },
    /// The header is malformed, or bytes follow the record.
    #[error("weights {origin}: corrupt header: {what}")]
    BadHeader { origin: String, what: String },
    /// The weights are for another network.
    #[error("weights {origin}: architecture is {found:?}, this build runs {expected:?}")]
    WrongArchitecture { origin: String, found: String, expected: String },
    /// The record's SHA-256 is not the one in the header: the file is corrupted.
    #[error("weights {origin}: record SHA-256 is {found}, the header says {expected} (corrupted file)")]
    HashMismatch { origin: String, found: String, expected: String },
    /// The record does not fit the network the header describes.
    #[error("weights {origin}: record does not fit the network: {what}")]
    BadRecord { origin: String, what: String },
    /// A weight is NaN or infinite.
    #[error("weights {origin}: tensor {tensor} holds {count} non-finite values (NaN or infinity)")]
    NonFinite { origin: String, tensor: String, count: usize },
    /// The device asked for is not in this build, or the machine has none.
    #[error("{0}")]
    NoDevice(String),
    /// Images, labels or a configuration given to the crate are inconsistent.
    #[error("{0}")]
    BadInput(String),
}

impl ModelError {
    pub(crate) fn input(message: impl Into<String>) -> Self {
        ModelError::BadInput(message.into())
    }
}
