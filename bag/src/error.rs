//! `BagError`: every way reading or writing a bag can fail, each naming the thing, the place
//! and, where there is one, the fix.

use std::fmt;
use std::path::PathBuf;

/// Where in a bag a message came from, attached to message-level errors by [`BagError::at`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MessageAt {
    pub topic: String,
    pub log_time_ns: u64,
}

/// Renders " on /topic at 123 ns", or nothing when the message's place is unknown.
struct AtSuffix<'a>(&'a Option<MessageAt>);

impl fmt::Display for AtSuffix<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some(at) => write!(f, " on {} at {} ns", at.topic, at.log_time_ns),
            None => Ok(()),
        }
    }
}

fn at_suffix(at: &Option<MessageAt>) -> AtSuffix<'_> {
    AtSuffix(at)
}

/// What is wrong with a `sensor_msgs/msg/PointCloud2` that `read_xyz` was asked to read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PointCloudProblem {
    #[error(
        "point_step {point_step} but fields need {needed} (field {field} ends at byte {needed}); \
         fix point_step or the field offsets"
    )]
    PointStepTooSmall { point_step: u32, needed: u64, field: String },
    #[error(
        "width {width} x point_step {point_step} = {row_bytes} bytes does not fit in \
         row_step {row_step}"
    )]
    RowStepTooSmall { width: u32, point_step: u32, row_step: u32, row_bytes: u64 },
    #[error(
        "data has {data_len} bytes but height {height} x row_step {row_step} needs {needed}; \
         the cloud is truncated"
    )]
    DataTruncated { data_len: usize, height: u32, row_step: u32, needed: u64 },
    #[error("no field named {field} (fields: [{available}]); read_xyz needs x, y and z")]
    MissingField { field: &'static str, available: String },
    #[error("field {field} has datatype {datatype} ({datatype_name}), read_xyz needs FLOAT32 (7) or FLOAT64 (8)")]
    FieldNotFloat { field: &'static str, datatype: u8, datatype_name: &'static str },
}

/// What is wrong with a `sensor_msgs/msg/Image` being built or converted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ImageProblem {
    #[error("encoding {encoding:?} is not supported; to_rgb8 reads rgb8, bgr8 and mono8")]
    UnsupportedEncoding { encoding: String },
    #[error(
        "{encoding} {width}x{height} needs step >= {min_step} bytes, got step {step}; \
         fix the step field"
    )]
    StepTooSmall { encoding: String, width: u32, height: u32, step: u32, min_step: u64 },
    #[error("{encoding} {width}x{height} with step {step} needs {needed} bytes of data, got {data_len}")]
    DataTooShort { encoding: String, width: u32, height: u32, step: u32, needed: u64, data_len: usize },
    #[error("{encoding} {width}x{height} needs exactly {expected} bytes of pixels, got {data_len}")]
    WrongPixelCount { encoding: &'static str, width: u32, height: u32, expected: u64, data_len: usize },
}

#[derive(Debug, thiserror::Error)]
pub enum BagError {
    #[error("cannot {action} {path}: {source}")]
    Io {
        action: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {doing}: {source}")]
    Mcap {
        path: PathBuf,
        doing: &'static str,
        #[source]
        source: mcap::McapError,
    },
    #[error("{path}: {doing}: {source}")]
    Sqlite {
        path: PathBuf,
        doing: &'static str,
        // Boxed: rusqlite's error is large, and every Result of the crate carries this enum.
        #[source]
        source: Box<rusqlite::Error>,
    },
    /// The bag or its layout is wrong in a way the MCAP library does not see.
    #[error("{path}: {problem}")]
    Bag { path: PathBuf, problem: String },
    #[error(
        "{type_name} CDR{}: field {field} at payload byte {offset}: {problem}",
        at_suffix(.at)
    )]
    Cdr { type_name: &'static str, at: Option<MessageAt>, field: &'static str, offset: usize, problem: String },
    #[error("PointCloud2{}: {problem}", at_suffix(.at))]
    PointCloud { at: Option<MessageAt>, problem: PointCloudProblem },
    #[error("Image{}: {problem}", at_suffix(.at))]
    Image { at: Option<MessageAt>, problem: ImageProblem },
    #[error("{path}: no topic {topic} (topics: [{available}])")]
    UnknownTopic { path: PathBuf, topic: String, available: String },
    #[error(
        "{path}: topic {topic} holds {bag_type}, not {requested}; read it as {bag_type} \
         or pick another topic"
    )]
    WrongType { path: PathBuf, topic: String, bag_type: String, requested: &'static str },
    #[error("{path}: topic {topic} uses message encoding {encoding:?}; planloc-bag decodes only cdr")]
    NotCdr { path: PathBuf, topic: String, encoding: String },
    #[error(
        "{path}: topic {topic} was first written as {existing}; cannot also write {requested} \
         to it, use a separate topic"
    )]
    TopicTypeConflict { path: PathBuf, topic: String, existing: &'static str, requested: &'static str },
}

impl BagError {
    /// Names the topic and log time of the message a message-level error (CDR, point cloud,
    /// image) came from; other errors are returned unchanged.
    pub fn at(self, topic: &str, log_time_ns: u64) -> BagError {
        let place = Some(MessageAt { topic: topic.to_string(), log_time_ns });
        match self {
            BagError::Cdr { type_name, field, offset, problem, .. } => {
                BagError::Cdr { type_name, at: place, field, offset, problem }
            }
            BagError::PointCloud { problem, .. } => BagError::PointCloud { at: place, problem },
            BagError::Image { problem, .. } => BagError::Image { at: place, problem },
            other => other,
        }
    }
}
