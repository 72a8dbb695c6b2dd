//! The whole pseudolabel step for one simulated scan (16x1024 LiDAR) and three 480x640 cameras
//! in an office, at the ground-truth pose, beside its parts: SLIC of the three images, the
//! projection and z-buffer, and the point-to-plan distances.
//!
//! `cargo bench -p planloc-edge --bench pseudolabel`
//!
//! Before criterion's wall times it prints the CPU time (all threads) per call of the whole step
//! and of SLIC alone (`planloc_edge::mission::process_cpu_secs`): unlike wall time this barely
//! moves when other jobs share the cores, and half of it is what the step costs on two free
//! cores at best.

use criterion::{Criterion, criterion_group, criterion_main};
use planloc_config::{PseudolabelConfig, SensorTopics};
use planloc_edge::floorplan::Floorplan;
use planloc_edge::localise::projection::LidarToCamera;
use planloc_edge::mission::process_cpu_secs;
use planloc_edge::pseudolabel::{
    LidarResolution, label_points_by_distance, project_points, pseudolabel_frame, rgb_images, slic_params,
};
use planloc_edge::sensors::{BagSensors, SensorFrame};
use planloc_edge::slic::slic;
use std::hint::black_box;

fn bench_pseudolabel(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("temp dir");
    let sim = planloc_sim::SimConfig {
        style: planloc_sim::Style::Office,
        seed: 7,
        trajectories: 1,
        frames: 2,
        realism: planloc_sim::Realism::Easy,
        ..planloc_sim::SimConfig::default()
    };
    planloc_sim::simulate(&sim, dir.path(), &|_, _| {}).expect("simulate");
    let plan = Floorplan::load(&dir.path().join("floorplan.ply")).expect("plan");
    let sensors = BagSensors::open(&dir.path().join("drive-0"), &SensorTopics::default()).expect("bag");
    let frame: SensorFrame = sensors.frames().next().expect("a frame").expect("readable");
    let map_from_lidar = frame.gt_map_from_lidar.expect("ground truth");
    let images = rgb_images(&frame.images);
    assert!(images.iter().all(|i| i.is_some_and(|i| (i.width, i.height) == (640, 480))));
    let cameras = sensors.cameras();
    let config = PseudolabelConfig::default();
    let resolution = LidarResolution::estimate(&frame.points_lidar).expect("resolution");
    let points = &frame.points_lidar;
    eprintln!("{} points, {resolution:?}", points.len());

    let params = slic_params(&config);
    let step = || {
        pseudolabel_frame(&plan.index, cameras, black_box(&images), points, &map_from_lidar, &resolution, &config)
            .expect("pseudolabels")
    };
    let slic_all = || {
        for i in images.iter().flatten() {
            black_box(slic(i.rgb, i.width as usize, i.height as usize, &params).expect("slic"));
        }
    };
    if let (Some(step_cpu_ms), Some(slic_cpu_ms)) =
        (cpu_ms_per_call(30, || drop(step())), cpu_ms_per_call(30, slic_all))
    {
        eprintln!("CPU time per call: whole step {step_cpu_ms:.1} ms, SLIC of the 3 images {slic_cpu_ms:.1} ms");
    }
    // The same for SLIC of the real frames `--bench slic` times (its wall time on a quiet machine
    // is in BENCHMARKS.md), to scale CPU time to quiet wall time.
    let real = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../data/real-rgbd/color");
    let real: Vec<_> =
        (1..=5).filter_map(|i| image::open(real.join(format!("{i}.png"))).ok()).map(|i| i.to_rgb8()).collect();
    if let Some(real_cpu_ms) = cpu_ms_per_call(10, || {
        for frame in &real {
            let (w, h) = (frame.width() as usize, frame.height() as usize);
            black_box(slic(frame.as_raw(), w, h, &params).expect("slic"));
        }
    }) && !real.is_empty()
    {
        eprintln!("CPU time per call: SLIC of one real 480x640 frame {:.1} ms", real_cpu_ms / real.len() as f64);
    }

    let mut group = c.benchmark_group("pseudolabel");
    group.sample_size(20);
    group.bench_function("3_cameras_480x640", |b| b.iter(step));
    group.bench_function("slic_3_cameras_one_after_another", |b| b.iter(slic_all));
    group.bench_function("project_zbuffer_3_cameras", |b| {
        b.iter(|| {
            for (calibration, i) in cameras.iter().zip(images.iter().flatten()) {
                let projector = LidarToCamera::for_image(calibration, i.width, i.height);
                black_box(project_points(points, &projector, &resolution));
            }
        })
    });
    let points_map: Vec<_> = points.iter().map(|p| map_from_lidar * p).collect();
    group.bench_function("distance_labels_whole_scan", |b| {
        b.iter(|| label_points_by_distance(black_box(&points_map), &plan.index, config.distance_threshold_m))
    });
    group.finish();
}

/// CPU time of this process (user + system, all threads) per call of `f`, milliseconds; `None`
/// where the process's CPU time cannot be read.
fn cpu_ms_per_call(calls: usize, mut f: impl FnMut()) -> Option<f64> {
    f();
    let before = process_cpu_secs()?;
    for _ in 0..calls {
        f();
    }
    Some((process_cpu_secs()? - before) * 1e3 / calls as f64)
}

criterion_group!(benches, bench_pseudolabel);
criterion_main!(benches);
