//! The primitives buildings are made of, turned into triangles and 2D footprints.

use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use planloc_mesh::TriangleMesh;

/// A solid primitive in the map frame (z up, metres).
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// A box: `map_from_box` places its centre; `half_extents_m` along its own axes.
    Box { map_from_box: Isometry3<f64>, half_extents_m: Vector3<f64> },
    /// A vertical prism with a regular polygon base (a cylinder for many sides).
    Prism { center: Point2<f64>, radius_m: f64, z_min_m: f64, z_max_m: f64, sides: usize },
    /// Any triangles (a user's floorplan), not necessarily closed.
    Mesh(TriangleMesh),
}

impl Shape {
    /// An axis-aligned box from its lower and upper corners.
    pub fn aabb(min: [f64; 3], max: [f64; 3]) -> Shape {
        let center = Vector3::new(min[0] + max[0], min[1] + max[1], min[2] + max[2]) * 0.5;
        let half = Vector3::new(max[0] - min[0], max[1] - min[1], max[2] - min[2]) * 0.5;
        Shape::Box { map_from_box: Isometry3::translation(center.x, center.y, center.z), half_extents_m: half }
    }

    /// A box standing on `z_bottom_m`, turned by `yaw_rad` about its vertical axis.
    pub fn standing_box(center_xy: [f64; 2], size_m: [f64; 3], z_bottom_m: f64, yaw_rad: f64) -> Shape {
        Shape::Box {
            map_from_box: Isometry3::from_parts(
                Translation3::new(center_xy[0], center_xy[1], z_bottom_m + size_m[2] / 2.0),
                UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad),
            ),
            half_extents_m: Vector3::new(size_m[0], size_m[1], size_m[2]) / 2.0,
        }
    }

    /// Corner points (boxes) or base polygon points at both heights (prisms), map frame.
    pub fn corners(&self) -> Vec<Point3<f64>> {
        match self {
            Shape::Box { map_from_box, half_extents_m: h } => {
                let mut corners = Vec::with_capacity(8);
                for sz in [-1.0, 1.0] {
                    for sy in [-1.0, 1.0] {
                        for sx in [-1.0, 1.0] {
                            corners.push(map_from_box * Point3::new(sx * h.x, sy * h.y, sz * h.z));
                        }
                    }
                }
                corners
            }
            Shape::Prism { center, radius_m, z_min_m, z_max_m, sides } => {
                let mut corners = Vec::with_capacity(2 * sides);
                for z in [*z_min_m, *z_max_m] {
                    for i in 0..*sides {
                        let a = std::f64::consts::TAU * i as f64 / *sides as f64;
                        corners.push(Point3::new(center.x + radius_m * a.cos(), center.y + radius_m * a.sin(), z));
                    }
                }
                corners
            }
            Shape::Mesh(mesh) => mesh.vertices_m.clone(),
        }
    }

    /// Closed triangle mesh with outward normals (a [`Shape::Mesh`] as it is).
    pub fn to_mesh(&self) -> TriangleMesh {
        let vertices_m = self.corners();
        let triangles = match self {
            // Corner index bits: x = bit 0, y = bit 1, z = bit 2.
            Shape::Box { .. } => vec![
                [0, 2, 3],
                [0, 3, 1], // bottom (-z)
                [4, 5, 7],
                [4, 7, 6], // top (+z)
                [0, 1, 5],
                [0, 5, 4], // -y
                [2, 6, 7],
                [2, 7, 3], // +y
                [0, 4, 6],
                [0, 6, 2], // -x
                [1, 3, 7],
                [1, 7, 5], // +x
            ],
            Shape::Prism { sides, .. } => {
                let n = *sides as u32;
                let mut t = Vec::with_capacity(4 * *sides);
                for i in 0..n {
                    let j = (i + 1) % n;
                    t.push([i, j, j + n]);
                    t.push([i, j + n, i + n]);
                }
                for i in 1..n - 1 {
                    t.push([0, i + 1, i]); // bottom
                    t.push([n, n + i, n + i + 1]); // top
                }
                t
            }
            Shape::Mesh(mesh) => mesh.triangles.clone(),
        };
        TriangleMesh { vertices_m, triangles }
    }

    /// The same shape moved up by `dz_m`.
    pub fn lifted(&self, dz_m: f64) -> Shape {
        match self {
            Shape::Box { map_from_box, half_extents_m } => {
                let mut map_from_box = *map_from_box;
                map_from_box.translation.vector.z += dz_m;
                Shape::Box { map_from_box, half_extents_m: *half_extents_m }
            }
            Shape::Prism { center, radius_m, z_min_m, z_max_m, sides } => Shape::Prism {
                center: *center,
                radius_m: *radius_m,
                z_min_m: z_min_m + dz_m,
                z_max_m: z_max_m + dz_m,
                sides: *sides,
            },
            Shape::Mesh(mesh) => Shape::Mesh(TriangleMesh {
                vertices_m: mesh.vertices_m.iter().map(|p| Point3::new(p.x, p.y, p.z + dz_m)).collect(),
                triangles: mesh.triangles.clone(),
            }),
        }
    }

    /// Outlines seen from above of what lies strictly between heights `z_lo` and `z_hi`:
    /// the whole [`Shape::footprint`] of a box or prism reaching into the band, and for a
    /// [`Shape::Mesh`] one convex outline per triangle, clipped to the band (a vertical
    /// triangle gives a 2-point segment).
    pub fn footprints_in_band(&self, z_lo: f64, z_hi: f64) -> Vec<Vec<Point2<f64>>> {
        match self {
            Shape::Mesh(mesh) => (0..mesh.triangles.len())
                .filter_map(|t| {
                    let clipped = clip_to_band(&mesh.triangle(t), z_lo, z_hi);
                    (!clipped.is_empty()).then(|| convex_hull(clipped.iter().map(|p| Point2::new(p.x, p.y)).collect()))
                })
                .collect(),
            _ => {
                let (z0, z1) = self.z_range_m();
                if z0 < z_hi && z1 > z_lo { vec![self.footprint()] } else { Vec::new() }
            }
        }
    }

    /// Height range covered, metres.
    pub fn z_range_m(&self) -> (f64, f64) {
        let corners = self.corners();
        let min = corners.iter().map(|p| p.z).fold(f64::INFINITY, f64::min);
        let max = corners.iter().map(|p| p.z).fold(f64::NEG_INFINITY, f64::max);
        (min, max)
    }

    /// Convex outline seen from above, counter-clockwise.
    pub fn footprint(&self) -> Vec<Point2<f64>> {
        let points: Vec<Point2<f64>> = self.corners().iter().map(|p| Point2::new(p.x, p.y)).collect();
        convex_hull(points)
    }
}

