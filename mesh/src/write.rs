//! Writing meshes: binary PLY (the project's exchange format) and OBJ (for viewing).

use std::fmt::Write as _;
use std::path::Path;

use crate::{MeshError, TriangleMesh};

/// The mesh as a `binary_little_endian` PLY: `float x y z` vertices and a
/// `list uchar int vertex_indices` face element.
///
/// Deterministic: the same mesh always gives the same bytes (no timestamps, no comments that
/// vary). Vertices are rounded to `f32`, as the format says: a PLY -> mesh -> PLY round trip is
/// exact, a mesh -> PLY -> mesh round trip is exact for coordinates that are already `f32`.
/// Writes the mesh as it is; [`write_ply_binary`] checks it first. Indices that do not fit an
/// `int` (more than 2^31 vertices) switch the index type to `uint`.
pub fn ply_binary_bytes(mesh: &TriangleMesh) -> Vec<u8> {
    let index_type = if mesh.vertices_m.len() > i32::MAX as usize { "uint" } else { "int" };
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment planloc-mesh\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\nelement face {}\n\
         property list uchar {index_type} vertex_indices\nend_header\n",
        mesh.vertices_m.len(),
        mesh.triangles.len()
    );
    let mut out = Vec::with_capacity(header.len() + 12 * mesh.vertices_m.len() + 13 * mesh.triangles.len());
    out.extend_from_slice(header.as_bytes());
    for p in &mesh.vertices_m {
        for c in [p.x, p.y, p.z] {
            out.extend_from_slice(&(c as f32).to_le_bytes());
        }
    }
    for t in &mesh.triangles {
        out.push(3);
        for i in t {
            // Same bits for `int` and `uint`: `int` is only used while every index fits it.
            out.extend_from_slice(&i.to_le_bytes());
        }
    }
    out
}

/// Writes [`ply_binary_bytes`] to `path` after checking the mesh with
/// [`TriangleMesh::validate`].
pub fn write_ply_binary(mesh: &TriangleMesh, path: &Path) -> Result<(), MeshError> {
    mesh.validate()?;
    write_file(path, &ply_binary_bytes(mesh))
}

/// Writes the mesh as Wavefront OBJ (`v` and `f` lines only). Coordinates are printed in the
/// shortest form that reads back to the same `f64`, so the round trip is exact.
pub fn write_obj(mesh: &TriangleMesh, path: &Path) -> Result<(), MeshError> {
    mesh.validate()?;
    let mut s = String::with_capacity(32 * mesh.vertices_m.len() + 24 * mesh.triangles.len());
    s.push_str("# planloc-mesh\n");
    for p in &mesh.vertices_m {
        // Writing to a String cannot fail.
        let _ = writeln!(s, "v {} {} {}", p.x, p.y, p.z);
    }
    for t in &mesh.triangles {
        let _ = writeln!(s, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1);
    }
    write_file(path, s.as_bytes())
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), MeshError> {
    std::fs::write(path, bytes).map_err(|source| MeshError::Io { path: path.to_path_buf(), source })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{MeshFormat, load_mesh, parse_mesh};
    use nalgebra::Point3;

    fn mesh() -> TriangleMesh {
        TriangleMesh::new(
            vec![
                Point3::new(0.0, 0.0, 0.0),
                Point3::new(1.5, -2.25, 0.125),
                Point3::new(-3.0, 4.0, f64::from(1e-3_f32)),
                Point3::new(10.0, 10.0, 10.0),
            ],
            vec![[0, 1, 2], [1, 3, 2]],
        )
        .unwrap()
    }

    #[test]
    fn ply_round_trip_is_exact_and_bytes_deterministic() {
        let m = mesh();
        let bytes = ply_binary_bytes(&m);
        assert_eq!(bytes, ply_binary_bytes(&m.clone()));
        let back = parse_mesh(&bytes, MeshFormat::Ply, "mem.ply").unwrap();
        assert_eq!(back.mesh, m);
        assert_eq!(back.degenerate_dropped, 0);
        assert_eq!(ply_binary_bytes(&back.mesh), bytes);

        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.PLY");
        write_ply_binary(&m, &path).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), bytes);
        assert_eq!(load_mesh(&path).unwrap().mesh, m);
    }

    #[test]
    fn obj_round_trip_is_exact_in_f64() {
        let mut m = mesh();
        m.vertices_m[1].x = 0.1 + 0.2; // not an f32, not a short decimal
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.obj");
        write_obj(&m, &path).unwrap();
        assert_eq!(load_mesh(&path).unwrap().mesh, m);
    }

    #[test]
    fn writers_refuse_invalid_meshes_and_report_io_errors() {
        let mut m = mesh();
        m.triangles.push([0, 1, 9]);
        let dir = tempfile::tempdir().unwrap();
        let e = write_ply_binary(&m, &dir.path().join("x.ply")).unwrap_err();
        assert!(matches!(e, MeshError::InvalidMesh { .. }), "{e}");
        let e = write_ply_binary(&mesh(), &dir.path().join("no/such/dir.ply")).unwrap_err();
        assert!(matches!(e, MeshError::Io { .. }), "{e}");
        assert!(e.to_string().contains("dir.ply"), "{e}");
    }
}
