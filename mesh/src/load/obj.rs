//! Wavefront OBJ: `v x y z [w | r g b]` and `f i i i ...` with `i`, `i/t`, `i//n`, `i/t/n`
//! and negative (relative) indices. Every other statement (`vt`, `vn`, `o`, `g`, `usemtl`,
//! `l`, ...) is ignored.

use super::Builder;
use super::text::{lines, parse_f64, parse_i64, show, strip_comment, tokens};
use crate::MeshError;

pub(super) fn parse(bytes: &[u8], b: &mut Builder) -> Result<(), MeshError> {
    let mut face: Vec<u32> = Vec::new();
    for (line_no, line) in lines(bytes) {
        let mut toks = tokens(strip_comment(line));
        match toks.next() {
            Some(b"v") => {
                let mut xyz = [0.0; 3];
                for c in &mut xyz {
                    let tok = toks
                        .next()
                        .ok_or_else(|| b.malformed(format!("line {line_no}"), "vertex needs 3 coordinates"))?;
                    *c = parse_f64(tok).ok_or_else(|| {
                        b.malformed(format!("line {line_no}"), format!("bad coordinate {:?}", show(tok)))
                    })?;
                }
                b.push_vertex(xyz, || format!("line {line_no}"))?;
            }
            Some(b"f") => {
                face.clear();
                for tok in toks {
                    // Only the position index matters: `i/t/n` -> `i`.
                    let pos = tok.split(|&c| c == b'/').next().unwrap_or(tok);
                    let raw = parse_i64(pos).ok_or_else(|| {
                        b.malformed(format!("line {line_no}"), format!("bad face index {:?}", show(tok)))
                    })?;
                    // 1-based; negative counts back from the last vertex so far; 0 is invalid.
                    let index = match raw {
                        0 => -1,
                        r if r > 0 => r - 1,
                        r => (b.vertex_count() as i64).saturating_add(r),
                    };
                    if index < 0 || index as u64 >= b.vertex_count() as u64 {
                        // Report the index as written, not as resolved.
                        return Err(b.out_of_range(raw, format!("line {line_no}")));
                    }
                    face.push(index as u32);
                }
                b.push_polygon(&face);
            }
            _ => {}
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use crate::{MeshError, MeshFormat, parse_mesh};

    fn parse(s: &str) -> Result<crate::LoadedMesh, MeshError> {
        parse_mesh(s.as_bytes(), MeshFormat::Obj, "t.obj")
    }

    #[test]
    fn index_forms_and_negative_indices_agree() {
        let base = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n";
        let forms = [
            "f 1 2 3 4",
            "f 1/1 2/2 3/3 4/4",
            "f 1//1 2//1 3//1 4//1",
            "f 1/1/1 2/2/1 3/3/1 4/4/1",
            "f -4 -3/1 -2//1 -1/1/1",
        ];
        for f in forms {
            let m = parse(&format!("{base}vt 0 0\nvn 0 0 1\n{f}\n")).unwrap();
            assert_eq!(m.mesh.triangles, vec![[0, 1, 2], [0, 2, 3]], "{f}");
            assert_eq!(m.polygons_triangulated, 1);
        }
    }

    #[test]
    fn errors_name_the_line() {
        let e = parse("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n").unwrap_err();
        assert!(matches!(e, MeshError::IndexOutOfRange { index: 4, .. }), "{e}");
        assert!(e.to_string().contains("t.obj: line 4"), "{e}");
        let e = parse("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n").unwrap_err();
        assert!(matches!(e, MeshError::IndexOutOfRange { index: 0, .. }), "{e}");
        let e = parse("v 0 0\n").unwrap_err();
        assert!(matches!(e, MeshError::Malformed { .. }), "{e}");
        let e = parse("v 0 nan 0\n").unwrap_err();
        assert!(matches!(e, MeshError::NonFinite { .. }), "{e}");
        let e = parse("v 0 0 0\nf 1 x 1\n").unwrap_err();
        assert!(e.to_string().contains("line 2"), "{e}");
    }
}
