//! Ray casts and closest points against hand-checked cases and a brute-force reference.

use std::time::Instant;

use nalgebra::{Point3, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::{MeshError, MeshIndex, TriangleMesh};

/// The unit square at height `z`, as triangles [0 1 2] (below the diagonal y = x) and
/// [0 2 3], normals +z.
fn quad(z: f64) -> TriangleMesh {
    TriangleMesh::new(
        vec![Point3::new(0.0, 0.0, z), Point3::new(1.0, 0.0, z), Point3::new(1.0, 1.0, z), Point3::new(0.0, 1.0, z)],
        vec![[0, 1, 2], [0, 2, 3]],
    )
    .unwrap()
}

/// Brute-force reference, written differently from the library: project on the plane and
/// keep it if inside (barycentric signs), otherwise the best of the three edges.
fn reference_closest(p: &Point3<f64>, t: &[Point3<f64>; 3]) -> Point3<f64> {
    let n = (t[1] - t[0]).cross(&(t[2] - t[0]));
    let on_plane = p - n * ((p - t[0]).dot(&n) / n.norm_squared());
    let inside = (0..3).all(|i| {
        let (a, b) = (t[i], t[(i + 1) % 3]);
        (b - a).cross(&(on_plane - a)).dot(&n) >= 0.0
    });
    if inside {
        return on_plane;
    }
    (0..3)
        .map(|i| {
            let (a, b) = (t[i], t[(i + 1) % 3]);
            let s = ((p - a).dot(&(b - a)) / (b - a).norm_squared()).clamp(0.0, 1.0);
            a + (b - a) * s
        })
        .min_by(|x, y| (p - x).norm().total_cmp(&(p - y).norm()))
        .unwrap()
}

fn random_point(rng: &mut StdRng, r: f64) -> Point3<f64> {
    Point3::new(rng.random_range(-r..r), rng.random_range(-r..r), rng.random_range(-r..r))
}

#[test]
fn ray_hits_known_quad_at_known_distance_and_triangle() {
    let index = MeshIndex::new(&quad(2.0)).unwrap();
    let down = Vector3::new(0.0, 0.0, -3.0); // not unit on purpose
    let hit = index.cast_ray(&Point3::new(0.75, 0.25, 7.0), &down, 100.0).unwrap();
    assert!((hit.distance_m - 5.0).abs() < 1e-12, "{hit:?}");
    assert_eq!(hit.triangle, 0);
    assert_eq!(hit.normal, Vector3::z());
    assert!(!hit.back_face);
    assert_eq!(hit.facing_normal(), Vector3::z());
    assert!((hit.point - Point3::new(0.75, 0.25, 2.0)).norm() < 1e-12);

    // From below: the back face, triangle 1.
    let hit = index.cast_ray(&Point3::new(0.25, 0.75, -1.0), &Vector3::z(), 100.0).unwrap();
    assert!((hit.distance_m - 3.0).abs() < 1e-12);
    assert_eq!(hit.triangle, 1);
    assert!(hit.back_face);
    assert_eq!(hit.facing_normal(), -Vector3::z());

    // A slanted ray: exact in f64.
    let dir = Vector3::new(0.01, 0.02, -1.0);
    let origin = Point3::new(0.3, 0.2, 12.0);
    let hit = index.cast_ray(&origin, &dir, 100.0).unwrap();
    assert!((hit.distance_m - 10.0 * dir.norm()).abs() < 1e-12, "{hit:?}");
}

#[test]
fn ray_misses_give_none() {
    let index = MeshIndex::new(&quad(0.0)).unwrap();
    let o = Point3::new(0.5, 0.5, 1.0);
    assert!(index.cast_ray(&o, &Vector3::z(), 100.0).is_none()); // away
    assert!(index.cast_ray(&Point3::new(1.5, 0.5, 1.0), &-Vector3::z(), 100.0).is_none()); // beside
    assert!(index.cast_ray(&o, &-Vector3::z(), 0.999).is_none()); // short
    assert!(index.cast_ray(&o, &-Vector3::z(), 1.0).is_some()); // exactly in range
    assert!(index.cast_ray(&o, &Vector3::x(), 100.0).is_none()); // parallel
    assert!(index.cast_ray(&o, &Vector3::zeros(), 100.0).is_none());
    assert!(index.cast_ray(&o, &Vector3::new(f64::NAN, 0.0, -1.0), 100.0).is_none());
    assert!(index.cast_ray(&o, &-Vector3::z(), -1.0).is_none());
    assert!(index.cast_ray(&o, &-Vector3::z(), f64::INFINITY).is_some());
}

#[test]
fn nearest_of_several_surfaces_is_reported() {
    let mut mesh = quad(5.0);
    mesh.append(&quad(2.0));
    mesh.append(&quad(8.0));
    let index = MeshIndex::new(&mesh).unwrap();
    let hit = index.cast_ray(&Point3::new(0.5, 0.2, 0.0), &Vector3::z(), 100.0).unwrap();
    assert_eq!((hit.distance_m, hit.triangle), (2.0, 2));
}

#[test]
fn triangle_indices_refer_to_the_input_mesh_despite_degenerates() {
    let mut mesh = quad(0.0);
    // Two degenerate triangles first: parry never sees them, the index map must skip them.
    mesh.triangles.insert(0, [0, 0, 1]);
    mesh.triangles.insert(0, [0, 1, 1]);
    let index = MeshIndex::new(&mesh).unwrap();
    assert_eq!(index.triangle_count(), 4);
    let hit = index.cast_ray(&Point3::new(0.25, 0.75, 1.0), &-Vector3::z(), 10.0).unwrap();
    assert_eq!(hit.triangle, 3);
    let cp = index.closest_point(&Point3::new(0.75, 0.25, 1.0));
    assert_eq!(cp.triangle, 2);
    assert_eq!(index.mesh(), &mesh);
}

#[test]
fn index_refuses_meshes_without_usable_triangles() {
    let e = MeshIndex::new(&TriangleMesh::default()).unwrap_err();
    assert!(matches!(e, MeshError::InvalidMesh { .. }), "{e}");
    let mut m = quad(0.0);
    m.triangles = vec![[0, 0, 1]];
    assert!(matches!(MeshIndex::new(&m), Err(MeshError::InvalidMesh { .. })));
    m.triangles = vec![[0, 1, 9]];
    assert!(matches!(MeshIndex::new(&m), Err(MeshError::InvalidMesh { .. })));
}

#[test]
fn closest_point_regions_match_brute_force_on_random_triangles() {
    let mut rng = StdRng::seed_from_u64(7);
    for _ in 0..2000 {
        let t = [0; 3].map(|_| random_point(&mut rng, 5.0));
        let mesh = TriangleMesh::new(t.to_vec(), vec![[0, 1, 2]]).unwrap();
        if mesh.triangle_area(0) < 1e-3 {
            continue;
        }
        let index = MeshIndex::new(&mesh).unwrap();
        let n = mesh.triangle_normal(0);
        let height = rng.random_range(-3.0..3.0);

        // Above the interior.
        let (u, v) = loop {
            let (u, v) = (rng.random_range(0.02..0.96), rng.random_range(0.02..0.96));
            if u + v < 0.98 {
                break (u, v);
            }
        };
        let inside = t[0] + (t[1] - t[0]) * u + (t[2] - t[0]) * v;
        // Beside edge ab: out of the triangle, in its plane, then lifted.
        let e = rng.random_range(0.1..0.9);
        let on_edge = t[0] + (t[1] - t[0]) * e;
        let out_of_edge = n.cross(&(t[1] - t[0])).normalize() * -rng.random_range(0.1..2.0);
        // Beyond vertex a: away from both of its edges.
        let away = -((t[1] - t[0]).normalize() + (t[2] - t[0]).normalize()).normalize();
        let cases = [
            ("interior", inside + n * height, Some(inside)),
            ("edge", on_edge + out_of_edge + n * height, Some(on_edge)),
            ("vertex", t[0] + away * rng.random_range(0.1..2.0) + n * height, Some(t[0])),
            ("anywhere", random_point(&mut rng, 8.0), None),
        ];
        for (what, p, expected) in cases {
            let reference = reference_closest(&p, &t);
            if let Some(e) = expected {
                assert!((reference - e).norm() < 1e-9, "{what}: test setup");
            }
            let got = index.closest_point(&p);
            assert!((got.point - reference).norm() < 1e-5, "{what}: {got:?} vs {reference}");
            assert!((got.distance_m - (p - reference).norm()).abs() < 1e-5, "{what}");
            assert_eq!(got.normal, n);
            assert_eq!(index.distance_m(&p), got.distance_m);
        }
    }
}

#[test]
fn closest_point_on_many_triangles_matches_brute_force() {
    let mut rng = StdRng::seed_from_u64(11);
    let mut mesh = TriangleMesh::default();
    for _ in 0..300 {
        let c = random_point(&mut rng, 20.0);
        let t: Vec<_> = (0..3).map(|_| c + random_point(&mut rng, 1.5).coords).collect();
        mesh.append(&TriangleMesh::new(t, vec![[0, 1, 2]]).unwrap());
    }
    let index = MeshIndex::new(&mesh).unwrap();
    for _ in 0..3000 {
        let p = random_point(&mut rng, 25.0);
        let (best, d) = (0..mesh.triangles.len())
            .map(|i| (i, (p - reference_closest(&p, &mesh.triangle(i))).norm()))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        let got = index.closest_point(&p);
        assert!((got.distance_m - d).abs() < 1e-5, "{got:?} vs {best} at {d}");
        // The reported point lies on the reported triangle.
        let t = mesh.triangle(got.triangle as usize);
        assert!((reference_closest(&got.point, &t) - got.point).norm() < 1e-6);

        // Within a limit: the same answer, or None exactly when it is further.
        let limit = rng.random_range(0.0..6.0);
        match index.closest_point_within(&p, limit) {
            Some(w) => {
                assert!(d <= limit + 1e-9);
                assert!((w.distance_m - d).abs() < 1e-5);
            }
            None => assert!(d > limit - 1e-9, "{d} within {limit} but None"),
        }
    }
}

#[test]
fn closest_point_grid_gives_the_bvh_answers() {
    let mut rng = StdRng::seed_from_u64(12);
    // Scattered triangles, and a room whose walls meet at edges and corners.
    let mut scattered = TriangleMesh::default();
    for _ in 0..300 {
        let c = random_point(&mut rng, 10.0);
        let t: Vec<_> = (0..3).map(|_| c + random_point(&mut rng, 1.5).coords).collect();
        scattered.append(&TriangleMesh::new(t, vec![[0, 1, 2]]).unwrap());
    }
    for (mesh, cell_m) in [(scattered, 0.3), (box_room(Vector3::new(10.0, 8.0, 3.0), 3), 0.2)] {
        let plain = MeshIndex::new(&mesh).unwrap();
        let gridded = MeshIndex::new(&mesh).unwrap().with_closest_point_grid(cell_m, 2.0);
        assert!(format!("{gridded:?}").contains("cells of"), "{gridded:?}");
        for _ in 0..20_000 {
            let p = random_point(&mut rng, 14.0) + Vector3::new(5.0, 4.0, 1.5);
            let limit = [0.05, 0.5, 2.0, 3.0][rng.random_range(0..4)];
            let (a, b) = (plain.closest_point_within(&p, limit), gridded.closest_point_within(&p, limit));
            match (a, b) {
                (Some(a), Some(b)) => {
                    assert!((a.distance_m - b.distance_m).abs() < 1e-9, "{p} {limit}: {a:?} vs {b:?}");
                    let t = mesh.triangle(b.triangle as usize);
                    assert!((reference_closest(&p, &t) - b.point).norm() < 1e-9);
                    assert_eq!(b.normal, mesh.triangle_normal(b.triangle as usize));
                }
                (None, None) => {}
                // f32 in the BVH may put a point at the limit on either side of it.
                (a, b) => {
                    let d = plain.distance_m(&p);
                    assert!((d - limit).abs() < 1e-5, "{p} {limit}: {a:?} vs {b:?}");
                }
            }
        }
    }
}

#[test]
fn closest_point_within_returns_none_beyond_the_limit() {
    let index = MeshIndex::new(&quad(0.0)).unwrap();
    let p = Point3::new(0.5, 0.5, 3.0);
    assert!(index.closest_point_within(&p, 2.9).is_none());
    let cp = index.closest_point_within(&p, 3.0).unwrap();
    assert_eq!(cp.distance_m, 3.0);
    assert_eq!(cp.point, Point3::new(0.5, 0.5, 0.0));
    assert!(index.closest_point_within(&p, -1.0).is_none());
    // A point on the surface: found at a tiny limit (0.0 itself is at the mercy of the
    // last bit of the f64 projection).
    let on = index.closest_point_within(&Point3::new(0.2, 0.3, 0.0), 1e-12).unwrap();
    assert!(on.distance_m < 1e-15);
    assert!(index.distance_m(&Point3::new(f64::NAN, 0.0, 0.0)).is_nan());
}

#[test]
fn far_from_origin_meshes_keep_f64_precision() {
    // A building at UTM-like coordinates: f32 alone would be ~0.5 m off.
    let offset = Vector3::new(4.5e6, 5.3e6, 300.0);
    let mut mesh = quad(0.0);
    for v in &mut mesh.vertices_m {
        *v += offset;
    }
    let index = MeshIndex::new(&mesh).unwrap();
    let p = Point3::new(0.3, 0.6, 0.123_456_789) + offset;
    let cp = index.closest_point(&p);
    assert!((cp.distance_m - 0.123_456_789).abs() < 1e-6, "{cp:?}");
    let hit = index.cast_ray(&p, &-Vector3::z(), 10.0).unwrap();
    assert!((hit.distance_m - 0.123_456_789).abs() < 1e-6, "{hit:?}");
}

#[test]
fn index_is_send_and_sync() {
    fn check<T: Send + Sync>() {}
    check::<MeshIndex>();
    let index = MeshIndex::new(&quad(1.0)).unwrap();
    std::thread::scope(|s| {
        for k in 0..4 {
            let index = &index;
            s.spawn(move || {
                let p = Point3::new(0.1 * k as f64, 0.5, 0.0);
                assert!((index.distance_m(&p) - 1.0).abs() < 1e-12);
            });
        }
    });
}

/// A closed box room `size` with each face cut into an `n` x `n` grid (normals inward).
fn box_room(size: Vector3<f64>, n: usize) -> TriangleMesh {
    let mut mesh = TriangleMesh::default();
    // Each face: an origin corner and two edge vectors; u x v points into the room.
    let faces = [
        (Point3::origin(), Vector3::new(size.x, 0.0, 0.0), Vector3::new(0.0, size.y, 0.0)),
        (Point3::new(0.0, 0.0, size.z), Vector3::new(0.0, size.y, 0.0), Vector3::new(size.x, 0.0, 0.0)),
        (Point3::origin(), Vector3::new(0.0, 0.0, size.z), Vector3::new(size.x, 0.0, 0.0)),
        (Point3::new(0.0, size.y, 0.0), Vector3::new(size.x, 0.0, 0.0), Vector3::new(0.0, 0.0, size.z)),
        (Point3::origin(), Vector3::new(0.0, size.y, 0.0), Vector3::new(0.0, 0.0, size.z)),
        (Point3::new(size.x, 0.0, 0.0), Vector3::new(0.0, 0.0, size.z), Vector3::new(0.0, size.y, 0.0)),
    ];
    for (o, u, v) in faces {
        let base = mesh.vertices_m.len() as u32;
        for j in 0..=n {
            for i in 0..=n {
                let p = o + u * (i as f64 / n as f64) + v * (j as f64 / n as f64);
                mesh.vertices_m.push(p);
            }
        }
        let at = |i: usize, j: usize| base + (j * (n + 1) + i) as u32;
        for j in 0..n {
            for i in 0..n {
                mesh.triangles.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
                mesh.triangles.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
            }
        }
    }
    mesh
}

#[test]
fn box_room_rays_hit_the_walls_from_inside() {
    let size = Vector3::new(10.0, 8.0, 3.0);
    let mesh = box_room(size, 4);
    assert!((mesh.total_area_m2() - 2.0 * (80.0 + 30.0 + 24.0)).abs() < 1e-9);
    let index = MeshIndex::new(&mesh).unwrap();
    let mut rng = StdRng::seed_from_u64(3);
    for _ in 0..1000 {
        let o = Point3::new(rng.random_range(0.5..9.5), rng.random_range(0.5..7.5), rng.random_range(0.2..2.8));
        let d = random_point(&mut rng, 1.0).coords;
        let hit = index.cast_ray(&o, &d, 100.0).expect("a closed room always hits");
        // Normals point into the room, so from inside every hit is a front face.
        assert!(!hit.back_face, "{hit:?}");
        let p = hit.point;
        let on_wall = [p.x, p.y, p.z, size.x - p.x, size.y - p.y, size.z - p.z].iter().any(|c| c.abs() < 1e-9);
        assert!(on_wall, "{p}");
    }
}

/// Not a timed assertion: run with
/// `cargo test --release -p planloc-mesh -- --ignored --nocapture perf`.
#[test]
#[ignore]
fn perf_100k_rays_and_closest_points_on_10k_triangles() {
    let size = Vector3::new(10.0, 8.0, 3.0);
    let mesh = box_room(size, 29);
    let start = Instant::now();
    let index = MeshIndex::new(&mesh).unwrap();
    let build = start.elapsed();
    let mut rng = StdRng::seed_from_u64(5);
    let inside = |rng: &mut StdRng| {
        Point3::new(rng.random_range(0.0..size.x), rng.random_range(0.0..size.y), rng.random_range(0.0..size.z))
    };
    let rays: Vec<_> = (0..100_000).map(|_| (inside(&mut rng), random_point(&mut rng, 1.0).coords)).collect();
    let points: Vec<_> = (0..100_000).map(|_| inside(&mut rng) + random_point(&mut rng, 1.0).coords).collect();

    let start = Instant::now();
    let hits = rays.iter().filter(|(o, d)| index.cast_ray(o, d, 30.0).is_some()).count();
    let rays_s = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let sum: f64 = points.iter().map(|p| index.distance_m(p)).sum();
    let points_s = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let near = points.iter().filter(|p| index.closest_point_within(p, 0.2).is_some()).count();
    let within_s = start.elapsed().as_secs_f64();
    println!(
        "{} triangles, build {:.1} ms; 100k rays {:.1} ms ({:.2} us/ray, {hits} hits); \
         100k closest points {:.1} ms ({:.2} us/query, mean {:.3} m); \
         100k closest_point_within 0.2 m {:.1} ms ({near} near)",
        mesh.triangles.len(),
        build.as_secs_f64() * 1e3,
        rays_s * 1e3,
        rays_s * 10.0,
        points_s * 1e3,
        points_s * 10.0,
        sum / 1e5,
        within_s * 1e3,
    );
}
