//! Fuzzing the mesh readers: PLY (ascii, binary little and big endian), OBJ, STL (ascii and
//! binary) and OFF, each seeded with a small floorplan written in that format. See
//! `fuzz/harness.rs` for the mutations. CI runs a slice of each; the `#[ignore]`d test runs
//! 10^6 inputs a format:
//!
//! `PLANLOC_FUZZ_INPUTS=1000000 cargo test --release -p planloc-mesh --test fuzz -- --ignored --test-threads 1`

#[path = "../../fuzz/harness.rs"]
mod harness;

use std::fmt::Write as _;

use harness::{Mutator, fuzz, long_run_inputs};
use nalgebra::Point3;
use planloc_mesh::{MeshFormat, TriangleMesh, parse_mesh, ply_binary_bytes, write_obj};

const CI_INPUTS: u64 = 5000;

/// A floorplan as `planloc sim` builds them, shrunk: a floor, four walls and a pillar, each a
/// box of 12 triangles.
fn floorplan() -> TriangleMesh {
    let boxes = [
        ([0.0, 0.0, -0.1], [6.0, 4.0, 0.0]),
        ([0.0, 0.0, 0.0], [6.0, 0.1, 2.5]),
        ([0.0, 3.9, 0.0], [6.0, 4.0, 2.5]),
        ([0.0, 0.0, 0.0], [0.1, 4.0, 2.5]),
        ([5.9, 0.0, 0.0], [6.0, 4.0, 2.5]),
        ([2.8, 1.8, 0.0], [3.2, 2.2, 2.5]),
    ];
    let mut vertices = Vec::new();
    let mut triangles = Vec::new();
    for (lo, hi) in boxes {
        let base = vertices.len() as u32;
        for i in 0..8 {
            let pick = |axis: usize| if i >> axis & 1 == 1 { hi[axis] } else { lo[axis] };
            vertices.push(Point3::new(pick(0), pick(1), pick(2)));
        }
        for q in [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]] {
            triangles.push([base + q[0], base + q[1], base + q[2]]);
            triangles.push([base + q[0], base + q[2], base + q[3]]);
        }
    }
    TriangleMesh::new(vertices, triangles).unwrap()
}

fn ply_ascii(mesh: &TriangleMesh) -> Vec<u8> {
    let mut s = format!(
        "ply\nformat ascii 1.0\ncomment floorplan\nelement vertex {}\nproperty float x\nproperty float y\n\
         property float z\nproperty uchar red\nelement face {}\nproperty list uchar int vertex_indices\n\
         element edge 1\nproperty int vertex1\nproperty int vertex2\nend_header\n",
        mesh.vertices_m.len(),
        mesh.triangles.len()
    );
    for p in &mesh.vertices_m {
        let _ = writeln!(s, "{} {} {} 200", p.x, p.y, p.z);
    }
    for t in &mesh.triangles {
        let _ = writeln!(s, "3 {} {} {}", t[0], t[1], t[2]);
    }
    (s + "0 1\n").into_bytes()
}

/// The project's own binary PLY turned big endian, with a double and a list property added to
/// the vertices so the readers skip what they do not use.
fn ply_big_endian(mesh: &TriangleMesh) -> Vec<u8> {
    let mut out = format!(
        "ply\nformat binary_big_endian 1.0\nelement vertex {}\nproperty double z\nproperty float x\n\
         property list uchar ushort tags\nproperty float y\nelement face {}\nproperty uint flags\n\
         property list int uint vertex_index\nend_header\n",
        mesh.vertices_m.len(),
        mesh.triangles.len()
    )
    .into_bytes();
    for p in &mesh.vertices_m {
        out.extend_from_slice(&p.z.to_be_bytes());
        out.extend_from_slice(&(p.x as f32).to_be_bytes());
        out.extend_from_slice(&[1, 0, 9]);
        out.extend_from_slice(&(p.y as f32).to_be_bytes());
    }
    for t in &mesh.triangles {
        out.extend_from_slice(&7u32.to_be_bytes());
        out.extend_from_slice(&3i32.to_be_bytes());
        for i in t {
            out.extend_from_slice(&i.to_be_bytes());
        }
    }
    out
}

