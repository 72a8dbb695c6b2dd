//! planloc-ros2: ROS 2 over Zenoh, the way `rmw_zenoh` (ROS 2 Jazzy's Zenoh middleware) carries it,
//! without a ROS installation.
//!
//! A ROS 2 topic is a Zenoh key `<domain>/<topic>/<dds type>/<type hash>`, e.g.
//! `0/lidar/points/sensor_msgs::msg::dds_::PointCloud2_/RIHS01_9198…`; the payload is the
//! message's CDR (what [`planloc_bag::encode`] writes); every publication carries a 33-byte
//! [`Attachment`] (sequence number, source time, publisher id); entities announce themselves with
//! liveliness tokens under `@ros2_lv/<domain>/…` so `ros2 topic list` finds them. Transient-local
//! topics (`/tf_static`) are kept in publication caches a late subscriber queries
//! (`<key>/@adv/pub/**`). See ros2/rmw_zenoh's `docs/design.md`.
//!
//! Where to start reading:
//! - `names.rs`: [`topic_key`], [`dds_type_name`], [`type_hash`], [`liveliness_token`].
//! - `attachment.rs`: [`Attachment`].
//! - `link.rs`: [`RosLink`], a Zenoh session to the robot's router: subscribe to topics into one
//!   bounded channel, fetch transient-local history, publish messages.
#![deny(unsafe_code)]

mod attachment;
mod link;
mod names;

pub use attachment::Attachment;
pub use link::{LinkError, RosLink, RosPublisher, TopicMessage};
pub use names::{
    EntityKind, JAZZY_TYPE_HASHES, dds_type_name, liveliness_token, parse_topic_key, ros_type_name, topic_key,
    type_hash,
};
pub use planloc_config::RosDistro;
