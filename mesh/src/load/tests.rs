//! The same unit cube in every format, the common rules, and no panics on any input.

use nalgebra::{Point3, Vector3};
use proptest::prelude::*;

use crate::{LoadedMesh, MeshError, MeshFormat, TriangleMesh, load_mesh, parse_mesh};

/// Corner `i` of the unit cube is `(i & 1, i >> 1 & 1, i >> 2 & 1)`.
fn corner(i: usize) -> [f64; 3] {
    [(i & 1) as f64, (i >> 1 & 1) as f64, (i >> 2 & 1) as f64]
}

/// The six faces, counter-clockwise seen from outside.
const QUADS: [[u32; 4]; 6] = [
    [0, 2, 3, 1], // z = 0
    [4, 5, 7, 6], // z = 1
    [0, 1, 5, 4], // y = 0
    [2, 6, 7, 3], // y = 1
    [0, 4, 6, 2], // x = 0
    [1, 3, 7, 5], // x = 1
];

fn cube_triangles() -> Vec<[u32; 3]> {
    QUADS.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect()
}

/// Area 6, unit bounds, 12 triangles, every normal pointing out of the cube.
fn assert_unit_cube(m: &LoadedMesh, what: &str) {
    let mesh = &m.mesh;
    mesh.validate().unwrap();
    assert_eq!(mesh.triangles.len(), 12, "{what}");
    assert!((mesh.total_area_m2() - 6.0).abs() < 1e-12, "{what}");
    let (min, max) = mesh.bounds();
    assert_eq!((min, max), (Point3::origin(), Point3::new(1.0, 1.0, 1.0)), "{what}");
    let centre = Point3::new(0.5, 0.5, 0.5);
    for i in 0..12 {
        let t = mesh.triangle(i);
        let centroid = Point3::from((t[0].coords + t[1].coords + t[2].coords) / 3.0);
        let out = (centroid - centre).normalize();
        assert!(mesh.triangle_normal(i).dot(&out) > 0.5, "{what}: triangle {i} points in");
    }
    assert_eq!(m.degenerate_dropped, 0, "{what}");
}

fn ply_ascii() -> String {
    let mut s = String::from(
        "ply\nformat ascii 1.0\ncomment unit cube\nobj_info test\nelement vertex 8\n\
         property float x\nproperty float y\nproperty float z\nproperty uchar red\n\
         element face 12\nproperty list uchar int vertex_indices\n\
         element edge 1\nproperty int vertex1\nproperty int vertex2\nend_header\n",
    );
    for i in 0..8 {
        let [x, y, z] = corner(i);
        s += &format!("{x} {y} {z} 255\n");
    }
    for t in cube_triangles() {
        s += &format!("3 {} {} {}\n", t[0], t[1], t[2]);
    }
    s + "0 1\n"
}

/// Binary PLY with properties in an odd order, doubles, extra properties and elements.
fn ply_binary(big_endian: bool) -> Vec<u8> {
    let format = if big_endian { "binary_big_endian" } else { "binary_little_endian" };
    let mut out = format!(
        "ply\nformat {format} 1.0\ncomment odd order\nelement material 1\n\
         property list uchar float rgb\nelement vertex 8\nproperty double z\n\
         property float nx\nproperty double x\nproperty list ushort uchar tags\n\
         property double y\nelement face 6\nproperty int flags\n\
         property list int ushort vertex_index\nend_header\n"
    )
    .into_bytes();
    macro_rules! put {
        ($v:expr) => {
            if big_endian { out.extend_from_slice(&$v.to_be_bytes()) } else { out.extend_from_slice(&$v.to_le_bytes()) }
        };
    }
    out.push(3);
    for c in [0.1f32, 0.2, 0.3] {
        put!(c);
    }
    for i in 0..8 {
        let [x, y, z] = corner(i);
        put!(z);
        put!(0.5f32);
        put!(x);
        put!(2u16);
        out.extend_from_slice(&[7, 8]);
        put!(y);
    }
    for q in QUADS {
        put!(-1i32);
        put!(4i32);
        for i in q {
            put!(i as u16);
        }
    }
    out
}