fn obj(mesh: &TriangleMesh) -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("floorplan.obj");
    write_obj(mesh, &path).unwrap();
    let mut bytes = std::fs::read(&path).unwrap();
    // The forms other writers use: `i/t/n`, `i//n`, negative indices, other statements.
    bytes.extend_from_slice(
        b"vt 0 0\nvn 0 0 1\no extra\ng walls\nusemtl grey\nf 1/1/1 2/1/1 3/1/1\nf -1//1 -2//1 -3//1\n",
    );
    bytes
}

fn corners(mesh: &TriangleMesh) -> impl Iterator<Item = [Point3<f64>; 3]> + '_ {
    (0..mesh.triangles.len()).map(|i| mesh.triangle(i))
}

fn stl_ascii(mesh: &TriangleMesh) -> Vec<u8> {
    let mut s = String::from("solid floorplan\n");
    for t in corners(mesh) {
        s += "facet normal 0 0 1\nouter loop\n";
        for p in t {
            let _ = writeln!(s, "vertex {} {} {}", p.x, p.y, p.z);
        }
        s += "endloop\nendfacet\n";
    }
    (s + "endsolid floorplan\n").into_bytes()
}

fn stl_binary(mesh: &TriangleMesh) -> Vec<u8> {
    let mut out = b"solid binary, as many CAD tools start it".to_vec();
    out.resize(80, 0);
    out.extend_from_slice(&(mesh.triangles.len() as u32).to_le_bytes());
    for t in corners(mesh) {
        out.extend_from_slice(&[0; 12]);
        for p in t {
            for c in [p.x, p.y, p.z] {
                out.extend_from_slice(&(c as f32).to_le_bytes());
            }
        }
        out.extend_from_slice(&[0; 2]);
    }
    out
}

fn off(mesh: &TriangleMesh) -> Vec<u8> {
    let mut s = format!("COFF\n# floorplan\n{} {} 0\n", mesh.vertices_m.len(), mesh.triangles.len());
    for p in &mesh.vertices_m {
        let _ = writeln!(s, "{} {} {} 128 128 128 255", p.x, p.y, p.z);
    }
    for t in &mesh.triangles {
        let _ = writeln!(s, "3 {} {} {}", t[0], t[1], t[2]);
    }
    s.into_bytes()
}

/// Keywords of the text formats: headers, elements, types, statements.
const TOKENS: [&[u8]; 24] = [
    b"ply\n",
    b"format ascii 1.0\n",
    b"format binary_little_endian 1.0\n",
    b"element vertex 1\n",
    b"element face 1\n",
    b"property float x\n",
    b"property list uchar int vertex_indices\n",
    b"property list uint uint vertex_indices\n",
    b"property double y\n",
    b"end_header\n",
    b"v ",
    b"f ",
    b"f 1 2 3 4 5 6 7 8 9\n",
    b"-2147483648",
    b"solid",
    b"facet normal",
    b"outer loop",
    b"vertex",
    b"endloop",
    b"endfacet",
    b"endsolid",
    b"OFF",
    b"NOFF",
    b"#",
];

fn fuzz_format(name: &str, format: MeshFormat, seeds: Vec<Vec<u8>>, inputs: u64) {
    for seed in &seeds {
        parse_mesh(seed, format, name).unwrap_or_else(|e| panic!("the seed must parse: {e}"));
    }
    let mutator = Mutator::new(&seeds, &TOKENS);
    fuzz(&format!("mesh-{name}"), inputs, &mutator, |bytes| parse_mesh(bytes, format, name).is_ok());
}

fn fuzz_meshes(inputs: u64) {
    let mesh = floorplan();
    fuzz_format("ply-ascii", MeshFormat::Ply, vec![ply_ascii(&mesh)], inputs);
    fuzz_format("ply-binary", MeshFormat::Ply, vec![ply_binary_bytes(&mesh), ply_big_endian(&mesh)], inputs);
    fuzz_format("obj", MeshFormat::Obj, vec![obj(&mesh)], inputs);
    fuzz_format("stl-ascii", MeshFormat::Stl, vec![stl_ascii(&mesh)], inputs);
    fuzz_format("stl-binary", MeshFormat::Stl, vec![stl_binary(&mesh)], inputs);
    fuzz_format("off", MeshFormat::Off, vec![off(&mesh)], inputs);
}

#[test]
fn meshes_ci_slice() {
    fuzz_meshes(CI_INPUTS);
}

#[test]
#[ignore = "10^6 inputs a format: run by hand, see the module doc"]
fn meshes_long() {
    fuzz_meshes(long_run_inputs());
}
