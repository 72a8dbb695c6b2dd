//! Reading meshes: [`load_mesh`] picks the format from the extension, [`parse_mesh`] reads bytes.
//!
//! Every format parser fills a [`Builder`], which fan-triangulates polygons, checks indices and
//! coordinates, and drops degenerate triangles, so the rules are the same for all formats.
//! Parsers never size an allocation by a count read from the file without first bounding it
//! by the bytes that remain.

mod obj;
mod off;
mod ply;
mod stl;
mod text;

use std::path::Path;

use nalgebra::Point3;

use crate::mesh::is_degenerate;
use crate::{MeshError, TriangleMesh};

/// The mesh file formats this crate reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MeshFormat {
    /// Stanford PLY: ascii, binary_little_endian, binary_big_endian.
    Ply,
    /// Wavefront OBJ (geometry only: `v` and `f`).
    Obj,
    /// STL, ASCII or binary.
    Stl,
    /// Object File Format (also COFF, NOFF, STOFF: the extra vertex data is ignored).
    Off,
}

impl MeshFormat {
    /// The format for a file extension without the dot, any case (`"PLY"`, `"obj"`).
    pub fn from_extension(extension: &str) -> Option<MeshFormat> {
        match extension.to_ascii_lowercase().as_str() {
            "ply" => Some(MeshFormat::Ply),
            "obj" => Some(MeshFormat::Obj),
            "stl" => Some(MeshFormat::Stl),
            "off" => Some(MeshFormat::Off),
            _ => None,
        }
    }

    /// The format for a path by its extension.
    pub fn from_path(path: &Path) -> Option<MeshFormat> {
        Self::from_extension(path.extension()?.to_str()?)
    }
}

/// A mesh as read from a file, with what the reader had to change.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadedMesh {
    pub mesh: TriangleMesh,
    /// Triangles dropped for a repeated index or an area below
    /// [`crate::DEGENERATE_AREA_M2`] (faces of fewer than 3 vertices count here too).
    pub degenerate_dropped: usize,
    /// Faces of more than 3 vertices that were fan-triangulated.
    pub polygons_triangulated: usize,
}

/// Reads a mesh file, choosing the format by its extension (`.ply .obj .stl .off`, any case).
pub fn load_mesh(path: &Path) -> Result<LoadedMesh, MeshError> {
    let format = MeshFormat::from_path(path).ok_or_else(|| MeshError::UnknownFormat {
        path: path.to_path_buf(),
        extension: path.extension().map(|e| e.to_string_lossy().into_owned()).unwrap_or_default(),
    })?;
    let bytes = std::fs::read(path).map_err(|source| MeshError::Io { path: path.to_path_buf(), source })?;
    parse_mesh(&bytes, format, &path.display().to_string())
}

/// Parses a mesh from the bytes of a file; `name_for_errors` names it in errors and logs.
pub fn parse_mesh(bytes: &[u8], format: MeshFormat, name_for_errors: &str) -> Result<LoadedMesh, MeshError> {
    let mut builder = Builder::new(name_for_errors);
    match format {
        MeshFormat::Ply => ply::parse(bytes, &mut builder)?,
        MeshFormat::Obj => obj::parse(bytes, &mut builder)?,
        MeshFormat::Stl => stl::parse(bytes, &mut builder)?,
        MeshFormat::Off => off::parse(bytes, &mut builder)?,
    }
    builder.finish()
}

/// Collects vertices and faces for one file and applies the common rules.
pub(crate) struct Builder<'a> {
    pub(crate) name: &'a str,
    vertices_m: Vec<Point3<f64>>,
    /// Indices not yet checked against the vertex count: a PLY face element may come first.
    triangles: Vec<[u32; 3]>,
    polygons_triangulated: usize,
    short_faces: usize,
}

impl<'a> Builder<'a> {
    fn new(name: &'a str) -> Self {
        Builder { name, vertices_m: Vec::new(), triangles: Vec::new(), polygons_triangulated: 0, short_faces: 0 }
    }

    pub(crate) fn vertex_count(&self) -> usize {
        self.vertices_m.len()
    }

