//! The robot's whole step at full size, beside its parts: a 16x1024 LiDAR and three 480x640
//! cameras in an office, the network at four input sizes. Each iteration runs the mission
//! pipeline (`planloc_edge::mission::run_mission`, as `planloc edge` does) over a 12-scan drive
//! from its true first pose, pseudolabelling every third scan on the labeller's thread.
//!
//! `cargo bench -p planloc-edge --bench step`
//!
//! Before criterion's wall time per drive it prints, per input size, one drive's own report:
//! the latency from each scan's arrival to its pose and the parts (segmentation, ICP, labels),
//! median / p95 / max in ms. The weights are untrained: a network's time does not depend on
//! what it has learnt.

use criterion::{Criterion, criterion_group, criterion_main};
use planloc_config::EdgeConfig;
use planloc_edge::floorplan::Floorplan;
use planloc_edge::localise::Stats;
use planloc_edge::localise::tracking::xyz_yaw_of;
use planloc_edge::mission::{FixedModel, Pace, run_mission};
use planloc_edge::segmenter::ModelSegmenter;
use planloc_edge::sensors::BagSensors;
use planloc_edge::update::Installed;
use planloc_model::{FastScnnConfig, cpu_device};
use std::sync::Arc;
use std::time::Duration;

const SCANS: usize = 12;

fn bench_step(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("temp dir");
    let sim = planloc_sim::SimConfig {
        style: planloc_sim::Style::Office,
        seed: 7,
        trajectories: 1,
        frames: SCANS,
        // Easy walls, so that the drive is tracked at every size: an untrained network's masks
        // lose the robot among a paper-realism office's clutter, and then the bench would time
        // searches (issue 14's), not the step.
        realism: planloc_sim::Realism::Easy,
        ..planloc_sim::SimConfig::default()
    };
    let world = planloc_sim::simulate(&sim, dir.path(), &|_, _| {}).expect("simulate");
    let plan = Floorplan::load(&dir.path().join("floorplan.ply")).expect("plan");
    let bag = dir.path().join(&world.trajectories[0].bag);
    let mut config = EdgeConfig::default();
    let sensors = BagSensors::open(&bag, &config.sensors).expect("bag");
    let first = sensors.frames().next().expect("a scan").expect("readable").gt_map_from_lidar.expect("truth");
    config.tracking.initial_pose = Some(xyz_yaw_of(&first));

    let mut group = c.benchmark_group("edge_step");
    group.sample_size(10).measurement_time(Duration::from_secs(20));
    for (height, width) in [(480, 640), (384, 512), (288, 384), (192, 256)] {
        let network = FastScnnConfig::new().with_input_height(height).with_input_width(width).init(&cpu_device());
        let segmenter = Arc::new(ModelSegmenter::new(network, height, width));
        let model = || FixedModel(Some(Installed { version: None, segmenter: Arc::clone(&segmenter) }));
        let report = run_mission(&plan, &sensors, &config, Pace::Fastest, &mut model()).expect("mission");
        let show =
            |s: Option<Stats>| s.map_or("-".into(), |s| format!("{:.0} / {:.0} / {:.0}", s.median, s.p95, s.max));
        println!(
            "network {height}x{width}, {} scans ({} unnoticed losses, {} searches): latency {} ms; segment {}, localise {}, label {} (labeller thread); {:.2} cores busy",
            report.scans,
            report.tracking.unnoticed_losses.unwrap_or(0),
            report.tracking.relocalisations.len(),
            show(report.step.latency_ms),
            show(report.step.segment_ms),
            show(report.step.localise_ms),
            show(report.step.label_ms),
            report.cpu_cores_busy.unwrap_or(f64::NAN)
        );
        group.bench_function(format!("drive_of_{SCANS}_scans_network_{height}x{width}"), |b| {
            b.iter(|| run_mission(&plan, &sensors, &config, Pace::Fastest, &mut model()).expect("mission"))
        });
    }
    group.finish();
}

criterion_group!(benches, bench_step);
criterion_main!(benches);
