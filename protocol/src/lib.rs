//! The wire contract between planloc robots and the cloud, and the domain types both sides share.
//!
//! What is here: the Zenoh key expressions ([`keys`]), the messages a robot sends
//! ([`robot_to_cloud`]) and receives ([`cloud_to_robot`]), their CBOR codec ([`codec`]), and the
//! plain-data types they are made of: [`FloorplanId`], [`Pose`], [`PinholeCamera`], [`LabelMask`].
//!
//! What is never here: I/O, Zenoh sessions, algorithms. Every decoder returns a typed error on bad
//! bytes and never panics. Start at [`codec::decode`] and [`keys::Key::parse`].

pub mod camera;
pub mod cloud_to_robot;
pub mod codec;
pub mod floorplan;
pub mod keys;
pub mod label;
pub mod pose;
pub mod robot_to_cloud;

pub use camera::{Distortion, PinholeCamera};
pub use cloud_to_robot::{Ack, ModelManifest, Refusal};
pub use codec::{DecodeError, EncodeError, Message, WIRE_SCHEMA, decode, encode};
pub use floorplan::{FloorplanId, FloorplanIdError};
pub use keys::{Key, KeyError};
pub use label::{LabelError, LabelMask, load_image, load_png, png_values};
pub use pose::{Pose, compose, relative, renormalised};
pub use robot_to_cloud::{LocalisationHealth, PseudolabelFrame, RobotStatus};