fn obj() -> String {
    let mut s = String::from("# cube\nmtllib none.mtl\no cube\n");
    for i in 0..8 {
        let [x, y, z] = corner(i);
        s += &format!("v {x} {y} {z}\n");
    }
    s += "vt 0 0\nvn 0 0 1\ng sides\nusemtl grey\ns off\n";
    // One quad with `i/t/n`, one with negative indices, the rest as triangles.
    let q = QUADS[0].map(|i| i + 1);
    s += &format!("f {}/1/1 {}/1/1 {}/1/1 {}/1/1\n", q[0], q[1], q[2], q[3]);
    let q = QUADS[1].map(|i| i as i64 - 8);
    s += &format!("f {}//1 {}//1 {}//1 {}//1\n", q[0], q[1], q[2], q[3]);
    for t in &cube_triangles()[4..] {
        s += &format!("f {}/1 {} {}/1/1\n", t[0] + 1, t[1] + 1, t[2] + 1);
    }
    s + "l 1 2\n"
}

fn stl_ascii() -> String {
    let mut s = String::from("solid cube by test\n");
    for t in cube_triangles() {
        s += "  facet normal 0 0 0\n    outer loop\n";
        for i in t {
            let [x, y, z] = corner(i as usize);
            s += &format!("      vertex {x:e} {y} {z}\n");
        }
        s += "    endloop\n  endfacet\n";
    }
    s + "endsolid cube by test\n"
}

fn stl_binary() -> Vec<u8> {
    let mut out = b"solid but binary".to_vec();
    out.resize(80, b' ');
    out.extend_from_slice(&12u32.to_le_bytes());
    for t in cube_triangles() {
        out.extend_from_slice(&[0; 12]);
        for i in t {
            for c in corner(i as usize) {
                out.extend_from_slice(&(c as f32).to_le_bytes());
            }
        }
        out.extend_from_slice(&[0, 0]);
    }
    out
}

fn off() -> String {
    let mut s = String::from("OFF # unit cube\n# vertices faces edges\n\n8 6 12\n");
    for i in 0..8 {
        let [x, y, z] = corner(i);
        s += &format!("{x} {y} {z}  # corner {i}\n");
    }
    for q in QUADS {
        s += &format!("4 {} {} {} {} 0.5 0.5 0.5\n", q[0], q[1], q[2], q[3]);
    }
    s
}

/// Every fixture: its format, a file name and its bytes.
fn fixtures() -> Vec<(MeshFormat, &'static str, Vec<u8>)> {
    vec![
        (MeshFormat::Ply, "ascii.ply", ply_ascii().into_bytes()),
        (MeshFormat::Ply, "le.ply", ply_binary(false)),
        (MeshFormat::Ply, "be.ply", ply_binary(true)),
        (MeshFormat::Obj, "cube.obj", obj().into_bytes()),
        (MeshFormat::Stl, "ascii.stl", stl_ascii().into_bytes()),
        (MeshFormat::Stl, "binary.stl", stl_binary()),
        (MeshFormat::Off, "cube.off", off().into_bytes()),
    ]
}

#[test]
fn unit_cube_loads_the_same_from_every_format() {
    let dir = tempfile::tempdir().unwrap();
    for (format, name, bytes) in fixtures() {
        let m = parse_mesh(&bytes, format, name).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_unit_cube(&m, name);
        // From a file too, with the extension in upper case.
        let path = dir.path().join(name.to_uppercase());
        std::fs::write(&path, &bytes).unwrap();
        assert_eq!(load_mesh(&path).unwrap(), m, "{name}");
    }
}

#[test]
fn polygons_triangulated_are_counted() {
    let count = |format, bytes: Vec<u8>| parse_mesh(&bytes, format, "x").unwrap().polygons_triangulated;
    assert_eq!(count(MeshFormat::Ply, ply_binary(false)), 6);
    assert_eq!(count(MeshFormat::Obj, obj().into_bytes()), 2);
    assert_eq!(count(MeshFormat::Off, off().into_bytes()), 6);
    assert_eq!(count(MeshFormat::Stl, stl_binary()), 0);
}

