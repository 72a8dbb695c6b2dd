//! Point-to-plane ICP of one simulated 16x1024 scan (about 16k points) against an office plan,
//! from a start 0.2 m and 3 degrees off. `ops/bench/icp_open3d.py` runs Open3D's point-to-plane
//! ICP on the same scan and plan (written to `PLANLOC_ICP_CASE`, default
//! `target/icp-case/`).
//!
//! The plan is indexed as `Floorplan::load` does it (BVH and closest-point grid, built once per
//! building, timed apart); `register_bvh_only` is the same registration without the grid.
//!
//! `cargo bench -p planloc-edge --bench icp`, then `python3 ops/bench/icp_open3d.py DIR`.

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use planloc_config::IcpConfig;
use planloc_edge::floorplan::{PLAN_GRID_CELL_M, PLAN_GRID_REACH_M};
use planloc_edge::localise::icp::{estimate_normals, prepare_scan, register, subsample_by_density};
use planloc_mesh::MeshIndex;
use rand::SeedableRng;
use std::hint::black_box;
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

fn case() -> (MeshIndex, Vec<Point3<f64>>, Isometry3<f64>, Isometry3<f64>) {
    let building =
        planloc_sim::building::generate(planloc_sim::Style::Office, rand_chacha::ChaCha8Rng::seed_from_u64(2));
    let plan = MeshIndex::new(&building.plan_mesh()).expect("plan");
    let truth =
        Isometry3::from_parts(Translation3::new(6.0, 7.0, 1.0), UnitQuaternion::from_euler_angles(0.01, -0.02, 0.4));
    let mut points = Vec::new();
    let mut noise = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    for ring in 0..16 {
        let elevation = (-15.0 + 2.0 * ring as f64).to_radians();
        for step in 0..1024 {
            let azimuth = std::f64::consts::TAU * step as f64 / 1024.0;
            let d = Vector3::new(elevation.cos() * azimuth.cos(), elevation.cos() * azimuth.sin(), elevation.sin());
            if let Some(hit) = plan.cast_ray(&Point3::from(truth.translation.vector), &(truth.rotation * d), 100.0) {
                let gaussian: f64 = rand_distr::Distribution::sample(&rand_distr::StandardNormal, &mut noise);
                let range = hit.distance_m + 0.01 * gaussian;
                points.push(Point3::from(d * range));
            }
        }
    }
    let start =
        Translation3::new(0.15, -0.1, 0.02) * truth * UnitQuaternion::from_euler_angles(0.0, 0.0, 3f64.to_radians());
    (plan, points, truth, start)
}

/// Writes the case for the Open3D peer: plan.ply (mesh), scan.xyz (LiDAR frame) and poses.json.
fn write_case(plan: &MeshIndex, points: &[Point3<f64>], truth: &Isometry3<f64>, start: &Isometry3<f64>) {
    let dir = std::env::var_os("PLANLOC_ICP_CASE")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/icp-case"));
    std::fs::create_dir_all(&dir).expect("case dir");
    planloc_mesh::write_ply_binary(plan.mesh(), &dir.join("plan.ply")).expect("plan.ply");
    let mut xyz = std::io::BufWriter::new(std::fs::File::create(dir.join("scan.xyz")).expect("scan.xyz"));
    for p in points {
        writeln!(xyz, "{} {} {}", p.x, p.y, p.z).expect("write");
    }
    let matrix = |m: &Isometry3<f64>| {
        let h = m.to_homogeneous();
        (0..4).map(|r| (0..4).map(|c| h[(r, c)]).collect::<Vec<f64>>()).collect::<Vec<_>>()
    };
    let json = format!("{{\"truth\": {:?}, \"start\": {:?}}}", matrix(truth), matrix(start));
    std::fs::write(dir.join("poses.json"), json).expect("poses.json");
    eprintln!("ICP case written to {}", dir.display());
}

/// Median wall time of `runs` calls of `f`.
fn median_time(runs: usize, mut f: impl FnMut()) -> Duration {
    let mut times: Vec<Duration> = (0..runs)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed()
        })
        .collect();
    times.sort();
    times[runs / 2]
}