/// The part of a triangle with `z_lo < z < z_hi` as a convex polygon (Sutherland-Hodgman
/// against the two planes); empty when the triangle does not reach into the band.
pub fn clip_to_band(triangle: &[Point3<f64>; 3], z_lo: f64, z_hi: f64) -> Vec<Point3<f64>> {
    let zs = triangle.map(|p| p.z);
    if zs.iter().all(|&z| z <= z_lo) || zs.iter().all(|&z| z >= z_hi) {
        return Vec::new();
    }
    let mut polygon = triangle.to_vec();
    // Keep `sign * (z - level) >= 0`: above the floor of the band, then below its top.
    for (level, sign) in [(z_lo, 1.0), (z_hi, -1.0)] {
        let keep = |p: &Point3<f64>| sign * (p.z - level) >= 0.0;
        let mut out = Vec::with_capacity(polygon.len() + 1);
        for i in 0..polygon.len() {
            let (a, b) = (polygon[i], polygon[(i + 1) % polygon.len()]);
            if keep(&a) {
                out.push(a);
            }
            if keep(&a) != keep(&b) {
                let t = (level - a.z) / (b.z - a.z);
                out.push(a + (b - a) * t);
            }
        }
        polygon = out;
        if polygon.is_empty() {
            break;
        }
    }
    polygon
}

/// Andrew's monotone chain; counter-clockwise, no repeated end point.
pub fn convex_hull(mut points: Vec<Point2<f64>>) -> Vec<Point2<f64>> {
    points.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    points.dedup_by(|a, b| (a.x - b.x).abs() < 1e-12 && (a.y - b.y).abs() < 1e-12);
    if points.len() < 3 {
        return points;
    }
    let cross =
        |o: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>| (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x);
    let mut hull: Vec<Point2<f64>> = Vec::with_capacity(points.len() * 2);
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &Point2<f64>>> =
            if pass == 0 { Box::new(points.iter()) } else { Box::new(points.iter().rev()) };
        for p in iter {
            while hull.len() >= start + 2 && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], p) <= 0.0 {
                hull.pop();
            }
            hull.push(*p);
        }
        hull.pop();
    }
    hull
}

