//! Synthetic buildings and robot recordings: procedural floorplans with clutter, a spinning
//! LiDAR and three cameras by ray casting, ground truth, written as a floorplan mesh and ROS 2
//! MCAP bags that the rest of planloc reads exactly as it reads a real robot's.
//!
//! Lands with issue 3.
