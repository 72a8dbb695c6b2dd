//! Synthetic buildings and robot recordings, read by the rest of planloc exactly as it reads a
//! real robot's bags.
//!
//! A [`building::Building`] has a floorplan (structure only) and a built world: the structure a
//! few centimetres off the plan, an unplanned partition, and the clutter of its [`Style`].
//! [`render::Scene`] ray-casts that world for a spinning LiDAR and three cameras (one BVH, so
//! images and scans agree) with ground-truth labels; [`trajectory`] drives a robot through free
//! space. Start at [`record::simulate`], which writes `floorplan.ply`, `world.json` and one ROS 2
//! bag per drive. With [`SimConfig::floorplan`] the building is the user's own plan, furnished
//! with the style's clutter by [`building::from_floorplan`]. Never here: localisation, learning,
//! networking.

pub mod building;
pub mod realism;
pub mod record;
pub mod render;
pub mod rig;
pub mod sensor_effects;
pub mod shapes;
pub mod style;
pub mod texture;
pub mod trajectory;

pub use realism::{Effects, Realism};
pub use record::{SimConfig, SimError, SourceFloorplan, TrajectoryInfo, WorldInfo, simulate};
pub use style::Style;