#[test]
fn stl_corners_are_merged_into_an_indexed_mesh() {
    for bytes in [stl_ascii().into_bytes(), stl_binary()] {
        let m = parse_mesh(&bytes, MeshFormat::Stl, "cube.stl").unwrap();
        assert_eq!(m.mesh.vertices_m.len(), 8);
    }
}

#[test]
fn degenerate_triangles_are_dropped_and_counted() {
    let s = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nv 0 0.0000001 0\n\
             f 1 2 3\nf 1 1 2\nf 1 2 4\nf 1 2 5\nf 1 2\n";
    let m = parse_mesh(s.as_bytes(), MeshFormat::Obj, "d.obj").unwrap();
    // Repeated index, collinear, area 5e-8 * 1 / 2 = 5e-8 >= 1e-12 is kept, 2-vertex face.
    assert_eq!(m.mesh.triangles, vec![[0, 1, 2], [0, 1, 4]]);
    assert_eq!(m.degenerate_dropped, 3);
    let s = "v 0 0 0\nv 1 0 0\nv 0 0.000000000001 0\nf 1 2 3\n";
    let e = parse_mesh(s.as_bytes(), MeshFormat::Obj, "tiny.obj").unwrap_err();
    assert!(matches!(e, MeshError::Empty { degenerate_dropped: 1, .. }), "{e}");
}

#[test]
fn empty_files_are_typed_errors_in_every_format() {
    let e = parse_mesh(b"", MeshFormat::Ply, "e.ply").unwrap_err();
    assert!(matches!(e, MeshError::Truncated { .. }), "{e}");
    let e = parse_mesh(b"", MeshFormat::Obj, "e.obj").unwrap_err();
    assert!(matches!(e, MeshError::Empty { .. }), "{e}");
    assert_eq!(e.to_string(), "e.obj: no triangles (0 degenerate dropped)");
    let e = parse_mesh(b"", MeshFormat::Stl, "e.stl").unwrap_err();
    assert!(matches!(e, MeshError::Truncated { .. }), "{e}");
    let e = parse_mesh(b"", MeshFormat::Off, "e.off").unwrap_err();
    assert!(matches!(e, MeshError::Truncated { .. }), "{e}");
    // Well-formed files without faces.
    let e = parse_mesh(b"OFF\n0 0 0\n", MeshFormat::Off, "e.off").unwrap_err();
    assert!(matches!(e, MeshError::Empty { .. }), "{e}");
    let e = parse_mesh(b"solid x\nendsolid x\n", MeshFormat::Stl, "e.stl").unwrap_err();
    assert!(matches!(e, MeshError::Empty { .. }), "{e}");
    let mut stl = vec![0u8; 84];
    stl[..3].copy_from_slice(b"bin");
    let e = parse_mesh(&stl, MeshFormat::Stl, "e.stl").unwrap_err();
    assert!(matches!(e, MeshError::Empty { .. }), "{e}");
    let ply = b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n\
                property float z\nend_header\n";
    let e = parse_mesh(ply, MeshFormat::Ply, "e.ply").unwrap_err();
    assert!(matches!(e, MeshError::Empty { .. }), "{e}");
}

#[test]
fn truncated_binary_files_are_truncated_errors() {
    for (format, name, bytes) in fixtures() {
        // Cut text lines may read as malformed lines instead (OBJ, OFF, ASCII STL).
        if format != MeshFormat::Ply && name != "binary.stl" {
            continue;
        }
        let cut = &bytes[..bytes.len() * 3 / 4];
        let e = parse_mesh(cut, format, name).unwrap_err();
        assert!(matches!(e, MeshError::Truncated { .. }), "{name}: {e}");
        assert!(e.to_string().starts_with(name), "{e}");
    }
}

