//! Stanford PLY: `ascii`, `binary_little_endian`, `binary_big_endian`.
//!
//! The `vertex` element gives positions from its `x`, `y`, `z` properties (any order, any
//! scalar type; other properties are skipped). The `face` element gives polygons from its
//! `vertex_indices` (or `vertex_index`) list, of any integer count and index types. Every
//! other element is read and thrown away, so its data must still be well formed.

use super::Builder;
use super::text::{Tokens, parse_f64, parse_i64, show, tokens};
use crate::MeshError;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Encoding {
    Ascii,
    LittleEndian,
    BigEndian,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn from_name(name: &[u8]) -> Option<Scalar> {
        Some(match name {
            b"char" | b"int8" => Scalar::I8,
            b"uchar" | b"uint8" => Scalar::U8,
            b"short" | b"int16" => Scalar::I16,
            b"ushort" | b"uint16" => Scalar::U16,
            b"int" | b"int32" => Scalar::I32,
            b"uint" | b"uint32" => Scalar::U32,
            b"float" | b"float32" => Scalar::F32,
            b"double" | b"float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }
}

#[derive(Debug)]
enum Property {
    Scalar { ty: Scalar, name: Vec<u8> },
    List { count: Scalar, item: Scalar, name: Vec<u8> },
}

impl Property {
    fn name(&self) -> &[u8] {
        match self {
            Property::Scalar { name, .. } | Property::List { name, .. } => name,
        }
    }
}

#[derive(Debug)]
struct Element {
    name: Vec<u8>,
    count: u64,
    properties: Vec<Property>,
    header_line: usize,
}

impl Element {
    /// The fewest bytes one instance can take: bounds `count` by the bytes left.
    fn min_bytes(&self, encoding: Encoding) -> usize {
        match encoding {
            // One character and one separator per value.
            Encoding::Ascii => 2 * self.properties.len(),
            _ => self
                .properties
                .iter()
                .map(|p| match p {
                    Property::Scalar { ty, .. } => ty.size(),
                    Property::List { count, .. } => count.size(),
                })
                .sum(),
        }
    }
}

struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    /// Offset of the first body byte and line number of the first body line.
    body_start: usize,
    body_line: usize,
}

pub(super) fn parse(bytes: &[u8], b: &mut Builder) -> Result<(), MeshError> {
    let header = parse_header(bytes, b)?;
    let body = &bytes[header.body_start..];
    let mut reader = match header.encoding {
        Encoding::Ascii => Reader::Ascii(Tokens::new(body, header.body_line)),
        e => Reader::Binary { bytes: body, pos: 0, big_endian: e == Encoding::BigEndian },
    };
    let mut seen_vertex = false;
    for element in &header.elements {
        // Ascii: the last value needs no separator, hence the +1.
        let remaining = reader.remaining_bytes() + usize::from(header.encoding == Encoding::Ascii);
        let min = element.min_bytes(header.encoding);
        if min > 0 && element.count > (remaining / min) as u64 {
            return Err(b.truncated(format!(
                "element {} declares {} items, only {} bytes remain",
                show(&element.name),
                element.count,
                reader.remaining_bytes()
            )));
        }
        match element.name.as_slice() {
            b"vertex" => {
                if seen_vertex {
                    return Err(b.malformed(format!("header line {}", element.header_line), "second vertex element"));
                }
                seen_vertex = true;
                read_vertices(element, &mut reader, b, remaining, min)?;
            }
            b"face" => read_faces(element, &mut reader, b, seen_vertex, remaining, min)?,
            // Nothing to read, however large the count.
            _ if element.properties.is_empty() => {}
            _ => {
                for i in 0..element.count {
                    for p in &element.properties {
                        reader.skip(p, b, || item_location(element, i))?;
                    }
                }
            }
        }
    }
    if !seen_vertex {
        return Err(b.malformed("header".into(), "no vertex element"));
    }
    Ok(())
}

fn item_location(element: &Element, i: u64) -> String {
    format!("{} {i}", show(&element.name))
}

fn read_vertices(
    element: &Element,
    reader: &mut Reader,
    b: &mut Builder,
    remaining: usize,
    min: usize,
) -> Result<(), MeshError> {
    let find = |axis: &[u8]| {
        element.properties.iter().position(|p| matches!(p, Property::Scalar { name, .. } if name == axis)).ok_or_else(
            || {
                b.malformed(
                    format!("header line {}", element.header_line),
                    format!("vertex element has no scalar property {}", show(axis)),
                )
            },
        )
    };
    let axes = [find(b"x")?, find(b"y")?, find(b"z")?];
    if element.count > u64::from(u32::MAX) + 1 {
        return Err(
            b.malformed(format!("header line {}", element.header_line), "more vertices than u32 indices can address")
        );
    }
    b.reserve_vertices(element.count, remaining, min);
    for i in 0..element.count {
        let loc = || item_location(element, i);
        let mut xyz = [0.0; 3];
        for (k, p) in element.properties.iter().enumerate() {
            match p {
                Property::Scalar { ty, .. } => {
                    let v = reader.scalar(*ty, b, loc)?;
                    if let Some(axis) = axes.iter().position(|&a| a == k) {
                        xyz[axis] = v;
                    }
                }
                list => reader.skip(list, b, loc)?,
            }
        }
        b.push_vertex(xyz, loc)?;
    }
    Ok(())
}

fn read_faces(
    element: &Element,
    reader: &mut Reader,
    b: &mut Builder,
    vertices_known: bool,
    remaining: usize,
    min: usize,
) -> Result<(), MeshError> {
    let list = element
        .properties
        .iter()
        .position(|p| {
            matches!(p, Property::List { name, .. }
                if name == b"vertex_indices" || name == b"vertex_index")
        })
        .ok_or_else(|| {
            b.malformed(format!("header line {}", element.header_line), "face element has no vertex_indices list")
        })?;
    // A useful face has 3 indices: size the reservation by that, not by the bare minimum.
    let item_bytes = match &element.properties[list] {
        Property::List { item, .. } if matches!(reader, Reader::Binary { .. }) => item.size(),
        _ => 2,
    };
    b.reserve_faces(element.count, remaining, min + 3 * item_bytes);
    let mut polygon: Vec<u32> = Vec::new();
    for i in 0..element.count {
        let loc = || item_location(element, i);
        for (k, p) in element.properties.iter().enumerate() {
            match p {
                Property::List { count, item, .. } if k == list => {
                    let n = reader.list_len(*count, *item, b, loc)?;
                    polygon.clear();
                    for _ in 0..n {
                        let raw = reader.integer(*item, b, loc)?;
                        let index = if vertices_known {
                            b.check_index(raw, loc)?
                        } else {
                            // Checked by the builder once the vertices are read.
                            u32::try_from(raw).map_err(|_| b.out_of_range(raw, loc()))?
                        };
                        polygon.push(index);
                    }
                    b.push_polygon(&polygon);
                }
                other => reader.skip(other, b, loc)?,
            }
        }
    }
    Ok(())
}

fn parse_header(bytes: &[u8], b: &Builder) -> Result<Header, MeshError> {
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut offset = 0usize;
    let mut line_no = 0usize;
    while offset < bytes.len() {
        line_no += 1;
        let rest = &bytes[offset..];
        let (raw_line, next) = match rest.iter().position(|&c| c == b'\n') {
            Some(nl) => (&rest[..nl], offset + nl + 1),
            None => (rest, bytes.len()),
        };
        offset = next;
        let raw_line = raw_line.strip_suffix(b"\r").unwrap_or(raw_line);
        let loc = || format!("header line {line_no}");
        let mut t = tokens(raw_line);
        if line_no == 1 {
            if t.next() != Some(b"ply") {
                return Err(b.malformed(loc(), "not a PLY file (no \"ply\" first line)"));
            }
            continue;
        }
        match t.next() {
            None | Some(b"comment" | b"obj_info") => {}
            Some(b"format") => {
                encoding = Some(match t.next() {
                    Some(b"ascii") => Encoding::Ascii,
                    Some(b"binary_little_endian") => Encoding::LittleEndian,
                    Some(b"binary_big_endian") => Encoding::BigEndian,
                    other => {
                        return Err(b.malformed(loc(), format!("unknown format {:?}", show(other.unwrap_or(b"")))));
                    }
                });
            }
            Some(b"element") => {
                let name = t.next();
                let count = t.next().and_then(parse_i64).and_then(|c| u64::try_from(c).ok());
                let (Some(name), Some(count)) = (name, count) else {
                    return Err(b.malformed(loc(), "expected \"element <name> <count>\""));
                };
                elements.push(Element { name: name.to_vec(), count, properties: Vec::new(), header_line: line_no });
            }
            Some(b"property") => {
                let Some(element) = elements.last_mut() else {
                    return Err(b.malformed(loc(), "property before any element"));
                };
                let words: Vec<&[u8]> = t.collect();
                let type_of = |w: &[u8]| {
                    Scalar::from_name(w)
                        .ok_or_else(|| b.malformed(loc(), format!("unknown property type {:?}", show(w))))
                };
                let property = match words.as_slice() {
                    [b"list", count, item, name] => {
                        let (count, item) = (type_of(count)?, type_of(item)?);
                        if !count.is_integer() {
                            return Err(b.malformed(loc(), "list count type must be an integer"));
                        }
                        if !item.is_integer() && (name == b"vertex_indices" || name == b"vertex_index") {
                            return Err(b.malformed(loc(), "vertex indices must be integers"));
                        }
                        Property::List { count, item, name: name.to_vec() }
                    }
                    [ty, name] if *ty != b"list" => Property::Scalar { ty: type_of(ty)?, name: name.to_vec() },
                    _ => {
                        return Err(b.malformed(
                            loc(),
                            "expected \"property <type> <name>\" or \"property list <count type> <item type> <name>\"",
                        ));
                    }
                };
                if element.properties.iter().any(|p| p.name() == property.name()) {
                    return Err(b.malformed(loc(), format!("duplicate property {}", show(property.name()))));
                }
                element.properties.push(property);
            }
            Some(b"end_header") => {
                let encoding = encoding.ok_or_else(|| b.malformed(loc(), "no format line"))?;
                return Ok(Header { encoding, elements, body_start: offset, body_line: line_no + 1 });
            }
            Some(other) => {
                return Err(b.malformed(loc(), format!("unknown header keyword {:?}", show(other))));
            }
        }
    }
    Err(b.truncated("PLY header has no end_header line"))
}

/// The body, read value by value in either encoding.
enum Reader<'a> {
    Ascii(Tokens<'a>),
    Binary { bytes: &'a [u8], pos: usize, big_endian: bool },
}

impl Reader<'_> {
    fn remaining_bytes(&self) -> usize {
        match self {
            Reader::Ascii(t) => t.remaining_bytes(),
            Reader::Binary { bytes, pos, .. } => bytes.len() - pos,
        }
    }

    /// One value of type `ty`, as `f64` (exact for every PLY integer type).
    fn scalar(&mut self, ty: Scalar, b: &Builder, loc: impl FnOnce() -> String) -> Result<f64, MeshError> {
        match self {
            Reader::Ascii(t) => {
                let Some((tok, line)) = t.next_token() else {
                    return Err(b.truncated(format!("data ends at {}", loc())));
                };
                let v = if ty.is_integer() { parse_i64(tok).map(|v| v as f64) } else { parse_f64(tok) };
                v.ok_or_else(|| b.malformed(format!("line {line} ({})", loc()), format!("bad value {:?}", show(tok))))
            }
            Reader::Binary { bytes, pos, big_endian } => {
                let n = ty.size();
                let Some(raw) = bytes.get(*pos..*pos + n) else {
                    return Err(b.truncated(format!("data ends at {}", loc())));
                };
                *pos += n;
                Ok(decode(ty, raw, *big_endian))
            }
        }
    }

    /// An integer value (list counts and indices are declared integer in the header).
    fn integer(&mut self, ty: Scalar, b: &Builder, loc: impl FnOnce() -> String + Copy) -> Result<i64, MeshError> {
        let v = self.scalar(ty, b, loc)?;
        if v.fract() != 0.0 || v.abs() > 9.0e15 {
            // Ascii integers of the wrong range, or a float list read as integer.
            return Err(b.malformed(loc(), format!("expected an integer, found {v}")));
        }
        Ok(v as i64)
    }

    /// A list's length, checked against the bytes left so it cannot drive a long loop.
    fn list_len(
        &mut self,
        count: Scalar,
        item: Scalar,
        b: &Builder,
        loc: impl FnOnce() -> String + Copy,
    ) -> Result<u64, MeshError> {
        let n = self.integer(count, b, loc)?;
        let n = u64::try_from(n).map_err(|_| b.malformed(loc(), format!("negative list length {n}")))?;
        let min = match self {
            Reader::Ascii(_) => 2,
            Reader::Binary { .. } => item.size(),
        };
        let room = (self.remaining_bytes() + 1) / min;
        if n > room as u64 {
            return Err(b.truncated(format!("list of {n} values at {} runs past the end", loc())));
        }
        Ok(n)
    }

    fn skip(&mut self, p: &Property, b: &Builder, loc: impl FnOnce() -> String + Copy) -> Result<(), MeshError> {
        match p {
            Property::Scalar { ty, .. } => {
                self.scalar(*ty, b, loc)?;
            }
            Property::List { count, item, .. } => {
                for _ in 0..self.list_len(*count, *item, b, loc)? {
                    self.scalar(*item, b, loc)?;
                }
            }
        }
        Ok(())
    }
}

fn decode(ty: Scalar, raw: &[u8], big_endian: bool) -> f64 {
    macro_rules! num {
        ($t:ty) => {{
            let a = raw.try_into().unwrap();
            if big_endian { <$t>::from_be_bytes(a) } else { <$t>::from_le_bytes(a) }
        }};
    }
    match ty {
        Scalar::I8 => f64::from(raw[0] as i8),
        Scalar::U8 => f64::from(raw[0]),
        Scalar::I16 => f64::from(num!(i16)),
        Scalar::U16 => f64::from(num!(u16)),
        Scalar::I32 => f64::from(num!(i32)),
        Scalar::U32 => f64::from(num!(u32)),
        Scalar::F32 => f64::from(num!(f32)),
        Scalar::F64 => num!(f64),
    }
}

#[cfg(test)]
mod tests {
    use crate::{MeshError, MeshFormat, parse_mesh};

    fn parse(b: &[u8]) -> Result<crate::LoadedMesh, MeshError> {
        parse_mesh(b, MeshFormat::Ply, "t.ply")
    }

    const HEAD: &str = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n\
                        property float y\nproperty float z\nelement face 1\n\
                        property list uchar int vertex_indices\nend_header\n";

    #[test]
    fn ascii_triangle_and_crlf_header() {
        let m = parse(format!("{HEAD}0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n").as_bytes()).unwrap();
        assert_eq!(m.mesh.triangles, vec![[0, 1, 2]]);
        let crlf = format!("{HEAD}0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n").replace('\n', "\r\n");
        assert_eq!(parse(crlf.as_bytes()).unwrap().mesh, m.mesh);
    }

    #[test]
    fn face_element_before_vertex_element_is_checked_late() {
        let s = "ply\nformat ascii 1.0\nelement face 1\nproperty list uchar uint vertex_index\n\
                 element vertex 3\nproperty double z\nproperty double y\nproperty double x\n\
                 end_header\n3 0 1 2\n0 0 0\n0 0 1\n0 1 0\n";
        let m = parse(s.as_bytes()).unwrap();
        assert_eq!(m.mesh.vertices_m[1].x, 1.0);
        let e = parse(s.replace("3 0 1 2", "3 0 1 3").as_bytes()).unwrap_err();
        assert!(matches!(e, MeshError::IndexOutOfRange { index: 3, .. }), "{e}");
    }

    #[test]
    fn errors_say_where() {
        let e = parse(format!("{HEAD}0 0 0\n1 0 0\n0 1 0\n3 0 1 5\n").as_bytes()).unwrap_err();
        assert!(matches!(e, MeshError::IndexOutOfRange { index: 5, .. }), "{e}");
        assert!(e.to_string().contains("face 0"), "{e}");
        let e = parse(format!("{HEAD}0 0 0\n1 nan 0\n0 1 0\n3 0 1 2\n").as_bytes()).unwrap_err();
        assert!(matches!(e, MeshError::NonFinite { .. }), "{e}");
        assert!(e.to_string().contains("vertex 1"), "{e}");
        let e = parse(format!("{HEAD}0 0 0\n1 x 0\n0 1 0\n3 0 1 2\n").as_bytes()).unwrap_err();
        assert!(e.to_string().contains("line 11"), "{e}");
        let e = parse(format!("{HEAD}0 0 0\n1 0 0\n0 1 0\n3 0 1").as_bytes()).unwrap_err();
        assert!(matches!(e, MeshError::Truncated { .. }), "{e}");
        let e = parse(format!("{HEAD}0 0 0\n1 0 0\n0 1 0\n-3 0 1 2\n").as_bytes()).unwrap_err();
        assert!(matches!(e, MeshError::Malformed { .. }), "{e}");
        let e = parse(HEAD.replace("float x", "flot x").as_bytes()).unwrap_err();
        assert!(e.to_string().contains("header line 4"), "{e}");
        let e = parse(b"ply\nformat ascii 1.0\nelement vertex 3\n").unwrap_err();
        assert!(matches!(e, MeshError::Truncated { .. }), "{e}");
    }

    #[test]
    fn huge_counts_are_refused_before_allocating() {
        let s = HEAD.replace("vertex 3", "vertex 4000000000");
        let e = parse(format!("{s}0 0 0\n").as_bytes()).unwrap_err();
        assert!(matches!(e, MeshError::Truncated { .. }), "{e}");
        let bin = "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n\
                   property float y\nproperty float z\nelement face 1\n\
                   property list uint int vertex_indices\nend_header\n";
        let mut bytes = bin.as_bytes().to_vec();
        for v in [[0f32, 0., 0.], [1., 0., 0.], [0., 1., 0.]] {
            bytes.extend(v.iter().flat_map(|c| c.to_le_bytes()));
        }
        bytes.extend(u32::MAX.to_le_bytes());
        bytes.extend([0u8; 12]);
        let e = parse(&bytes).unwrap_err();
        assert!(matches!(e, MeshError::Truncated { .. }), "{e}");
    }

    #[test]
    fn other_elements_with_lists_are_skipped() {
        let s = "ply\nformat ascii 1.0\ncomment hi\nobj_info x\nelement material 2\n\
                 property list uchar float tex\nproperty int id\nelement vertex 3\n\
                 property float x\nproperty float y\nproperty float z\nproperty list uchar int n\n\
                 element face 1\nproperty uchar flags\nproperty list uchar int vertex_indices\n\
                 property list uchar float uv\nend_header\n2 0.5 0.5 7\n0 9\n\
                 0 0 0 0\n1 0 0 1 5\n0 1 0 2 5 6\n1 3 0 1 2 2 0.1 0.2\n";
        let m = parse(s.as_bytes()).unwrap();
        assert_eq!(m.mesh.triangles, vec![[0, 1, 2]]);
        assert_eq!(m.mesh.vertices_m[2].y, 1.0);
    }
}
