//! [`TriangleMesh`]: vertices in metres and index triples, nothing more.

use nalgebra::{Isometry3, Point3, Vector3};

use crate::MeshError;

/// Triangles of area below this (m^2) are degenerate: the loaders drop them and
/// [`crate::MeshIndex`] leaves them out (a micro-sliver has no useful normal).
pub const DEGENERATE_AREA_M2: f64 = 1e-12;

/// An indexed triangle mesh in metres.
///
/// Plain data: the fields are public and nothing is cached, so any edit is allowed;
/// [`TriangleMesh::validate`] says whether the result is still a usable mesh. Triangles wind
/// counter-clockwise seen from the side their normal points to (right-hand rule).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriangleMesh {
    pub vertices_m: Vec<Point3<f64>>,
    pub triangles: Vec<[u32; 3]>,
}

impl TriangleMesh {
    /// A mesh from its parts, checked by [`TriangleMesh::validate`].
    pub fn new(vertices_m: Vec<Point3<f64>>, triangles: Vec<[u32; 3]>) -> Result<Self, MeshError> {
        let mesh = Self { vertices_m, triangles };
        mesh.validate()?;
        Ok(mesh)
    }

    /// Checks that every index is in range and every coordinate is finite.
    ///
    /// Degenerate triangles are allowed here (they are harmless data); an empty mesh too.
    pub fn validate(&self) -> Result<(), MeshError> {
        if self.vertices_m.len() > u32::MAX as usize + 1 {
            return Err(MeshError::InvalidMesh {
                what: format!("{} vertices do not fit u32 indices", self.vertices_m.len()),
            });
        }
        if let Some(i) = self.vertices_m.iter().position(|p| !p.coords.iter().all(|c| c.is_finite())) {
            return Err(MeshError::InvalidMesh { what: format!("vertex {i} has a non-finite coordinate") });
        }
        for (t, tri) in self.triangles.iter().enumerate() {
            if let Some(&i) = tri.iter().find(|&&i| i as usize >= self.vertices_m.len()) {
                return Err(MeshError::InvalidMesh {
                    what: format!(
                        "triangle {t} refers to vertex {i}, but there are {} vertices",
                        self.vertices_m.len()
                    ),
                });
            }
        }
        Ok(())
    }

    /// True when the mesh has no triangles (vertices alone are not a surface).
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// The corners of triangle `i`. Panics if `i` or its indices are out of range.
    pub fn triangle(&self, i: usize) -> [Point3<f64>; 3] {
        self.triangles[i].map(|v| self.vertices_m[v as usize])
    }

    /// Unit normal of triangle `i` by the right-hand rule; zero for a degenerate triangle.
    pub fn triangle_normal(&self, i: usize) -> Vector3<f64> {
        triangle_normal(&self.triangle(i))
    }

    /// Area of triangle `i` in m^2.
    pub fn triangle_area(&self, i: usize) -> f64 {
        triangle_area(&self.triangle(i))
    }

    /// Sum of all triangle areas in m^2.
    pub fn total_area_m2(&self) -> f64 {
        (0..self.triangles.len()).map(|i| self.triangle_area(i)).sum()
    }

    /// Component-wise `(min, max)` over all vertices (referenced or not).
    ///
    /// A mesh without vertices gives the empty box `(+inf, -inf)`.
    pub fn bounds(&self) -> (Point3<f64>, Point3<f64>) {
        let mut min = Point3::from(Vector3::repeat(f64::INFINITY));
        let mut max = Point3::from(Vector3::repeat(f64::NEG_INFINITY));
        for p in &self.vertices_m {
            min = min.inf(p);
            max = max.sup(p);
        }
        (min, max)
    }

    /// Adds `other`'s vertices and triangles, offsetting its indices.
    ///
    /// Panics if the result would have more than `u32::MAX + 1` vertices (about 100 GB of
    /// vertices: not a floorplan).
    pub fn append(&mut self, other: &TriangleMesh) {
        assert!(
            self.vertices_m.len() + other.vertices_m.len() <= u32::MAX as usize + 1,
            "appended mesh exceeds u32 vertex indices"
        );
        // In range by the assert (an index can be u32::MAX only if the sum fits).
        let offset = self.vertices_m.len() as u32;
        self.vertices_m.extend_from_slice(&other.vertices_m);
        self.triangles.extend(other.triangles.iter().map(|t| t.map(|i| i + offset)));
    }

