//! OFF (Object File Format), line based: `[ST][C][N]OFF` header (optionally with the counts on
//! the same line, or left out), `#` comments, a `vertices faces edges` line, one vertex per
//! line (extra values such as colours or normals ignored), one face per line
//! (`n i1 .. in [colour]`). 4D, n-dimensional and binary OFF are refused.

use super::Builder;
use super::text::{lines, parse_f64, parse_i64, show, strip_comment, tokens};
use crate::MeshError;

pub(super) fn parse(bytes: &[u8], b: &mut Builder) -> Result<(), MeshError> {
    // Comment-free, non-blank lines with their numbers.
    let mut content = lines(bytes).map(|(n, l)| (n, strip_comment(l))).filter(|(_, l)| tokens(l).next().is_some());

    let (header_line, header) = content.next().ok_or_else(|| b.truncated("no OFF header"))?;
    let mut toks: Vec<&[u8]> = tokens(header).collect();
    let first = toks[0];
    if first.ends_with(b"OFF") {
        check_header_keyword(first, header_line, b)?;
        if toks.get(1).is_some_and(|t| t.eq_ignore_ascii_case(b"BINARY")) {
            return Err(b.unsupported(format!("line {header_line}"), "binary OFF"));
        }
        toks.remove(0);
    } else if parse_i64(first).is_none() {
        return Err(
            b.malformed(format!("line {header_line}"), format!("expected an OFF header, found {:?}", show(first)))
        );
    }
    // The counts are on the header line after the keyword, or on the next line.
    let (counts_line, counts) = if toks.is_empty() {
        let (n, l) = content.next().ok_or_else(|| b.truncated("no vertex/face count line"))?;
        (n, tokens(l).collect())
    } else {
        (header_line, toks)
    };
    let count = |i: usize| -> Result<u64, MeshError> {
        counts
            .get(i)
            .and_then(|t| parse_i64(t))
            .and_then(|c| u64::try_from(c).ok())
            .ok_or_else(|| b.malformed(format!("line {counts_line}"), "expected vertex and face counts"))
    };
    let (n_vertices, n_faces) = (count(0)?, count(1)?);
    // "0 0 0\n" and "3 0 1 2\n": the fewest bytes a vertex / face line can take.
    b.reserve_vertices(n_vertices, bytes.len(), 6);
    b.reserve_faces(n_faces, bytes.len(), 8);

    for v in 0..n_vertices {
        let (line_no, line) = content
            .next()
            .ok_or_else(|| b.truncated(format!("{n_vertices} vertices declared, file ends at vertex {v}")))?;
        let mut xyz = [0.0; 3];
        let mut t = tokens(line);
        for c in &mut xyz {
            let tok = t.next().ok_or_else(|| b.malformed(format!("line {line_no}"), "vertex needs 3 coordinates"))?;
            *c = parse_f64(tok)
                .ok_or_else(|| b.malformed(format!("line {line_no}"), format!("bad coordinate {:?}", show(tok))))?;
        }
        b.push_vertex(xyz, || format!("line {line_no}"))?;
    }

    let mut face: Vec<u32> = Vec::new();
    for f in 0..n_faces {
        let (line_no, line) =
            content.next().ok_or_else(|| b.truncated(format!("{n_faces} faces declared, file ends at face {f}")))?;
        let mut t = tokens(line);
        let loc = || format!("line {line_no}");
        let n = t
            .next()
            .and_then(parse_i64)
            .and_then(|n| usize::try_from(n).ok())
            .ok_or_else(|| b.malformed(loc(), "expected a face vertex count"))?;
        face.clear();
        for k in 0..n {
            let tok =
                t.next().ok_or_else(|| b.malformed(loc(), format!("face of {n} vertices has only {k} indices")))?;
            let i = parse_i64(tok).ok_or_else(|| b.malformed(loc(), format!("bad face index {:?}", show(tok))))?;
            face.push(b.check_index(i, loc)?);
        }
        // Anything after the indices is a face colour: ignored.
        b.push_polygon(&face);
    }
    Ok(())
}

/// `[ST][C][N][4][n]OFF`: accepts the prefixes whose extra data can be skipped.
fn check_header_keyword(keyword: &[u8], line: usize, b: &Builder) -> Result<(), MeshError> {
    let mut rest = &keyword[..keyword.len() - 3];
    for prefix in [&b"ST"[..], b"C", b"N"] {
        rest = rest.strip_prefix(prefix).unwrap_or(rest);
    }
    match rest {
        b"" => Ok(()),
        b"4" | b"n" | b"4n" => Err(b.unsupported(format!("line {line}"), format!("{} (not 3D)", show(keyword)))),
        _ => Err(b.malformed(format!("line {line}"), format!("unknown OFF header {:?}", show(keyword)))),
    }
}

#[cfg(test)]
mod tests {
    use crate::{MeshError, MeshFormat, parse_mesh};

    fn parse(s: &str) -> Result<crate::LoadedMesh, MeshError> {
        parse_mesh(s.as_bytes(), MeshFormat::Off, "t.off")
    }

    #[test]
    fn header_variants_and_inline_counts() {
        let body = "0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";
        for header in ["OFF\n3 1 0\n", "OFF 3 1 0\n", "3 1 0\n", "# c\n\nOFF # x\n3 1\n"] {
            let m = parse(&format!("{header}{body}")).unwrap();
            assert_eq!(m.mesh.triangles, vec![[0, 1, 2]], "{header:?}");
        }
        let m = parse("COFF\n3 1 0\n0 0 0 255 0 0 255\n1 0 0 1 2 3 4\n0 1 0 1 2 3 4\n3 0 1 2 1 1 1\n").unwrap();
        assert_eq!(m.mesh.vertices_m[1].x, 1.0);
        let m = parse("NOFF\n3 1 0\n0 0 0 0 0 1\n1 0 0 0 0 1\n0 1 0 0 0 1\n3 0 1 2\n").unwrap();
        assert_eq!(m.mesh.triangles.len(), 1);
    }

    #[test]
    fn refuses_4d_binary_and_garbage() {
        let e = parse("4OFF\n1 0 0\n0 0 0 0\n").unwrap_err();
        assert!(matches!(e, MeshError::Unsupported { .. }), "{e}");
        let e = parse("OFF BINARY\n").unwrap_err();
        assert!(matches!(e, MeshError::Unsupported { .. }), "{e}");
        let e = parse("PLY\n").unwrap_err();
        assert!(matches!(e, MeshError::Malformed { .. }), "{e}");
    }

    #[test]
    fn errors_name_the_line() {
        let e = parse("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n").unwrap_err();
        assert!(matches!(e, MeshError::IndexOutOfRange { index: 3, .. }), "{e}");
        assert!(e.to_string().contains("line 6"), "{e}");
        let e = parse("OFF\n3 1 0\n0 0 0\n1 0 0\n").unwrap_err();
        assert!(matches!(e, MeshError::Truncated { .. }), "{e}");
        let e = parse("OFF\n3 1 0\n0 0 0\n1 0 inf\n0 1 0\n3 0 1 2\n").unwrap_err();
        assert!(matches!(e, MeshError::NonFinite { .. }), "{e}");
        assert!(e.to_string().contains("line 4"), "{e}");
        let e = parse("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n4 0 1 2\n").unwrap_err();
        assert!(matches!(e, MeshError::Malformed { .. }), "{e}");
    }
}
