//! A small CDR (OMG XCDR1, as ROS 2 over DDS serialises messages) writer and reader.
//!
//! Layout: a 4-byte encapsulation header (`00 01 00 00` little endian, `00 00 00 00` big
//! endian), then the fields in declaration order. Each primitive is aligned to its own size,
//! counted from the end of the header. Strings are a u32 length that includes the NUL, the
//! bytes, then the NUL. Sequences are a u32 element count then the elements; fixed arrays have
//! no count. Byte sequences are copied in bulk, which is why this is hand-written.
//!
//! The reader never panics and never allocates from a length it has not checked against the
//! bytes that remain. Bytes after the last field are ignored (DDS may pad to 4 bytes).

use crate::error::BagError;

const CDR_BE: [u8; 2] = [0x00, 0x00];
const CDR_LE: [u8; 2] = [0x00, 0x01];
const HEADER_LEN: usize = 4;

/// A ROS 2 message type this crate can put in and take out of a bag.
pub trait RosMessage: Sized {
    /// Full ROS 2 type name, e.g. `"sensor_msgs/msg/PointCloud2"`.
    const TYPE: &'static str;
    /// The `ros2msg` schema text rosbag2 writes into MCAP for this type.
    const DEFINITION: &'static str;
    fn write_cdr(&self, w: &mut CdrWriter);
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, BagError>;
}

/// Serialises `message` to CDR little endian, encapsulation header included.
pub fn encode<M: RosMessage>(message: &M) -> Vec<u8> {
    let mut w = CdrWriter::new();
    message.write_cdr(&mut w);
    w.into_bytes()
}

/// Parses CDR bytes (little or big endian) into `M`.
pub fn decode<M: RosMessage>(bytes: &[u8]) -> Result<M, BagError> {
    let mut r = CdrReader::new(bytes, M::TYPE)?;
    M::read_cdr(&mut r)
}

/// Appends CDR little-endian fields to a buffer that starts with the encapsulation header.
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl CdrWriter {
    pub fn new() -> CdrWriter {
        CdrWriter::with_capacity(64)
    }

    pub fn with_capacity(payload_bytes: usize) -> CdrWriter {
        let mut buf = Vec::with_capacity(HEADER_LEN + payload_bytes);
        buf.extend_from_slice(&[CDR_LE[0], CDR_LE[1], 0, 0]);
        CdrWriter { buf }
    }

    pub fn into_bytes(self) -> Vec<u8> {
        self.buf
    }

    fn align(&mut self, size: usize) {
        let pos = self.buf.len() - HEADER_LEN;
        let pad = (size - pos % size) % size;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    pub fn write_u8(&mut self, value: u8) {
        self.buf.push(value);
    }

    pub fn write_bool(&mut self, value: bool) {
        self.buf.push(u8::from(value));
    }

    pub fn write_i32(&mut self, value: i32) {
        self.align(4);
        self.buf.extend_from_slice(&value.to_le_bytes());
    }

    pub fn write_u32(&mut self, value: u32) {
        self.align(4);
        self.buf.extend_from_slice(&value.to_le_bytes());
    }

    pub fn write_f32(&mut self, value: f32) {
        self.align(4);
        self.buf.extend_from_slice(&value.to_le_bytes());
    }

    pub fn write_f64(&mut self, value: f64) {
        self.align(8);
        self.buf.extend_from_slice(&value.to_le_bytes());
    }

    /// Writes a sequence's element count; the caller then writes the elements.
    pub fn write_seq_len(&mut self, len: usize) {
        // A message with 4 G elements in one sequence cannot be sent over ROS 2 either.
        let len = u32::try_from(len).expect("CDR sequences hold at most u32::MAX elements");
        self.write_u32(len);
    }

    pub fn write_string(&mut self, value: &str) {
        self.write_seq_len(value.len() + 1);
        self.buf.extend_from_slice(value.as_bytes());
        self.buf.push(0);
    }

    /// A `uint8[]` sequence, copied in one go.
    pub fn write_bytes(&mut self, value: &[u8]) {
        self.write_seq_len(value.len());
        self.buf.extend_from_slice(value);
    }

    /// A `float64[]` sequence.
    pub fn write_f64_seq(&mut self, values: &[f64]) {
        self.write_seq_len(values.len());
        self.write_f64_array(values);
    }

    /// A fixed `float64[N]` array: no count.
    pub fn write_f64_array(&mut self, values: &[f64]) {
        for &v in values {
            self.write_f64(v);
        }
    }
}

/// Reads CDR fields in order; every read names its field so errors can say what broke.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    payload: &'a [u8],
    pos: usize,
    big_endian: bool,
    type_name: &'static str,
}