    /// A copy with every vertex moved by `pose` (triangles unchanged).
    pub fn transformed(&self, pose: &Isometry3<f64>) -> TriangleMesh {
        TriangleMesh {
            vertices_m: self.vertices_m.iter().map(|p| pose * p).collect(),
            triangles: self.triangles.clone(),
        }
    }
}

/// Unit right-hand normal of a triangle; zero when it is degenerate.
pub(crate) fn triangle_normal(t: &[Point3<f64>; 3]) -> Vector3<f64> {
    (t[1] - t[0]).cross(&(t[2] - t[0])).try_normalize(0.0).unwrap_or_else(Vector3::zeros)
}

pub(crate) fn triangle_area(t: &[Point3<f64>; 3]) -> f64 {
    0.5 * (t[1] - t[0]).cross(&(t[2] - t[0])).norm()
}

/// Repeated index or area below [`DEGENERATE_AREA_M2`]. Indices must be in range.
pub(crate) fn is_degenerate(vertices_m: &[Point3<f64>], tri: [u32; 3]) -> bool {
    if tri[0] == tri[1] || tri[1] == tri[2] || tri[0] == tri[2] {
        return true;
    }
    let t = tri.map(|i| vertices_m[i as usize]);
    let area = triangle_area(&t);
    area.is_nan() || area < DEGENERATE_AREA_M2
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn unit_triangle() -> TriangleMesh {
        TriangleMesh::new(
            vec![Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0)],
            vec![[0, 1, 2]],
        )
        .unwrap()
    }

    #[test]
    fn normal_follows_right_hand_rule_and_area_is_half() {
        let m = unit_triangle();
        assert_eq!(m.triangle_normal(0), Vector3::z());
        assert_eq!(m.triangle_area(0), 0.5);
        let flipped = TriangleMesh::new(m.vertices_m.clone(), vec![[0, 2, 1]]).unwrap();
        assert_eq!(flipped.triangle_normal(0), -Vector3::z());
    }

    #[test]
    fn bounds_cover_vertices_and_empty_is_inverted() {
        let (min, max) = unit_triangle().bounds();
        assert_eq!(min, Point3::new(0.0, 0.0, 0.0));
        assert_eq!(max, Point3::new(1.0, 1.0, 0.0));
        let (min, max) = TriangleMesh::default().bounds();
        assert!(min.x > max.x);
        assert!(TriangleMesh::default().is_empty());
    }

    #[test]
    fn append_offsets_indices() {
        let mut m = unit_triangle();
        m.append(&unit_triangle().transformed(&Translation3::new(0.0, 0.0, 1.0).into()));
        assert_eq!(m.triangles, vec![[0, 1, 2], [3, 4, 5]]);
        assert_eq!(m.triangle(1)[0], Point3::new(0.0, 0.0, 1.0));
        m.validate().unwrap();
    }

    #[test]
    fn transformed_rotates_normals() {
        let pose = Isometry3::from_parts(
            Translation3::new(5.0, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2),
        );
        let m = unit_triangle().transformed(&pose);
        assert!((m.triangle_normal(0) - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
        assert!((m.triangle_area(0) - 0.5).abs() < 1e-12);
        assert_eq!(m.vertices_m[0], Point3::new(5.0, 0.0, 0.0));
    }

    #[test]
    fn validate_rejects_bad_index_and_nan() {
        let mut m = unit_triangle();
        m.triangles.push([0, 1, 3]);
        assert!(matches!(m.validate(), Err(MeshError::InvalidMesh { .. })));
        let mut m = unit_triangle();
        m.vertices_m[1].y = f64::NAN;
        assert!(matches!(m.validate(), Err(MeshError::InvalidMesh { .. })));
    }

    #[test]
    fn degenerate_means_repeated_index_or_tiny_area() {
        let v = vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(2.0, 0.0, 0.0),
            Point3::new(0.0, 1e-13, 0.0),
            Point3::new(0.0, 1.0, 0.0),
        ];
        assert!(is_degenerate(&v, [0, 0, 1]));
        assert!(is_degenerate(&v, [0, 1, 2])); // collinear
        assert!(is_degenerate(&v, [0, 1, 3])); // area 5e-14
        assert!(!is_degenerate(&v, [0, 1, 4]));
    }
}
