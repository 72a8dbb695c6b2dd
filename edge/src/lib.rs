//! The robot node: reads its sensors, segments, localises in the floorplan by point-to-plane
//! ICP, makes pseudolabels, keeps them in a durable outbox until the cloud acks them, and swaps
//! in verified model updates.
//!
//! Lands with issues 4, 5 and 8; the algorithms will be plain functions on plain data.

pub mod filter;
pub mod floorplan;
pub mod icp;
pub mod kdtree;
pub mod localise;
pub mod sensors;
pub mod slic;
