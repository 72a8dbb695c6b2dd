//! Integration tests across planloc nodes, processes and foreign peers (Python), in `tests/`.
//!
//! This library holds the small helpers they share. Start reading at `tests/fleet.rs` (a cloud
//! and robots over real Zenoh sessions) and `tests/mission_length.rs` (localisation over whole
//! missions, tails and unnoticed losses).

use std::path::{Path, PathBuf};
use std::process::Command;

/// The Python scripts that play foreign peers (cbor2, rosbags, eclipse-zenoh).
pub fn python_script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("python").join(name)
}

/// Runs `python3 SCRIPT ARGS...` and returns its stdout; panics with its stderr and a hint on
/// failure (the packages come from `ops/test.sh`, which the README's test command runs).
pub fn run_python(script: &str, args: &[&str]) -> String {
    let output = Command::new("python3")
        .arg(python_script(script))
        .args(args)
        .output()
        .expect("python3 must be installed to run the cross-language tests");
    assert!(
        output.status.success(),
        "python3 {script} failed ({}):\n{}\n(install the test packages with ops/test.sh)",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8(output.stdout).expect("python printed UTF-8")
}

/// A small simulated building for tests: one drive of `frames` scans, 48x64 images, a 16x360
/// LiDAR, written to `out_dir`.
pub fn simulate_small(style: planloc_sim::Style, seed: u64, frames: usize, out_dir: &Path) -> planloc_sim::WorldInfo {
    let mut config = planloc_sim::SimConfig {
        style,
        seed,
        trajectories: 1,
        frames,
        image_height: 48,
        image_width: 64,
        realism: planloc_sim::Realism::Easy,
        ..planloc_sim::SimConfig::default()
    };
    config.lidar.steps_per_revolution = 360;
    planloc_sim::simulate(&config, out_dir, &|_, _| {}).expect("simulate a small building")
}

/// A bag's first ground-truth pose as `tracking.initial_pose` takes it (`[x_m, y_m, z_m,
/// yaw_deg]`): an operator placing the robot where its drive starts.
pub fn first_pose(bag: &Path) -> [f64; 4] {
    let poses: Vec<planloc_bag::messages::PoseStamped> = read_all(bag, "/ground_truth/pose");
    planloc_edge::localise::tracking::xyz_yaw_of(&poses[0].pose.to_isometry().expect("a rigid pose"))
}

/// Every message on a topic of a bag, decoded, in time order.
pub fn read_all<M: planloc_bag::RosMessage>(bag: &Path, topic: &str) -> Vec<M> {
    let reader = planloc_bag::BagReader::open(bag).expect("open bag");
    reader.read_topic::<M>(topic).expect("topic").map(|m| m.expect("decode").message).collect()
}
