//! A robot that cannot keep up with its LiDAR: in real time it works on the newest scan, drops
//! the ones it had no time for, and says how many.

use planloc_config::EdgeConfig;
use planloc_edge::floorplan::Floorplan;
use planloc_edge::mission::{LabelledCamera, MissionHooks, MissionReport, Pace, ScanDone, run_mission};
use planloc_edge::sensors::BagSensors;
use planloc_edge::update::Installed;
use std::path::Path;
use std::time::Duration;

/// A robot whose every scan takes at least `busy` after its pose (publishing, say), and that
/// keeps every label it is given.
struct BusyRobot {
    busy: Duration,
    labelled: usize,
}

impl MissionHooks for BusyRobot {
    fn model(&self) -> Option<Installed> {
        None
    }
    fn labelled(&mut self, _camera: LabelledCamera<'_>) -> bool {
        self.labelled += 1;
        true
    }
    fn after_scan(&mut self, _scan: &ScanDone<'_>) {
        std::thread::sleep(self.busy);
    }
}

fn mission(dir: &Path, pace: Pace, busy: Duration) -> (MissionReport, usize) {
    let plan = Floorplan::load(&dir.join("floorplan.ply")).unwrap();
    let bag = dir.join("drive-0");
    let mut config = EdgeConfig::default();
    config.tracking.initial_pose = Some(planloc_tests::first_pose(&bag));
    config.pseudolabel.every_nth_frame = 1;
    let sensors = BagSensors::open(&bag, &config.sensors).unwrap();
    let mut robot = BusyRobot { busy, labelled: 0 };
    let report = run_mission(&plan, &sensors, &config, pace, &mut robot).unwrap();
    eprintln!(
        "{pace:?}: {} scans, {} dropped, {} not labelled, {} labels, step {:?}, {:?} cores, {:?}",
        report.scans,
        report.scans_dropped,
        report.scans_not_labelled,
        robot.labelled,
        report.step,
        report.cpu_cores_busy,
        report.tracking.xy_error_mm
    );
    (report, robot.labelled)
}

#[test]
fn a_robot_slower_than_its_lidar_drops_whole_scans_counts_them_and_keeps_tracking() {
    let dir = tempfile::tempdir().unwrap();
    let scans = 60; // 12 s at 5 Hz
    planloc_tests::simulate_small(planloc_sim::Style::Office, 41, scans, dir.path());

    // Offline, every scan is localised and none is dropped.
    let (fastest, _) = mission(dir.path(), Pace::Fastest, Duration::ZERO);
    assert_eq!((fastest.scans, fastest.scans_dropped, fastest.scans_not_labelled), (scans, 0, 0));
    assert!(fastest.step.latency_ms.is_some() && fastest.step.localise_ms.is_some() && fastest.step.label_ms.is_some());

    // In real time a robot busy for 300 ms a scan, against a scan every 200 ms, can
    // take at most one scan in 300 ms: over the 12 s of the drive at most 41 of the 60. The rest
    // are dropped, and every scan is one or the other.
    let (recorded, labelled) = mission(dir.path(), Pace::Realtime, Duration::from_millis(300));
    assert_eq!(recorded.scans + recorded.scans_dropped as usize + recorded.skipped, scans, "{recorded:?}");
    assert!(recorded.scans_dropped >= 15, "dropped only {} of {scans}", recorded.scans_dropped);
    assert!(recorded.scans >= 2);
    // The labels come from their own thread, after the pose, and still reach the robot.
    assert!(labelled > 0, "no labels");
    // Two periods between scans: the motion is predicted over both, and the drive is tracked.
    let tracking = &recorded.tracking;
    assert_eq!(tracking.unnoticed_losses, Some(0), "{tracking:?}");
    let error = tracking.xy_error_mm.expect("ground truth");
    assert!(error.p95 < 50.0, "x-y error p95 {:.1} mm with dropped scans", error.p95);
}
