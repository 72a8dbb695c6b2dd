//! The robot node: reads its sensors, segments, localises in the floorplan by point-to-plane
//! ICP, makes pseudolabels, keeps them in a durable outbox until the cloud acks them, and swaps
//! in verified model updates.
//!
//! The algorithms are plain functions on plain data, testable without Zenoh or files:
//! [`icp`] (registration against the plan), [`filter`] (semantic filtering), [`slic`]
//! (superpixels). [`sensors`] reads a ROS 2 bag as a stream of frames and [`localise`] runs the
//! pipeline over it; start reading at [`localise::localise_bag`]. Pseudolabels, the outbox and
//! model updates land with issues 5 and 8.

pub mod filter;
pub mod floorplan;
pub mod icp;
pub mod kdtree;
pub mod localise;
pub mod outbox;
pub mod segmenter;
pub mod sensors;
pub mod slic;
