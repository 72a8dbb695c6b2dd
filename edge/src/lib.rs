//! The robot node: reads its sensors, segments, localises in the floorplan by point-to-plane
//! ICP, makes pseudolabels, keeps them in a durable outbox until the cloud acks them, and swaps
//! in verified model updates.
//!
//! Two levels, in two groups of modules:
//! - The algorithms, plain functions on plain data, testable without Zenoh or files:
//!   [`localise`] (ICP against the plan, semantic filter, projection, tracking and
//!   relocalisation; start at [`localise::localise_bag`]), [`pseudolabel`] (labels from the
//!   localised scan and the plan, voted per [`slic`] superpixel; start at
//!   [`pseudolabel::pseudolabel_frame`]), [`segmenter`] (the network on camera images) and
//!   [`floorplan`] (the plan's mesh and closest-point queries).
//! - The robot: [`sensors`] reads a ROS 2 bag as a stream of frames, [`mission`] is the pipeline
//!   a robot runs over it (localise, label, queue), [`node`] the robot on Zenoh with its durable
//!   [`outbox`] and verified model [`update`]s. Start at [`node::EdgeNode`].

// The algorithms.
pub mod floorplan;
pub mod localise;
pub mod pseudolabel;
pub mod segmenter;
pub mod slic;

// The robot.
pub mod mission;
pub mod node;
pub mod outbox;
pub mod ros_out;
pub mod sensors;
pub mod update;
