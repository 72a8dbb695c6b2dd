//! STL, ASCII and binary. STL stores each facet's corners separately; identical corners are
//! merged so the mesh comes out indexed (normals in the file are ignored: winding rules).
//!
//! Which one: a file starting with `solid` that parses as ASCII is ASCII. Otherwise it is
//! binary if its size is exactly 84 + 50 n for the n in its header (many binary writers start
//! the 80-byte header with `solid` too) or if it holds control bytes; otherwise the ASCII
//! error is the answer.

use std::collections::HashMap;

use super::Builder;
use super::text::{Tokens, parse_f64, show};
use crate::MeshError;

pub(super) fn parse(bytes: &[u8], b: &mut Builder) -> Result<(), MeshError> {
    let starts_solid = bytes.trim_ascii_start().get(..5).is_some_and(|s| s.eq_ignore_ascii_case(b"solid"));
    if !starts_solid {
        return parse_binary(bytes, b);
    }
    // The ASCII parse works on a scratch builder so a failed attempt leaves `b` untouched.
    let mut ascii = Builder::new(b.name);
    match parse_ascii(bytes, &mut ascii) {
        Ok(()) => {
            *b = ascii;
            Ok(())
        }
        // A binary header may start with "solid" too: binary if the size says so, or if the
        // bytes are not text (then a binary size error says more than the ASCII one).
        Err(e) if binary_size_matches(bytes) || !looks_like_text(bytes) => {
            tracing::debug!(file = b.name, "not ASCII STL ({e}); reading as binary");
            parse_binary(bytes, b)
        }
        Err(e) => Err(e),
    }
}

/// No control bytes other than whitespace (binary floats and attributes hold zeros).
fn looks_like_text(bytes: &[u8]) -> bool {
    bytes.iter().all(|&c| c >= 0x20 || c.is_ascii_whitespace())
}

fn binary_size_matches(bytes: &[u8]) -> bool {
    bytes.len() >= 84 && bytes.len() as u64 == 84 + 50 * u64::from(read_u32(bytes, 80))
}

fn read_u32(bytes: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap())
}

fn read_f32(bytes: &[u8], at: usize) -> f64 {
    f64::from(f32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()))
}

fn parse_binary(bytes: &[u8], b: &mut Builder) -> Result<(), MeshError> {
    if bytes.len() < 84 {
        return Err(b.truncated(format!("binary STL needs an 84-byte header, file has {} bytes", bytes.len())));
    }
    let n = read_u32(bytes, 80);
    let expected = 84 + 50 * u64::from(n);
    let actual = bytes.len() as u64;
    if actual < expected {
        return Err(
            b.truncated(format!("binary STL header says {n} triangles ({expected} bytes), file has {actual} bytes"))
        );
    }
    if actual > expected {
        return Err(b.malformed(
            format!("byte {expected}"),
            format!("{} bytes after the {n} triangles the binary STL header announces", actual - expected),
        ));
    }
    // The size matched, so `n` is bounded by the file.
    let mut merge = Merger::with_capacity(n as usize);
    b.reserve_faces(u64::from(n), bytes.len(), 50);
    for t in 0..n as usize {
        let at = 84 + 50 * t + 12; // skip the normal
        let mut corners = [0u32; 3];
        for (k, c) in corners.iter_mut().enumerate() {
            let p = at + 12 * k;
            let xyz = [read_f32(bytes, p), read_f32(bytes, p + 4), read_f32(bytes, p + 8)];
            *c = merge.index(b, xyz, || format!("triangle {t}"))?;
        }
        b.push_polygon(&corners);
    }
    Ok(())
}

fn parse_ascii(bytes: &[u8], b: &mut Builder) -> Result<(), MeshError> {
    let mut toks = Tokens::new(bytes, 1);
    let mut merge = Merger::with_capacity(0);
    let mut polygon: Vec<u32> = Vec::new();
    let mut facet = 0usize;

    // The `solid` line; its name may hold any words.
    toks.next_token();
    toks.skip_line();
    loop {
        let Some((tok, line)) = toks.next_token() else {
            return Err(b.truncated(format!("ASCII STL ends at line {} without endsolid", toks.line())));
        };
        if tok.eq_ignore_ascii_case(b"endsolid") {
            toks.skip_line();
            // Several solids may follow each other.
            match toks.next_token() {
                None => return Ok(()),
                Some((t, _)) if t.eq_ignore_ascii_case(b"solid") => {
                    toks.skip_line();
                    continue;
                }
                Some((t, l)) => {
                    return Err(b.malformed(
                        format!("line {l}"),
                        format!("expected solid or end of file, found {:?}", show(t)),
                    ));
                }
            }
        }
        if !tok.eq_ignore_ascii_case(b"facet") {
            return Err(
                b.malformed(format!("line {line}"), format!("expected facet or endsolid, found {:?}", show(tok)))
            );
        }
        expect(&mut toks, b, b"normal")?;
        for _ in 0..3 {
            number(&mut toks, b)?;
        }
        expect(&mut toks, b, b"outer")?;
        expect(&mut toks, b, b"loop")?;
        polygon.clear();
        loop {
            let (tok, line) =
                toks.next_token().ok_or_else(|| b.truncated(format!("ASCII STL ends inside facet {facet}")))?;
            if tok.eq_ignore_ascii_case(b"endloop") {
                break;
            }
            if !tok.eq_ignore_ascii_case(b"vertex") {
                return Err(
                    b.malformed(format!("line {line}"), format!("expected vertex or endloop, found {:?}", show(tok)))
                );
            }
            let xyz = [number(&mut toks, b)?, number(&mut toks, b)?, number(&mut toks, b)?];
            polygon.push(merge.index(b, xyz, || format!("line {line}"))?);
        }
        if polygon.len() < 3 {
            return Err(
                b.malformed(format!("line {}", toks.line()), format!("facet {facet} has {} vertices", polygon.len()))
            );
        }
        expect(&mut toks, b, b"endfacet")?;
        b.push_polygon(&polygon);
        facet += 1;
    }
}