    /// Reserves room for `count` more vertices, bounded by what `remaining_bytes` can hold.
    pub(crate) fn reserve_vertices(&mut self, count: u64, remaining_bytes: usize, min_bytes: usize) {
        self.vertices_m.reserve(bounded_capacity(count, remaining_bytes, min_bytes));
    }

    pub(crate) fn reserve_faces(&mut self, count: u64, remaining_bytes: usize, min_bytes: usize) {
        self.triangles.reserve(bounded_capacity(count, remaining_bytes, min_bytes));
    }

    /// Adds a vertex; `location` is only called to build an error.
    pub(crate) fn push_vertex(&mut self, xyz: [f64; 3], location: impl FnOnce() -> String) -> Result<(), MeshError> {
        if !xyz.iter().all(|c| c.is_finite()) {
            return Err(MeshError::NonFinite { name: self.name.to_owned(), location: location() });
        }
        if self.vertices_m.len() > u32::MAX as usize {
            return Err(self.malformed(location(), "more vertices than u32 indices can address"));
        }
        self.vertices_m.push(Point3::from(xyz));
        Ok(())
    }

    /// Checks a raw index from the file against the vertices read so far.
    pub(crate) fn check_index(&self, index: i64, location: impl FnOnce() -> String) -> Result<u32, MeshError> {
        if index >= 0 && (index as u64) < self.vertices_m.len() as u64 {
            Ok(index as u32)
        } else {
            Err(self.out_of_range(index, location()))
        }
    }

    /// Adds a polygon by fan triangulation. Indices are checked again in [`Builder::finish`].
    pub(crate) fn push_polygon(&mut self, indices: &[u32]) {
        match indices.len() {
            0..=2 => self.short_faces += 1,
            3 => self.triangles.push([indices[0], indices[1], indices[2]]),
            n => {
                self.polygons_triangulated += 1;
                for k in 1..n - 1 {
                    self.triangles.push([indices[0], indices[k], indices[k + 1]]);
                }
            }
        }
    }

    pub(crate) fn malformed(&self, location: String, what: impl Into<String>) -> MeshError {
        MeshError::Malformed { name: self.name.to_owned(), location, what: what.into() }
    }

    pub(crate) fn truncated(&self, what: impl Into<String>) -> MeshError {
        MeshError::Truncated { name: self.name.to_owned(), what: what.into() }
    }

    pub(crate) fn unsupported(&self, location: String, what: impl Into<String>) -> MeshError {
        MeshError::Unsupported { name: self.name.to_owned(), location, what: what.into() }
    }

    pub(crate) fn out_of_range(&self, index: i64, location: String) -> MeshError {
        MeshError::IndexOutOfRange { name: self.name.to_owned(), location, index, vertex_count: self.vertices_m.len() }
    }

    fn finish(self) -> Result<LoadedMesh, MeshError> {
        let n = self.vertices_m.len();
        // Formats that can reference vertices before defining them are checked here.
        for (t, tri) in self.triangles.iter().enumerate() {
            if let Some(&i) = tri.iter().find(|&&i| i as usize >= n) {
                return Err(self.out_of_range(i64::from(i), format!("triangle {t}")));
            }
        }
        let before = self.triangles.len();
        let vertices_m = self.vertices_m;
        let triangles: Vec<[u32; 3]> = self.triangles.into_iter().filter(|&t| !is_degenerate(&vertices_m, t)).collect();
        let degenerate_dropped = before - triangles.len() + self.short_faces;
        if degenerate_dropped > 0 {
            tracing::warn!(
                file = self.name,
                degenerate_dropped,
                "dropped degenerate triangles (repeated vertex or area below 1e-12 m^2)"
            );
        }
        if triangles.is_empty() {
            return Err(MeshError::Empty { name: self.name.to_owned(), degenerate_dropped });
        }
        Ok(LoadedMesh {
            mesh: TriangleMesh { vertices_m, triangles },
            degenerate_dropped,
            polygons_triangulated: self.polygons_triangulated,
        })
    }
}

/// `count`, but no more than `remaining_bytes` can hold at `min_bytes` per item.
fn bounded_capacity(count: u64, remaining_bytes: usize, min_bytes: usize) -> usize {
    let fit = remaining_bytes / min_bytes.max(1);
    usize::try_from(count).unwrap_or(usize::MAX).min(fit)
}

#[cfg(test)]
mod tests;
