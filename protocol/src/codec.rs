//! CBOR encoding of the wire messages, with a schema number in every message.
//!
//! Decoding never panics and never trusts a length it has not read: any bytes give either a
//! message that passed its [`Message::validate`] or a [`DecodeError`] that says what was wrong.

use serde::{Serialize, de::DeserializeOwned};
use std::io::Cursor;

/// The version of the wire contract. A message with another number is refused, not guessed at.
pub const WIRE_SCHEMA: u16 = 1;

/// Zenoh encoding of every planloc message.
pub const ENCODING: &str = "application/cbor";

/// A wire message: a serde struct with a `schema` field, a size limit and its own checks.
pub trait Message: Serialize + DeserializeOwned {
    /// For error messages ("pseudolabel frame", "ack").
    const NAME: &'static str;
    /// Larger payloads are refused before any parsing.
    const MAX_BYTES: usize;
    fn schema(&self) -> u16;
    /// Checks beyond the types (names, ranges, non-empty payloads).
    fn validate(&self) -> Result<(), Invalid>;
}

/// Why a decoded message is not acceptable.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Invalid(pub String);

#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    #[error("{message}: {bytes} bytes is over the limit of {limit}")]
    TooLarge { message: &'static str, bytes: usize, limit: usize },
    #[error("{message}: not valid CBOR for this message: {reason}")]
    Malformed { message: &'static str, reason: String },
    #[error("{message}: schema {found} is not the supported schema {expected}")]
    WrongSchema { message: &'static str, found: u16, expected: u16 },
    #[error("{message}: {extra} bytes after the end of the message")]
    TrailingBytes { message: &'static str, extra: usize },
    #[error("{message}: {reason}")]
    Invalid { message: &'static str, reason: String },
}

#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    #[error("{message}: encoded to {bytes} bytes, over the limit of {limit}")]
    TooLarge { message: &'static str, bytes: usize, limit: usize },
    #[error("{message}: schema {found} is not {expected}; build messages with WIRE_SCHEMA")]
    WrongSchema { message: &'static str, found: u16, expected: u16 },
}

/// Encodes a message, refusing one that the receiving side would refuse for its size or schema.
pub fn encode<M: Message>(message: &M) -> Result<Vec<u8>, EncodeError> {
    if message.schema() != WIRE_SCHEMA {
        return Err(EncodeError::WrongSchema { message: M::NAME, found: message.schema(), expected: WIRE_SCHEMA });
    }
    let bytes = encode_unchecked(message);
    if bytes.len() > M::MAX_BYTES {
        return Err(EncodeError::TooLarge { message: M::NAME, bytes: bytes.len(), limit: M::MAX_BYTES });
    }
    Ok(bytes)
}

pub(crate) fn encode_unchecked<T: Serialize>(value: &T) -> Vec<u8> {
    let mut bytes = Vec::new();
    ciborium::into_writer(value, &mut bytes).expect("invariant: serialising plain data into a Vec cannot fail");
    bytes
}

#[derive(serde::Deserialize)]
struct SchemaProbe {
    schema: u16,
}

/// Decodes and validates one message.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, DecodeError> {
    let malformed = |reason: String| DecodeError::Malformed { message: M::NAME, reason };
    if bytes.len() > M::MAX_BYTES {
        return Err(DecodeError::TooLarge { message: M::NAME, bytes: bytes.len(), limit: M::MAX_BYTES });
    }
    // The schema first: a message of another schema may not even have this one's fields, and
    // "wrong schema" is the error that tells an operator what to upgrade.
    let probe: SchemaProbe = ciborium::from_reader(bytes).map_err(|e| malformed(e.to_string()))?;
    if probe.schema != WIRE_SCHEMA {
        return Err(DecodeError::WrongSchema { message: M::NAME, found: probe.schema, expected: WIRE_SCHEMA });
    }
    let mut reader = Cursor::new(bytes);
    let message: M = ciborium::from_reader(&mut reader).map_err(|e| malformed(e.to_string()))?;
    let extra = bytes.len() - reader.position() as usize;
    if extra > 0 {
        return Err(DecodeError::TrailingBytes { message: M::NAME, extra });
    }
    message.validate().map_err(|Invalid(reason)| DecodeError::Invalid { message: M::NAME, reason })?;
    Ok(message)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Ack, FloorplanId, LabelMask, ModelManifest, Pose, PseudolabelFrame, RobotStatus};
    use proptest::prelude::*;
    use std::collections::BTreeMap;

    fn frame() -> PseudolabelFrame {
        PseudolabelFrame {
            schema: WIRE_SCHEMA,
            robot: "rover-1".into(),
            incarnation: 1,
            seq: 17,
            floorplan: FloorplanId::from_mesh_bytes(b"garage"),
            stamp_ns: 1_700_000_000_123_456_789,
            camera: "cam1".into(),
            map_from_camera: Pose { translation_m: [1.0, 2.0, 0.5], rotation_xyzw: [0.0, 0.0, 0.6, 0.8] },
            model_version: Some(3),
            rgb_png: vec![0x89, b'P', b'N', b'G', 1, 2, 3],
            label_png: LabelMask::filled(4, 3, LabelMask::FOREGROUND).to_png(),
            fov_mask_png: Vec::new(),
        }
    }

    fn manifest() -> ModelManifest {
        ModelManifest {
            schema: WIRE_SCHEMA,
            fleet: "default".into(),
            version: 4,
            parent: Some(3),
            created_ns: 5,
            architecture: "fast-scnn-gn/2".into(),
            input_height: 96,
            input_width: 128,
            parameter_count: 1_775_110,
            weights_sha256: "0f".repeat(32),
            weights_bytes: 7_100_000,
            floorplans: vec![FloorplanId::from_mesh_bytes(b"a")],
            strategy: "replay".into(),
            metrics: BTreeMap::from([("a/miou_pseudo".to_string(), 0.8)]),
            signature: vec![9; 64],
        }
    }

    #[test]
    fn every_message_round_trips() {
        let f = frame();
        assert_eq!(decode::<PseudolabelFrame>(&encode(&f).unwrap()).unwrap(), f);
        let a = Ack::stored("r", 7, 9);
        assert_eq!(decode::<Ack>(&encode(&a).unwrap()).unwrap(), a);
        let refused = Ack::refused("r", 7, 3, &"é".repeat(400));
        assert_eq!(refused.refused[0].reason.len(), 512, "cut at a character boundary");
        assert_eq!(decode::<Ack>(&encode(&refused).unwrap()).unwrap(), refused);
        let s = RobotStatus::new("r", 12);
        assert_eq!(decode::<RobotStatus>(&encode(&s).unwrap()).unwrap(), s);
        let m = manifest();
        assert_eq!(decode::<ModelManifest>(&encode(&m).unwrap()).unwrap(), m);
    }

    #[test]
    fn a_wrong_schema_number_is_named_in_the_error() {
        let mut f = frame();
        f.schema = 99;
        assert!(matches!(encode(&f), Err(EncodeError::WrongSchema { found: 99, .. })));
        let bytes = encode_unchecked(&f);
        match decode::<PseudolabelFrame>(&bytes) {
            Err(DecodeError::WrongSchema { found: 99, expected: WIRE_SCHEMA, .. }) => {}
            other => panic!("expected WrongSchema, got {other:?}"),
        }
    }

    #[test]
    fn oversized_messages_are_refused_before_parsing() {
        let bytes = vec![0u8; Ack::MAX_BYTES + 1];
        assert!(matches!(decode::<Ack>(&bytes), Err(DecodeError::TooLarge { .. })));
        let mut f = frame();
        f.rgb_png = vec![1; PseudolabelFrame::MAX_BYTES];
        assert!(matches!(encode(&f), Err(EncodeError::TooLarge { .. })));
    }

    #[test]
    fn trailing_bytes_and_invalid_fields_are_refused() {
        let mut bytes = encode(&frame()).unwrap();
        bytes.push(0);
        assert!(matches!(decode::<PseudolabelFrame>(&bytes), Err(DecodeError::TrailingBytes { extra: 1, .. })));
        let mut f = frame();
        f.robot = "a/b".into();
        assert!(matches!(decode::<PseudolabelFrame>(&encode_unchecked(&f)), Err(DecodeError::Invalid { .. })));
        let mut m = manifest();
        m.signature.truncate(10);
        assert!(matches!(decode::<ModelManifest>(&encode_unchecked(&m)), Err(DecodeError::Invalid { .. })));
    }

    #[test]
    fn a_message_of_one_kind_is_not_taken_for_another() {
        let ack = encode(&Ack::stored("r", 1, 1)).unwrap();
        assert!(decode::<ModelManifest>(&ack).is_err());
        assert!(decode::<PseudolabelFrame>(&ack).is_err());
    }

    #[test]
    fn the_signature_covers_the_weights_hash() {
        let m = manifest();
        let mut other = m.clone();
        other.weights_sha256 = "1f".repeat(32);
        assert_ne!(m.signed_bytes(), other.signed_bytes());
        let mut resigned = m.clone();
        resigned.signature = vec![1; 64];
        assert_eq!(m.signed_bytes(), resigned.signed_bytes());
    }

    proptest! {
        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..2048)) {
            let _ = decode::<PseudolabelFrame>(&bytes);
            let _ = decode::<Ack>(&bytes);
            let _ = decode::<RobotStatus>(&bytes);
            let _ = decode::<ModelManifest>(&bytes);
        }

        #[test]
        fn every_truncation_is_an_error(cut in 0usize..1000) {
            let bytes = encode(&frame()).unwrap();
            let cut = cut % bytes.len();
            prop_assert!(decode::<PseudolabelFrame>(&bytes[..cut]).is_err());
        }

        #[test]
        fn flipped_bytes_never_panic(index in 0usize..4096, value in any::<u8>()) {
            let mut bytes = encode(&manifest()).unwrap();
            let index = index % bytes.len();
            bytes[index] = value;
            let _ = decode::<ModelManifest>(&bytes);
        }

        #[test]
        fn frames_round_trip_for_any_content(seq in 1u64.., stamp_ns in any::<u64>(), png in proptest::collection::vec(any::<u8>(), 1..256)) {
            let mut f = frame();
            f.seq = seq;
            f.stamp_ns = stamp_ns;
            f.rgb_png = png;
            prop_assert_eq!(decode::<PseudolabelFrame>(&encode(&f).unwrap()).unwrap(), f);
        }
    }
}
