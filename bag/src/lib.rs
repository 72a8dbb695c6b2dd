//! planloc-bag: ROS 2 bags in and out of planloc.
//!
//! Writes rosbag2 bags in MCAP storage (a bag directory with `metadata.yaml` and one `.mcap`) and
//! reads them in MCAP or sqlite3 (`.db3`) storage, split or not, for the few ROS 2 messages
//! planloc uses: point clouds, images,
//! camera info, poses and transforms. Messages are plain Rust structs mirroring the ROS 2
//! definitions field for field; they are serialised with a small hand-written CDR codec and
//! stored with the `ros2msg` schemas rosbag2 writes, so ROS 2 tools, Python `rosbags` and any
//! MCAP reader open the bags this crate writes, and this crate opens theirs.
//!
//! It never talks to a network (no Zenoh, no DDS), never needs a ROS installation, and holds
//! no algorithms: turning clouds and images into anything else is for the crates that use it.
//!
//! Where to start reading:
//! - [`BagWriter`] (`writer.rs`): `create`, `write`, `finish`.
//! - [`BagReader`] (`reader.rs`): `open`, `topics`, `messages`, `read_topic`; the storage
//!   formats under it in `mcap_file.rs` and `sqlite_file.rs`.
//! - [`messages`]: the message structs and their helpers ([`PointCloud2::read_xyz`],
//!   [`Image::to_rgb8`]); `visualization.rs`: [`Marker`] and coloured clouds for viewers; `localisation.rs`:
//!   [`PoseWithCovarianceStamped`] and [`DiagnosticArray`], what a localiser publishes.
//! - [`cdr`]: the wire format and the [`RosMessage`] trait a new message type implements.
//! - `geometry.rs`: `Pose`, `PoseStamped` and `Transform` to and from nalgebra isometries.
//! - [`BagError`] (`error.rs`): every failure, naming the file, topic or field.
#![deny(unsafe_code)]

pub mod cdr;
mod error;
mod geometry;
mod mcap_file;
#[macro_use]
pub mod messages;
mod localisation;
mod reader;
mod sqlite_file;
mod visualization;
mod writer;

#[cfg(test)]
mod tests;

pub use cdr::{CdrReader, CdrWriter, RosMessage, decode, encode};
pub use error::{BagError, ImageProblem, MessageAt, PointCloudProblem};
pub use localisation::{DiagnosticArray, DiagnosticStatus, KeyValue, PoseWithCovariance, PoseWithCovarianceStamped};
pub use messages::{
    CameraInfo, CompressedImage, Header, Image, Point, PointCloud2, PointField, Pose, PoseStamped, Quaternion,
    RegionOfInterest, TFMessage, Time, Transform, TransformStamped, Vector3,
};
pub use reader::{BagReader, Messages, RawMessage, Stamped, TopicInfo, TopicMessages, same_type};
pub use visualization::{ColorRgba, Marker};
pub use writer::{BagSummary, BagWriter};