#[test]
fn bad_index_and_nan_in_binary_ply_are_typed_errors() {
    let mut bytes = ply_binary(false);
    // The last index of the last face: a u16 at the end of the file.
    let n = bytes.len();
    bytes[n - 2..].copy_from_slice(&8u16.to_le_bytes());
    let e = parse_mesh(&bytes, MeshFormat::Ply, "b.ply").unwrap_err();
    assert!(matches!(e, MeshError::IndexOutOfRange { index: 8, vertex_count: 8, .. }), "{e}");
    assert!(e.to_string().contains("face 5"), "{e}");

    let mut bytes = ply_binary(true);
    let header_end = bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    // Skip the material (1 + 12 bytes), then vertex 0's z is the first double.
    let z = header_end + 13;
    bytes[z..z + 8].copy_from_slice(&f64::NAN.to_be_bytes());
    let e = parse_mesh(&bytes, MeshFormat::Ply, "n.ply").unwrap_err();
    assert!(matches!(e, MeshError::NonFinite { .. }), "{e}");
    assert!(e.to_string().contains("vertex 0"), "{e}");
}

#[test]
fn unknown_extension_and_missing_file_are_typed_errors() {
    let dir = tempfile::tempdir().unwrap();
    let e = load_mesh(&dir.path().join("plan.dxf")).unwrap_err();
    assert!(matches!(e, MeshError::UnknownFormat { .. }), "{e}");
    let e = load_mesh(&dir.path().join("missing.ply")).unwrap_err();
    assert!(matches!(e, MeshError::Io { .. }), "{e}");
    assert!(e.to_string().contains("missing.ply"), "{e}");
    assert_eq!(MeshFormat::from_extension("OfF"), Some(MeshFormat::Off));
}

#[test]
fn every_truncation_of_every_fixture_is_handled() {
    for (format, name, bytes) in fixtures() {
        for len in 0..bytes.len() {
            // Either a (smaller) mesh or an error; the point is no panic, no hang.
            match parse_mesh(&bytes[..len], format, name) {
                Ok(m) => m.mesh.validate().unwrap(),
                Err(e) => assert!(e.to_string().starts_with(name), "{e}"),
            }
        }
    }
}

fn format_strategy() -> impl Strategy<Value = MeshFormat> {
    prop_oneof![Just(MeshFormat::Ply), Just(MeshFormat::Obj), Just(MeshFormat::Stl), Just(MeshFormat::Off),]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(format in format_strategy(), bytes in prop::collection::vec(any::<u8>(), 0..600)) {
        if let Ok(m) = parse_mesh(&bytes, format, "random") {
            m.mesh.validate().unwrap();
        }
    }

    /// Random bytes behind a valid header reach the body parsers.
    #[test]
    fn random_bodies_never_panic(which in 0usize..3, body in prop::collection::vec(any::<u8>(), 0..600)) {
        let header: &[u8] = match which {
            0 => b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n\
                   property float y\nproperty float z\nelement face 2\n\
                   property list uchar int vertex_indices\nend_header\n",
            1 => b"ply\nformat binary_big_endian 1.0\nelement vertex 3\nproperty short x\n\
                   property double y\nproperty uchar z\nelement face 2\n\
                   property list uint uint vertex_indices\nend_header\n",
            _ => b"solid x\n",
        };
        let bytes = [header, &body].concat();
        let format = if which == 2 { MeshFormat::Stl } else { MeshFormat::Ply };
        if let Ok(m) = parse_mesh(&bytes, format, "random") {
            m.mesh.validate().unwrap();
        }
    }

    /// Valid files with a few bytes changed.
    #[test]
    fn mutated_fixtures_never_panic(
        which in 0usize..7,
        edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
    ) {
        let (format, name, mut bytes) = fixtures().swap_remove(which);
        for (at, value) in edits {
            let i = at.index(bytes.len());
            bytes[i] = value;
        }
        if let Ok(m) = parse_mesh(&bytes, format, name) {
            m.mesh.validate().unwrap();
        }
    }
}

#[test]
fn loaded_mesh_is_plain_triangle_mesh() {
    let m = parse_mesh(off().as_bytes(), MeshFormat::Off, "cube.off").unwrap();
    let expected = TriangleMesh::new((0..8).map(|i| Point3::from(corner(i))).collect(), cube_triangles()).unwrap();
    assert_eq!(m.mesh, expected);
    assert_eq!(m.mesh.triangle_normal(0), -Vector3::z());
}
