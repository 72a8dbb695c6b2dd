//! The building plan a robot localises in: the mesh, its BVH and its floorplan ID.

use planloc_mesh::{MeshError, MeshIndex, load_mesh};
use planloc_protocol::FloorplanId;
use std::path::{Path, PathBuf};

pub struct Floorplan {
    pub path: PathBuf,
    /// Hex SHA-256 of the file's bytes: the continual-learning task of this building.
    pub id: FloorplanId,
    pub index: MeshIndex,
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
        Ok(Floorplan {
            path: path.into(),
            id: FloorplanId::from_mesh_bytes(&bytes),
            index: MeshIndex::from_mesh(loaded.mesh)?,
            degenerate_dropped: loaded.degenerate_dropped,
        })
    }
}
