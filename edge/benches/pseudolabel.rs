//! The whole pseudolabel step for one simulated scan (16x1024 LiDAR) and three 480x640 cameras
//! in an office, at the ground-truth pose, beside its parts: SLIC of the three images, the
//! projection and z-buffer, and the point-to-plan distances.
//!
//! `cargo bench -p planloc-edge --bench pseudolabel`

use criterion::{Criterion, criterion_group, criterion_main};
use planloc_config::{PseudolabelConfig, SensorTopics};
use planloc_edge::floorplan::Floorplan;
use planloc_edge::projection::LidarToCamera;
use planloc_edge::pseudolabel::{
    LidarResolution, RgbImage, label_points_by_distance, project_points, pseudolabel_frame, slic_params,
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
        ..planloc_sim::SimConfig::default()
    };
    planloc_sim::simulate(&sim, dir.path(), &|_, _| {}).expect("simulate");
    let plan = Floorplan::load(&dir.path().join("floorplan.ply")).expect("plan");
    let sensors = BagSensors::open(&dir.path().join("drive-0"), &SensorTopics::default()).expect("bag");
    let frame: SensorFrame = sensors.frames().next().expect("a frame").expect("readable");
    let map_from_lidar = frame.gt_map_from_lidar.expect("ground truth");
    let images: Vec<Option<RgbImage>> = frame
        .images
        .iter()
        .map(|i| i.as_ref().map(|i| RgbImage { rgb: &i.rgb, width: i.width, height: i.height }))
        .collect();
    assert!(images.iter().all(|i| i.is_some_and(|i| (i.width, i.height) == (640, 480))));
    let cameras = sensors.cameras();
    let config = PseudolabelConfig::default();
    let resolution = LidarResolution::estimate(&frame.points_lidar).expect("resolution");
    let points = &frame.points_lidar;
    eprintln!("{} points, {resolution:?}", points.len());

    let mut group = c.benchmark_group("pseudolabel");
    group.sample_size(20);
    group.bench_function("3_cameras_480x640", |b| {
        b.iter(|| {
            pseudolabel_frame(&plan.index, cameras, black_box(&images), points, &map_from_lidar, &resolution, &config)
                .expect("pseudolabels")
        })
    });
    let params = slic_params(&config);
    group.bench_function("slic_3_cameras_one_after_another", |b| {
        b.iter(|| {
            for i in images.iter().flatten() {
                black_box(slic(i.rgb, i.width as usize, i.height as usize, &params).expect("slic"));
            }
        })
    });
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

criterion_group!(benches, bench_pseudolabel);
criterion_main!(benches);
