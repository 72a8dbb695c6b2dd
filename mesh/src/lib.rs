//! Triangle meshes of building floorplans: reading and writing them, and asking where a ray
//! hits them or which point of them is closest.
//!
//! A floorplan is a [`TriangleMesh`] in metres. [`load_mesh`] reads one from PLY (ascii and
//! both binary byte orders), OBJ, STL (ASCII and binary) or OFF, dropping degenerate
//! triangles and fan-triangulating polygons ([`LoadedMesh`] says how many), and fails with a
//! [`MeshError`] that names the file and the place in it, never with a panic.
//! [`write_ply_binary`] writes the project's exchange format. [`MeshIndex`] wraps parry3d's
//! BVH for the two queries localisation needs: [`MeshIndex::cast_ray`] (simulated LiDAR) and
//! [`MeshIndex::closest_point`] (point-to-plane residuals, foreground labelling), and can add
//! a voxel grid for the many bounded closest-point queries near a static plan
//! ([`MeshIndex::with_closest_point_grid`]); it is `Send + Sync` and meant to be shared by
//! rayon workers.
//!
//! What this crate must never do: registration or ICP (that is the edge node's), transport
//! or Zenoh, or files other than meshes (configs, images, bags live elsewhere). The public API
//! speaks nalgebra `f64`; parry3d's `f32` glam types stay inside `convert.rs` and `index.rs`.
//!
//! Where to start reading: `mesh.rs` (the data), `load/mod.rs` (the rules every format
//! follows, then one file per format), `index.rs` (the queries and how `f32` answers are
//! refined in `f64`), `grid.rs` (the closest-point grid and why its lists are exact).

mod convert;
mod error;
mod geometry;
mod grid;
mod index;
mod load;
mod mesh;
mod write;

pub use error::MeshError;
pub use index::{ClosestPoint, MeshIndex, RayHit};
pub use load::{LoadedMesh, MeshFormat, load_mesh, parse_mesh};
pub use mesh::{DEGENERATE_AREA_M2, TriangleMesh};
pub use write::{ply_binary_bytes, write_obj, write_ply_binary};
