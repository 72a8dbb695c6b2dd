//! The identity of a building plan: the hex SHA-256 of the mesh file's bytes.
//!
//! The same file always gives the same ID, so a robot and the cloud agree on the task without
//! talking; a changed plan is a new ID and therefore a new continual-learning task.

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::fmt;

/// Hex SHA-256 (64 lower-case hex digits) of a floorplan mesh file.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct FloorplanId(String);

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("floorplan id {given:?} is not 64 lower-case hex digits (the SHA-256 of the mesh file)")]
pub struct FloorplanIdError {
    pub given: String,
}

impl FloorplanId {
    /// Number of hex digits shown by [`FloorplanId::short`].
    pub const SHORT_LEN: usize = 12;

    /// The ID of a mesh file, from its bytes exactly as stored.
    pub fn from_mesh_bytes(mesh_file_bytes: &[u8]) -> Self {
        Self(hex::encode(Sha256::digest(mesh_file_bytes)))
    }

    /// Parses the 64-digit hex form.
    pub fn parse(hex_digest: &str) -> Result<Self, FloorplanIdError> {
        let valid =
            hex_digest.len() == 64 && hex_digest.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b));
        if valid {
            Ok(Self(hex_digest.to_owned()))
        } else {
            Err(FloorplanIdError { given: hex_digest.chars().take(80).collect() })
        }
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// A prefix for logs and tables; not unique enough for keys or storage.
    pub fn short(&self) -> &str {
        &self.0[..Self::SHORT_LEN]
    }
}

impl fmt::Display for FloorplanId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl TryFrom<String> for FloorplanId {
    type Error = FloorplanIdError;
    fn try_from(value: String) -> Result<Self, Self::Error> {
        Self::parse(&value)
    }
}

impl From<FloorplanId> for String {
    fn from(id: FloorplanId) -> String {
        id.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn id_is_the_sha256_of_the_file_bytes() {
        // SHA-256 of the empty string, a well-known constant.
        let id = FloorplanId::from_mesh_bytes(b"");
        assert_eq!(id.as_str(), "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
        assert_eq!(id.short(), "e3b0c44298fc");
        assert_ne!(id, FloorplanId::from_mesh_bytes(b"ply\n"));
    }

    #[test]
    fn parse_accepts_only_64_lower_case_hex_digits() {
        let good = "ab".repeat(32);
        assert!(FloorplanId::parse(&good).is_ok());
        assert!(FloorplanId::parse(&good[..63]).is_err());
        assert!(FloorplanId::parse(&good.to_uppercase()).is_err());
        assert!(FloorplanId::parse(&format!("{}zz", &good[..62])).is_err());
    }
}