impl<'a> CdrReader<'a> {
    /// Checks the encapsulation header; `type_name` is only used in error messages.
    pub fn new(bytes: &'a [u8], type_name: &'static str) -> Result<CdrReader<'a>, BagError> {
        let err =
            |problem: String| BagError::Cdr { type_name, at: None, field: "encapsulation header", offset: 0, problem };
        let Some((header, payload)) = bytes.split_first_chunk::<HEADER_LEN>() else {
            return Err(err(format!("message has {} bytes, fewer than the 4-byte header", bytes.len())));
        };
        let big_endian = match [header[0], header[1]] {
            CDR_LE => false,
            CDR_BE => true,
            other => {
                return Err(err(format!(
                    "header {:02x} {:02x} is neither CDR_LE (00 01) nor CDR_BE (00 00)",
                    other[0], other[1]
                )));
            }
        };
        Ok(CdrReader { payload, pos: 0, big_endian, type_name })
    }

    /// Bytes of payload consumed so far.
    pub fn position(&self) -> usize {
        self.pos
    }

    pub fn remaining(&self) -> usize {
        self.payload.len() - self.pos
    }

    fn error(&self, field: &'static str, problem: String) -> BagError {
        BagError::Cdr { type_name: self.type_name, at: None, field, offset: self.pos, problem }
    }

    fn take(&mut self, len: usize, field: &'static str) -> Result<&'a [u8], BagError> {
        if len > self.remaining() {
            return Err(self.error(
                field,
                format!("needs {len} bytes but only {} remain (truncated message or wrong type?)", self.remaining()),
            ));
        }
        let bytes = &self.payload[self.pos..self.pos + len];
        self.pos += len;
        Ok(bytes)
    }

    fn take_array<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], BagError> {
        let pad = (N - self.pos % N) % N;
        self.take(pad, field)?;
        let bytes = self.take(N, field)?;
        let mut out = [0u8; N];
        out.copy_from_slice(bytes);
        if self.big_endian {
            out.reverse();
        }
        // `out` is now little endian whatever the wire order was.
        Ok(out)
    }

    pub fn read_u8(&mut self, field: &'static str) -> Result<u8, BagError> {
        Ok(self.take(1, field)?[0])
    }

    pub fn read_bool(&mut self, field: &'static str) -> Result<bool, BagError> {
        match self.read_u8(field)? {
            0 => Ok(false),
            1 => Ok(true),
            other => {
                self.pos -= 1;
                Err(self.error(field, format!("bool byte is {other}, neither 0 nor 1")))
            }
        }
    }

    pub fn read_i32(&mut self, field: &'static str) -> Result<i32, BagError> {
        Ok(i32::from_le_bytes(self.take_array(field)?))
    }

    pub fn read_u32(&mut self, field: &'static str) -> Result<u32, BagError> {
        Ok(u32::from_le_bytes(self.take_array(field)?))
    }

    pub fn read_f32(&mut self, field: &'static str) -> Result<f32, BagError> {
        Ok(f32::from_le_bytes(self.take_array(field)?))
    }

    pub fn read_f64(&mut self, field: &'static str) -> Result<f64, BagError> {
        Ok(f64::from_le_bytes(self.take_array(field)?))
    }

    /// Reads a sequence count and checks that `count` elements of at least
    /// `min_element_bytes` each can still fit, so a garbage count cannot drive an allocation.
    pub fn read_seq_len(&mut self, field: &'static str, min_element_bytes: usize) -> Result<usize, BagError> {
        let count = self.read_u32(field)? as usize;
        let needed = count.saturating_mul(min_element_bytes.max(1));
        if needed > self.remaining() {
            return Err(self.error(
                field,
                format!(
                    "sequence of {count} elements needs at least {needed} bytes but only {} \
                     remain (truncated message or wrong type?)",
                    self.remaining()
                ),
            ));
        }
        Ok(count)
    }

    pub fn read_string(&mut self, field: &'static str) -> Result<String, BagError> {
        let len = self.read_seq_len(field, 1)?;
        if len == 0 {
            // Some DDS implementations write an empty string as length 0, without the NUL.
            return Ok(String::new());
        }
        let start = self.pos;
        let bytes = self.take(len, field)?;
        let Some((&0, text)) = bytes.split_last() else {
            self.pos = start;
            return Err(self.error(field, format!("string of {len} bytes does not end in NUL")));
        };
        match std::str::from_utf8(text) {
            Ok(text) => Ok(text.to_string()),
            Err(e) => {
                self.pos = start;
                Err(self.error(field, format!("string is not UTF-8: {e}")))
            }
        }
    }

    /// A `uint8[]` sequence, copied in one go.
    pub fn read_bytes(&mut self, field: &'static str) -> Result<Vec<u8>, BagError> {
        let len = self.read_seq_len(field, 1)?;
        Ok(self.take(len, field)?.to_vec())
    }

    /// A `float64[]` sequence.
    pub fn read_f64_seq(&mut self, field: &'static str) -> Result<Vec<f64>, BagError> {
        let len = self.read_seq_len(field, 8)?;
        let mut out = Vec::with_capacity(len);
        for _ in 0..len {
            out.push(self.read_f64(field)?);
        }
        Ok(out)
    }

    /// A fixed `float64[N]` array: no count.
    pub fn read_f64_array<const N: usize>(&mut self, field: &'static str) -> Result<[f64; N], BagError> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.read_f64(field)?;
        }
        Ok(out)
    }
}