/// Whether `p` lies inside a convex counter-clockwise polygon.
pub fn inside_convex(polygon: &[Point2<f64>], p: &Point2<f64>) -> bool {
    if polygon.len() < 3 {
        return false;
    }
    (0..polygon.len()).all(|i| {
        let a = polygon[i];
        let b = polygon[(i + 1) % polygon.len()];
        (b.x - a.x) * (p.y - a.y) - (b.y - a.y) * (p.x - a.x) >= 0.0
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn total_area_and_outward(mesh: &TriangleMesh, inside: Point3<f64>) -> f64 {
        let mut area = 0.0;
        for i in 0..mesh.triangles.len() {
            let [a, b, c] = mesh.triangle(i);
            let n = (b - a).cross(&(c - a));
            let centroid = Point3::from((a.coords + b.coords + c.coords) / 3.0);
            assert!(n.dot(&(centroid - inside)) > 0.0, "triangle {i} faces inwards");
            area += n.norm() / 2.0;
        }
        area
    }

    #[test]
    fn a_box_mesh_is_closed_with_outward_normals() {
        let shape = Shape::standing_box([1.0, 2.0], [2.0, 3.0, 4.0], 0.0, 0.3);
        let area = total_area_and_outward(&shape.to_mesh(), Point3::new(1.0, 2.0, 2.0));
        assert!((area - 2.0 * (6.0 + 8.0 + 12.0)).abs() < 1e-9);
        assert_eq!(shape.z_range_m(), (0.0, 4.0));
        assert_eq!(shape.footprint().len(), 4);
    }

    #[test]
    fn a_prism_mesh_faces_outwards() {
        let shape =
            Shape::Prism { center: Point2::new(0.0, 0.0), radius_m: 0.5, z_min_m: 0.0, z_max_m: 1.8, sides: 12 };
        total_area_and_outward(&shape.to_mesh(), Point3::new(0.0, 0.0, 0.9));
        let footprint = shape.footprint();
        assert!(inside_convex(&footprint, &Point2::new(0.3, 0.1)));
        assert!(!inside_convex(&footprint, &Point2::new(0.6, 0.0)));
        let lifted = shape.lifted(2.0);
        assert_eq!(lifted.z_range_m(), (2.0, 3.8));
        assert_eq!(lifted.footprints_in_band(2.05, 3.3).len(), 1);
        assert!(shape.footprints_in_band(2.05, 3.3).is_empty());
    }

    #[test]
    fn mesh_footprints_are_triangles_clipped_to_the_band() {
        // A vertical wall triangle from z 0 to 3 along x, and a floor triangle at z 0.
        let mesh = TriangleMesh {
            vertices_m: vec![
                Point3::new(0.0, 1.0, 0.0),
                Point3::new(4.0, 1.0, 0.0),
                Point3::new(0.0, 1.0, 3.0),
                Point3::new(0.0, 0.0, 0.0),
                Point3::new(1.0, 0.0, 0.0),
                Point3::new(0.0, -1.0, 0.0),
            ],
            triangles: vec![[0, 1, 2], [3, 4, 5]],
        };
        let footprints = Shape::Mesh(mesh.clone()).footprints_in_band(0.05, 1.5);
        assert_eq!(footprints.len(), 1, "the floor is below the band");
        // The wall seen from above is a segment from x = 0 to x = 4 * (1 - 0.05 / 3).
        let wall = &footprints[0];
        assert_eq!(wall.len(), 2, "{wall:?}");
        let xs: Vec<f64> = wall.iter().map(|p| p.x).collect();
        assert!(xs.iter().any(|x| x.abs() < 1e-9) && xs.iter().any(|x| (x - 4.0 * (1.0 - 0.05 / 3.0)).abs() < 1e-9));
        let clipped = clip_to_band(&mesh.triangle(0), 1.0, 2.0);
        assert_eq!(clipped.len(), 4);
        assert!(clipped.iter().all(|p| (1.0 - 1e-12..=2.0 + 1e-12).contains(&p.z)));
        assert_eq!(Shape::Mesh(mesh).lifted(1.0).z_range_m(), (1.0, 4.0));
    }
}
