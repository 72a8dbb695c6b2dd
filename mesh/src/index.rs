//! [`MeshIndex`]: ray casts and closest points on a [`TriangleMesh`], through parry3d's BVH.
//!
//! parry3d works in `f32`. It is used only to find *which* triangle answers; the distance and
//! point are then recomputed in `f64` on the original triangle, so results are exact to
//! `f64` rounding except when two triangles are within `f32` noise (~1e-6 of the mesh size)
//! of each other, where either may be reported.
//!
//! [`MeshIndex::with_closest_point_grid`] adds a voxel grid of candidate triangles
//! (`grid.rs`) that answers bounded closest-point queries near the mesh without the BVH,
//! exactly in `f64`.

use nalgebra::{Point3, Vector3};
use parry3d::query::Ray;
use parry3d::shape::{CompositeShapeRef, TriMesh};

use crate::convert::{point_to_parry, vector_to_parry};
use crate::geometry::closest_point_on_triangle;
use crate::grid::{ClosestPointGrid, GridAnswer};
use crate::mesh::{is_degenerate, triangle_normal};
use crate::{MeshError, TriangleMesh};

/// A ray's first hit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RayHit {
    /// Along the ray from its origin, in metres (the direction is normalised first).
    pub distance_m: f64,
    /// The hit point, `origin + distance_m * direction.normalize()`.
    pub point: Point3<f64>,
    /// Index into [`TriangleMesh::triangles`] of the mesh the index was built from.
    pub triangle: u32,
    /// The triangle's geometric unit normal (right-hand rule), whichever side was hit.
    pub normal: Vector3<f64>,
    /// The ray hit the side the normal points away from (it travelled along the normal).
    pub back_face: bool,
}

impl RayHit {
    /// The normal flipped to point against the ray, i.e. towards the sensor.
    pub fn facing_normal(&self) -> Vector3<f64> {
        if self.back_face { -self.normal } else { self.normal }
    }
}

/// The point of the mesh closest to a query point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClosestPoint {
    pub point: Point3<f64>,
    pub distance_m: f64,
    /// Index into [`TriangleMesh::triangles`] of the triangle the point lies on.
    pub triangle: u32,
    /// That triangle's geometric unit normal (right-hand rule).
    pub normal: Vector3<f64>,
}

/// A BVH over a mesh's triangles for ray casts and closest-point queries.
///
/// Build once, query from many threads: every query takes `&self` and the index is
/// `Send + Sync`. Degenerate triangles (see [`crate::DEGENERATE_AREA_M2`]) are left out of
/// the BVH; every triangle index returned refers to the input mesh.
pub struct MeshIndex {
    mesh: TriangleMesh,
    trimesh: TriMesh,
    /// Subtracted from every coordinate before narrowing to `f32` (the bounds' centre).
    origin_m: Vector3<f64>,
    /// parry's triangle `k` is input triangle `input_triangle[k]`.
    input_triangle: Vec<u32>,
    /// Candidate triangles per voxel for closest points near the mesh, if built.
    grid: Option<ClosestPointGrid>,
}

impl std::fmt::Debug for MeshIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MeshIndex")
            .field("vertices", &self.mesh.vertices_m.len())
            .field("triangles", &self.mesh.triangles.len())
            .field("indexed_triangles", &self.input_triangle.len())
            .field("closest_point_grid", &self.grid.as_ref().map(ClosestPointGrid::describe))
            .finish()
    }
}

impl MeshIndex {
    /// Builds the BVH. Fails if the mesh is invalid or has no non-degenerate triangle, or if
    /// it is too large for `f32` (over ~1e38 m across).
    pub fn new(mesh: &TriangleMesh) -> Result<MeshIndex, MeshError> {
        Self::from_mesh(mesh.clone())
    }

    /// [`MeshIndex::new`] without copying the mesh.
    pub fn from_mesh(mesh: TriangleMesh) -> Result<MeshIndex, MeshError> {
        mesh.validate()?;
        let (min, max) = mesh.bounds();
        let origin_m = if mesh.vertices_m.is_empty() { Vector3::zeros() } else { (min.coords + max.coords) / 2.0 };
        let mut input_triangle = Vec::with_capacity(mesh.triangles.len());
        let mut indices = Vec::with_capacity(mesh.triangles.len());
        for (i, &t) in mesh.triangles.iter().enumerate() {
            if !is_degenerate(&mesh.vertices_m, t) {
                // Triangles, unlike vertices, are not bounded by u32 indices.
                let i = u32::try_from(i)
                    .map_err(|_| MeshError::InvalidMesh { what: "more than u32::MAX triangles".into() })?;
                input_triangle.push(i);
                indices.push(t);
            }
        }
        if indices.is_empty() {
            return Err(MeshError::InvalidMesh {
                what: format!("no triangle to index ({} triangles, all degenerate or none)", mesh.triangles.len()),
            });
        }
        let vertices: Vec<_> = mesh.vertices_m.iter().map(|p| point_to_parry(p, &origin_m)).collect();
        if !vertices.iter().all(|v| v.is_finite()) {
            return Err(MeshError::InvalidMesh { what: "coordinates overflow f32 after centring".into() });
        }
        let trimesh = TriMesh::new(vertices, indices)
            .map_err(|e| MeshError::InvalidMesh { what: format!("parry3d refused the mesh: {e}") })?;
        // parry keeps triangles in order unless asked to clean up (no flags here); if that
        // ever changes, the index map would be wrong, so refuse rather than mislabel.
        if trimesh.num_triangles() != input_triangle.len() {
            return Err(MeshError::InvalidMesh {
                what: format!("parry3d kept {} of {} triangles", trimesh.num_triangles(), input_triangle.len()),
            });
        }
        Ok(MeshIndex { mesh, trimesh, origin_m, input_triangle, grid: None })
    }

