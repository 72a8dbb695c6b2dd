//! Pseudolabels on simulated recordings: how well labels made from the localised scan and the
//! floorplan agree with the ground truth, and how much of the LiDAR's view they cover.

use planloc_config::{PseudolabelConfig, SensorTopics};
use planloc_edge::floorplan::Floorplan;
use planloc_edge::pseudolabel::run::{PoseSource, PseudolabelReport, PseudolabelRun, PseudolabelSummary};
use planloc_edge::sensors::BagSensors;
use planloc_sim::{SimConfig, Style};
use std::path::Path;

/// A recording at test size: the real 16x1024 LiDAR, 120x160 images, 30 scans.
fn record(style: Style, seed: u64, dir: &Path) {
    let config = SimConfig {
        style,
        seed,
        trajectories: 1,
        frames: 30,
        image_height: 120,
        image_width: 160,
        realism: planloc_sim::Realism::Easy,
        ..SimConfig::default()
    };
    planloc_sim::simulate(&config, dir, &|_, _| {}).expect("simulate");
}

/// Pseudolabels of every 3rd scan at the ground-truth poses.
fn pseudolabel(dir: &Path, config: &PseudolabelConfig) -> PseudolabelReport {
    let plan = Floorplan::load(&dir.join("floorplan.ply")).unwrap();
    let sensors = BagSensors::open(&dir.join("drive-0"), &SensorTopics::default()).unwrap();
    let mut summary = PseudolabelSummary::default();
    for frame in PseudolabelRun::new(&plan.index, &sensors, &PoseSource::GroundTruth, config) {
        summary.add(&frame.unwrap());
    }
    let report = summary.report();
    eprintln!("{}: {}", dir.display(), serde_json::to_string(&report).unwrap());
    report
}

#[test]
fn with_ground_truth_poses_pseudolabels_agree_with_the_truth_and_cover_the_lidar_view() {
    // The paper measured 0.684 mIoU in its garage and 0.495 on its construction site.
    for (style, seed, min_miou) in [(Style::Garage, 51, 0.75), (Style::Office, 52, 0.6), (Style::Construction, 53, 0.6)]
    {
        let dir = tempfile::tempdir().unwrap();
        record(style, seed, dir.path());
        let report = pseudolabel(dir.path(), &PseudolabelConfig::default());
        assert_eq!((report.frames, report.images, report.gt_images), (10, 30, 30), "{style}");
        let miou = report.pseudolabel_miou.unwrap();
        let coverage = report.coverage.unwrap();
        assert!(miou >= min_miou, "{style}: pseudolabel mIoU {miou:.3} over labelled pixels");
        assert!(coverage >= 0.4, "{style}: {coverage:.3} of the field of view labelled");
    }
}

#[test]
fn pseudolabels_in_a_paper_world_are_worse_than_in_an_easy_one_and_better_than_chance() {
    let miou = |realism| {
        let dir = tempfile::tempdir().unwrap();
        let config = SimConfig {
            style: Style::Office,
            seed: 11,
            trajectories: 1,
            frames: 30,
            image_height: 96,
            image_width: 128,
            realism,
            ..SimConfig::default()
        };
        planloc_sim::simulate(&config, dir.path(), &|_, _| {}).expect("simulate");
        pseudolabel(dir.path(), &PseudolabelConfig::default()).pseudolabel_miou.unwrap()
    };
    let (easy, paper) = (miou(planloc_sim::Realism::Easy), miou(planloc_sim::Realism::Paper));
    // Two classes: labels at random score about a third.
    assert!(paper < easy - 0.1, "paper {paper:.3}, easy {easy:.3}");
    assert!(paper > 0.4, "paper {paper:.3}");
}
