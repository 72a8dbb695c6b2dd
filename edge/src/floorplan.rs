//! The building plan a robot localises in: the mesh, its BVH and its floorplan ID.

use crate::localise::relocalise::WallMap;
use planloc_mesh::{MeshError, MeshIndex, TriangleMesh, load_mesh};
use planloc_protocol::FloorplanId;
use std::path::{Path, PathBuf};

/// Cell edge of the plan's closest-point grid, metres: queries test one or two triangles, and
/// an office's grid takes some 100 ms and 1 MB (20 cm cells query no faster and cost twice).
pub const PLAN_GRID_CELL_M: f64 = 0.25;

/// Closest-point queries up to this distance use the grid (larger ones the BVH): ICP's
/// association limit (DESIGN section 5) covers pseudolabelling's 0.1 m too.
pub const PLAN_GRID_REACH_M: f64 = 2.0;

pub struct Floorplan {
    pub path: PathBuf,
    /// Hex SHA-256 of the file's bytes: the continual-learning task of this building.
    pub id: FloorplanId,
    pub index: MeshIndex,
    /// The plan's walls from above, for global localisation and recovery (`None`: the plan has
    /// no walls, and a robot in it needs an initial pose).
    pub walls: Option<WallMap>,
    /// Degenerate triangles dropped while loading.
    pub degenerate_dropped: usize,
}

#[derive(Debug, thiserror::Error)]
pub enum FloorplanError {
    #[error("reading floorplan {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error(transparent)]
    Mesh(#[from] MeshError),
}

impl Floorplan {
    /// Loads a PLY, OBJ, STL or OFF plan (metres, z up).
    pub fn load(path: &Path) -> Result<Floorplan, FloorplanError> {
        let bytes = std::fs::read(path).map_err(|source| FloorplanError::Read { path: path.into(), source })?;
        let loaded = load_mesh(path)?;
        if loaded.degenerate_dropped > 0 {
            tracing::warn!("{}: dropped {} degenerate triangles", path.display(), loaded.degenerate_dropped);
        }
        let mut plan = Floorplan::from_mesh(path, FloorplanId::from_mesh_bytes(&bytes), loaded.mesh)?;
        plan.degenerate_dropped = loaded.degenerate_dropped;
        Ok(plan)
    }

    /// The plan of a mesh already in memory, known as `path` with floorplan ID `id`: its BVH,
    /// closest-point grid and wall map.
    pub fn from_mesh(path: &Path, id: FloorplanId, mesh: TriangleMesh) -> Result<Floorplan, FloorplanError> {
        let walls = WallMap::new(&mesh);
        Ok(Floorplan {
            path: path.into(),
            walls,
            id,
            index: MeshIndex::from_mesh(mesh)?.with_closest_point_grid(PLAN_GRID_CELL_M, PLAN_GRID_REACH_M),
            degenerate_dropped: 0,
        })
    }
}