    /// Adds a voxel grid (cells of `cell_m`, doubled for very large meshes) that answers
    /// [`MeshIndex::closest_point_within`] for limits up to `reach_m` by testing the few
    /// triangles listed for the query's cell, exactly, instead of descending the BVH: several
    /// times faster for the many queries near a static mesh that ICP makes. Building costs
    /// some milliseconds per hundred triangles; memory is 4 bytes per cell plus the lists.
    /// Answers are the same as without the grid, except that between triangles at equal
    /// distance either may be reported.
    pub fn with_closest_point_grid(mut self, cell_m: f64, reach_m: f64) -> MeshIndex {
        let triangles = self.input_triangle.iter().map(|&t| (t, self.mesh.triangle(t as usize)));
        self.grid = ClosestPointGrid::new(triangles, cell_m, reach_m);
        self
    }

    /// The mesh this index was built from.
    pub fn mesh(&self) -> &TriangleMesh {
        &self.mesh
    }

    /// Triangles of the input mesh (degenerate ones included).
    pub fn triangle_count(&self) -> usize {
        self.mesh.triangles.len()
    }

    /// The first triangle the ray meets within `max_range_m` (either side of it).
    ///
    /// `direction` need not be unit length. `None` for a miss, and for a zero or non-finite
    /// direction, a non-finite origin or a negative range. `f64::INFINITY` is a valid range.
    pub fn cast_ray(&self, origin: &Point3<f64>, direction: &Vector3<f64>, max_range_m: f64) -> Option<RayHit> {
        let norm = direction.norm();
        // `>=` is false for a NaN range.
        let usable =
            norm > 0.0 && norm.is_finite() && origin.coords.iter().all(|c| c.is_finite()) && max_range_m >= 0.0;
        if !usable {
            return None;
        }
        let dir = direction / norm;
        let ray = Ray::new(point_to_parry(origin, &self.origin_m), vector_to_parry(&dir));
        let (k, toi_f32) = CompositeShapeRef(&self.trimesh).cast_local_ray(&ray, f32_limit(max_range_m), true)?;
        let triangle = self.input_triangle[k as usize];
        let corners = self.mesh.triangle(triangle as usize);
        let normal = triangle_normal(&corners);
        let along = dir.dot(&normal);
        // Exact plane distance in f64; a grazing ray keeps parry's value (the plane
        // intersection is ill-conditioned there, and so is any answer).
        let distance_m =
            if along.abs() > 1e-6 { ((corners[0] - origin).dot(&normal) / along).max(0.0) } else { f64::from(toi_f32) };
        if distance_m > max_range_m {
            return None;
        }
        Some(RayHit { distance_m, point: origin + dir * distance_m, triangle, normal, back_face: along > 0.0 })
    }

    /// The closest point of the mesh to `p`.
    ///
    /// `p` must be finite: a NaN or infinite `p` gives `distance_m = NaN` (and `point = p`,
    /// `triangle = 0`, a NaN normal), so that the NaN propagates rather than panicking.
    pub fn closest_point(&self, p: &Point3<f64>) -> ClosestPoint {
        self.closest_point_within(p, f64::INFINITY).unwrap_or(ClosestPoint {
            point: *p,
            distance_m: f64::NAN,
            triangle: 0,
            normal: Vector3::repeat(f64::NAN),
        })
    }

    /// The closest point of the mesh to `p` if it is at most `max_distance_m` away.
    ///
    /// Cheaper than [`MeshIndex::closest_point`] when the mesh is far: the BVH prunes every
    /// box further than the limit. `None` also for a non-finite `p` or a negative limit.
    pub fn closest_point_within(&self, p: &Point3<f64>, max_distance_m: f64) -> Option<ClosestPoint> {
        // `>=` is false for a NaN limit.
        if !(p.coords.iter().all(|c| c.is_finite()) && max_distance_m >= 0.0) {
            return None;
        }
        if let Some(grid) = &self.grid
            && max_distance_m <= grid.reach_m
        {
            match grid.closest(p) {
                GridAnswer::Closest(closest) => return (closest.distance_m <= max_distance_m).then_some(closest),
                GridAnswer::Nothing => return None,
                GridAnswer::Unknown => {}
            }
        }
        let (k, _) = CompositeShapeRef(&self.trimesh).project_local_point(
            point_to_parry(p, &self.origin_m),
            f32_limit(max_distance_m),
            false,
        )?;
        let triangle = self.input_triangle[k as usize];
        let corners = self.mesh.triangle(triangle as usize);
        let point = closest_point_on_triangle(p, &corners);
        let distance_m = (p - point).norm();
        (distance_m <= max_distance_m).then(|| ClosestPoint {
            point,
            distance_m,
            triangle,
            normal: triangle_normal(&corners),
        })
    }

    /// Distance from `p` to the mesh in metres (NaN for a non-finite `p`).
    pub fn distance_m(&self, p: &Point3<f64>) -> f64 {
        self.closest_point(p).distance_m
    }
}

/// A limit for parry's `f32` search, a little looser than `limit_m` so that `f32` rounding
/// never loses a candidate the exact `f64` check would keep (parry also compares with `<`).
fn f32_limit(limit_m: f64) -> f32 {
    let loose = limit_m * (1.0 + 1e-5) + 1e-4;
    if loose < f64::from(f32::MAX) { loose as f32 } else { f32::MAX }
}

#[cfg(test)]
mod tests;
