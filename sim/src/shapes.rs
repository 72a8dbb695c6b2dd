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
        }
    }

    /// Closed triangle mesh with outward normals.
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
        };
        TriangleMesh { vertices_m, triangles }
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
    }
}
