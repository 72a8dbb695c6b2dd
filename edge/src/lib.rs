//! The robot node: reads its sensors, segments, localises in the floorplan by point-to-plane
//! ICP, makes pseudolabels, keeps them in a durable outbox until the cloud acks them, and swaps
//! in verified model updates.
//!
//! The algorithms are plain functions on plain data, testable without Zenoh or files:
//! [`icp`] (registration against the plan), [`filter`] (semantic filtering), [`projection`]
//! (LiDAR points into camera pixels), [`slic`] (superpixels) and [`pseudolabel`] (labels from the
//! localised scan and the plan, voted per superpixel; start at [`pseudolabel::pseudolabel_frame`]).
//! [`tracking`] follows the robot scan by scan (ICP from a prediction, a health score per scan,
//! recovery when lost) and [`relocalise`] finds it in the plan with no pose to start from.
//! [`sensors`] reads a ROS 2 bag as a stream of frames and [`localise`] runs the pipeline over it;
//! start reading at [`localise::localise_bag`]. [`pseudolabel::run`] labels a whole recording.
//! [`mission`] is the pipeline a robot runs, [`node`] the robot on Zenoh with its [`outbox`] and
//! verified model [`update`]s.

pub mod filter;
pub mod floorplan;
pub mod icp;
pub mod kdtree;
pub mod localise;
pub mod mission;
pub mod node;
pub mod outbox;
pub mod projection;
pub mod pseudolabel;
pub mod relocalise;
pub mod segmenter;
pub mod sensors;
pub mod slic;
pub mod tracking;
pub mod update;
