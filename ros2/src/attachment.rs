//! The attachment rmw_zenoh puts on every publication: a sequence number, the source's time and
//! the publisher's id, in Zenoh's serialisation (two little-endian int64, then the 16 id bytes
//! as a sequence: a one-byte length, 16, and the bytes). 33 bytes in all.

/// One publication's metadata.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attachment {
    /// From 1, per publisher.
    pub sequence_number: i64,
    /// Wall-clock nanoseconds since the epoch at publication.
    pub source_timestamp_ns: i64,
    /// The publisher's global id.
    pub gid: [u8; 16],
}

impl Attachment {
    pub const LEN: usize = 33;

    pub fn to_bytes(&self) -> Vec<u8> {
        let mut bytes = Vec::with_capacity(Self::LEN);
        bytes.extend_from_slice(&self.sequence_number.to_le_bytes());
        bytes.extend_from_slice(&self.source_timestamp_ns.to_le_bytes());
        bytes.push(16);
        bytes.extend_from_slice(&self.gid);
        bytes
    }

    /// `None` for bytes of another layout (a peer that is not rmw_zenoh may send none at all).
    pub fn from_bytes(bytes: &[u8]) -> Option<Attachment> {
        if bytes.len() != Self::LEN || bytes[16] != 16 {
            return None;
        }
        let int = |at: usize| bytes.get(at..at + 8).and_then(|b| b.try_into().ok()).map(i64::from_le_bytes);
        Some(Attachment { sequence_number: int(0)?, source_timestamp_ns: int(8)?, gid: bytes[17..].try_into().ok()? })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_attachment_is_33_bytes_and_reads_back() {
        let a = Attachment { sequence_number: 42, source_timestamp_ns: 1_765_000_000_123_456_789, gid: [7; 16] };
        let bytes = a.to_bytes();
        assert_eq!(bytes.len(), 33);
        assert_eq!(&bytes[..8], &42i64.to_le_bytes());
        assert_eq!(bytes[16], 16);
        assert_eq!(Attachment::from_bytes(&bytes), Some(a));
        assert_eq!(Attachment::from_bytes(&bytes[..32]), None);
        let mut wrong_length = bytes.clone();
        wrong_length[16] = 15;
        assert_eq!(Attachment::from_bytes(&wrong_length), None);
    }
}