fn expect(toks: &mut Tokens, b: &Builder, keyword: &[u8]) -> Result<(), MeshError> {
    let kw = String::from_utf8_lossy(keyword);
    match toks.next_token() {
        Some((t, _)) if t.eq_ignore_ascii_case(keyword) => Ok(()),
        Some((t, line)) => Err(b.malformed(format!("line {line}"), format!("expected {kw}, found {:?}", show(t)))),
        None => Err(b.truncated(format!("ASCII STL ends where {kw} was expected"))),
    }
}

fn number(toks: &mut Tokens, b: &Builder) -> Result<f64, MeshError> {
    match toks.next_token() {
        Some((t, line)) => {
            parse_f64(t).ok_or_else(|| b.malformed(format!("line {line}"), format!("bad number {:?}", show(t))))
        }
        None => Err(b.truncated("ASCII STL ends where a number was expected")),
    }
}

/// Gives identical corners one index.
struct Merger {
    seen: HashMap<[u64; 3], u32>,
}

impl Merger {
    fn with_capacity(n: usize) -> Self {
        Merger { seen: HashMap::with_capacity(n) }
    }

    fn index(&mut self, b: &mut Builder, xyz: [f64; 3], location: impl FnOnce() -> String) -> Result<u32, MeshError> {
        // `+ 0.0` turns -0.0 into 0.0 so both merge.
        let key = xyz.map(|c| (c + 0.0).to_bits());
        if let Some(&i) = self.seen.get(&key) {
            return Ok(i);
        }
        let i = b.vertex_count() as u32;
        b.push_vertex(xyz, location)?;
        self.seen.insert(key, i);
        Ok(i)
    }
}

#[cfg(test)]
mod tests {
    use crate::{MeshError, MeshFormat, parse_mesh};

    const TRI: &str = "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n\
                       vertex 0 1 0\nendloop\nendfacet\n";

    fn parse(b: &[u8]) -> Result<crate::LoadedMesh, MeshError> {
        parse_mesh(b, MeshFormat::Stl, "t.stl")
    }

    fn binary(tris: &[[[f32; 3]; 3]], header: &[u8]) -> Vec<u8> {
        let mut out = vec![0u8; 80];
        out[..header.len()].copy_from_slice(header);
        out.extend_from_slice(&(tris.len() as u32).to_le_bytes());
        for t in tris {
            out.extend_from_slice(&[0u8; 12]);
            for c in t.iter().flatten() {
                out.extend_from_slice(&c.to_le_bytes());
            }
            out.extend_from_slice(&[0u8; 2]);
        }
        out
    }

    #[test]
    fn ascii_merges_shared_corners_and_accepts_several_solids() {
        let quad = format!(
            "{TRI}facet normal 0 0 1\nouter loop\nvertex 1 0 0\nvertex 1 1 0\nvertex 0 1 0\n\
             endloop\nendfacet\nendsolid t\nsolid u\n{}endsolid u\n",
            &TRI[8..]
        );
        let m = parse(quad.as_bytes()).unwrap();
        assert_eq!(m.mesh.vertices_m.len(), 4);
        assert_eq!(m.mesh.triangles.len(), 3);
    }

    #[test]
    fn binary_with_solid_header_is_binary() {
        let t = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, -0.0]];
        let t2 = [[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]];
        let m = parse(&binary(&[t, t2], b"solid exported by CAD")).unwrap();
        assert_eq!(m.mesh.vertices_m.len(), 4); // -0.0 merged with 0.0
        assert_eq!(m.mesh.triangles, vec![[0, 1, 2], [1, 3, 2]]);
    }

    #[test]
    fn bad_sizes_and_values_are_typed_errors() {
        let good = binary(&[[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]], b"bin");
        let e = parse(&good[..good.len() - 1]).unwrap_err();
        assert!(matches!(e, MeshError::Truncated { .. }), "{e}");
        let mut long = good.clone();
        long.push(0);
        assert!(matches!(parse(&long), Err(MeshError::Malformed { .. })));
        let mut nan = good.clone();
        nan[84 + 12..84 + 16].copy_from_slice(&f32::NAN.to_le_bytes());
        let e = parse(&nan).unwrap_err();
        assert!(matches!(e, MeshError::NonFinite { .. }), "{e}");
        assert!(e.to_string().contains("triangle 0"), "{e}");
        let e = parse(TRI.as_bytes()).unwrap_err(); // no endsolid
        assert!(matches!(e, MeshError::Truncated { .. }), "{e}");
        let e = parse(TRI.replace("vertex 1 0 0", "vertex 1 zero 0").as_bytes()).unwrap_err();
        assert!(matches!(e, MeshError::Malformed { .. }), "{e}");
        assert!(e.to_string().contains("line 5"), "{e}");
    }
}