fn bench_icp(c: &mut Criterion) {
    let (bvh_only, points, truth, start) = case();
    write_case(&bvh_only, &points, &truth, &start);
    let build = Instant::now();
    let plan = MeshIndex::new(bvh_only.mesh()).expect("plan");
    let bvh_ms = build.elapsed().as_secs_f64() * 1e3;
    let build = Instant::now();
    let plan = plan.with_closest_point_grid(PLAN_GRID_CELL_M, PLAN_GRID_REACH_M);
    let grid_ms = build.elapsed().as_secs_f64() * 1e3;
    eprintln!("plan index: BVH {bvh_ms:.1} ms, closest-point grid {grid_ms:.1} ms more: {plan:?}");
    let config = IcpConfig::default();
    let scan = prepare_scan(&points, &config);
    for (name, index) in [("grid", &plan), ("BVH only", &bvh_only)] {
        let result = register(index, &scan, &start, &config);
        let error = truth.inverse() * result.map_from_lidar;
        eprintln!(
            "{name}: {} points ({} after subsampling): {} iterations, {} associations, rms {:.2} mm, \
             error {:.2} mm / {:.4} deg, failure {:?}",
            points.len(),
            scan.points_lidar.len(),
            result.iterations,
            result.associations,
            result.rms_residual_m * 1e3,
            error.translation.vector.norm() * 1e3,
            error.rotation.angle().to_degrees(),
            result.failure
        );
    }
    // The parts of prepare_scan, for the breakdown (median of 21).
    let subsampled = subsample_by_density(&points, config.max_density_points_per_m3);
    let subsample =
        median_time(21, || drop(black_box(subsample_by_density(&points, config.max_density_points_per_m3))));
    let normals = median_time(21, || drop(black_box(estimate_normals(&subsampled, config.normal_neighbours))));
    let one_thread = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
    let normals_one = one_thread
        .install(|| median_time(21, || drop(black_box(estimate_normals(&subsampled, config.normal_neighbours)))));
    eprintln!(
        "subsampling {:.2} ms, normals {:.2} ms ({:.2} ms on one thread)",
        subsample.as_secs_f64() * 1e3,
        normals.as_secs_f64() * 1e3,
        normals_one.as_secs_f64() * 1e3
    );
    let tree_build = median_time(21, || drop(black_box(planloc_edge::localise::kdtree::KdTree::new(&subsampled))));
    let tree = planloc_edge::localise::kdtree::KdTree::new(&subsampled);
    let mut found = Vec::new();
    let knn = median_time(21, || {
        for p in &subsampled {
            tree.nearest(p, config.normal_neighbours, &mut found);
            black_box(&found);
        }
    });
    let knn40 = median_time(5, || {
        for p in &subsampled {
            tree.nearest(p, 4 * config.normal_neighbours, &mut found);
            black_box(&found);
        }
    });
    eprintln!(
        "k-d tree build {:.2} ms, 10-NN of every point {:.2} ms, 40-NN {:.2} ms (one thread)",
        tree_build.as_secs_f64() * 1e3,
        knn.as_secs_f64() * 1e3,
        knn40.as_secs_f64() * 1e3
    );
    // As normal estimation asks: each query in scan order started from the last answer.
    let chained = |k: usize, runs: usize| {
        let mut found = Vec::new();
        median_time(runs, || {
            let mut chain = planloc_edge::localise::kdtree::ChainedQueries::default();
            for p in &subsampled {
                chain.nearest(&tree, p, k, &mut found);
                black_box(&found);
            }
        })
    };
    let (chained10, chained40) = (chained(config.normal_neighbours, 21), chained(4 * config.normal_neighbours, 5));
    eprintln!(
        "chained in scan order: 10-NN of every point {:.2} ms, 40-NN {:.2} ms (one thread)",
        chained10.as_secs_f64() * 1e3,
        chained40.as_secs_f64() * 1e3
    );

    let mut group = c.benchmark_group("icp_16x1024");
    group.sample_size(20);
    group.bench_function("prepare_scan", |b| b.iter(|| prepare_scan(black_box(&points), &config)));
    group.bench_function("register", |b| b.iter(|| register(&plan, black_box(&scan), &start, &config)));
    group.bench_function("prepare_and_register", |b| {
        b.iter(|| register(&plan, &prepare_scan(black_box(&points), &config), &start, &config))
    });
    group.bench_function("register_bvh_only", |b| b.iter(|| register(&bvh_only, black_box(&scan), &start, &config)));
    group.finish();
}

criterion_group!(benches, bench_icp);
criterion_main!(benches);
