//! Live input from a robot that runs ROS 2 with rmw_zenoh, played by a foreign peer:
//! tests/python/ros2_zenoh_peer.py (eclipse-zenoh as the robot's router, CDR serialised by
//! Python's rosbags) publishes a sim drive under rmw_zenoh's keys at the recorded 5 Hz, with
//! /tf_static only in a publication cache (transient local, fetched late), and decodes with
//! rosbags what `planloc edge --live` publishes back on the Jazzy type hashes a real ROS 2
//! subscriber would use.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const PLANLOC: &str = env!("CARGO_BIN_EXE_planloc");

fn run(args: &[&str]) -> std::process::Output {
    let out = Command::new(PLANLOC).args(args).output().expect("run planloc");
    assert!(out.status.success(), "planloc {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    out
}

/// An office drive of `frames` scans (48x64 images, a 16x360 LiDAR) in an easy world (the
/// error bounds below were set there): (floorplan, bag).
fn sim_office(dir: &Path, frames: usize) -> (PathBuf, PathBuf) {
    let out = dir.join("office");
    let frames = frames.to_string();
    run(&[
        "sim",
        "--realism",
        "easy",
        "--style",
        "office",
        "--seed",
        "5",
        "--frames",
        &frames,
        "--image-size",
        "48x64",
        "--lidar",
        "16x360",
        "--out",
        out.to_str().unwrap(),
    ]);
    (out.join("floorplan.ply"), out.join("drive-0"))
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// Kills the process if the test ends early (a panic), so no peer outlives it.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn wait_with_deadline(child: &mut Child, limit: Duration, what: &str) -> std::process::ExitStatus {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        assert!(Instant::now() < deadline, "{what} did not end within {limit:?}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn peer_lines(path: &Path) -> Vec<Value> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    text.lines().filter(|l| !l.trim().is_empty()).map(|l| serde_json::from_str(l).unwrap()).collect()
}

/// Plays `bag` through the peer to `planloc edge --live` with the robot config `extra` adds
/// to; returns the peer's lines and planloc's report.
fn play_live(
    dir: &Path,
    floorplan: &Path,
    bag: &Path,
    extra_config: &str,
    peer_args: &[&str],
    planloc_args: &[&str],
) -> (Vec<Value>, Value, String) {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let config = dir.join("robot.toml");
    std::fs::write(
        &config,
        format!(
            "[robot]\nid = \"rover-1\"\ndata_dir = {:?}\nfloorplan = {:?}\n{extra_config}",
            dir.join("data"),
            floorplan
        ),
    )
    .unwrap();
    let out = dir.join("peer.jsonl");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/python/ros2_zenoh_peer.py");
    let mut args = vec![
        script.to_str().unwrap().to_string(),
        "--bag".into(),
        bag.to_str().unwrap().into(),
        "--listen".into(),
        endpoint.clone(),
        "--wait-subscriber".into(),
        "/lidar/points".into(),
        "--wait-timeout".into(),
        "120".into(),
        // The peer listens on until planloc is done (then it is stopped): planloc may be far
        // behind the robot when the drive ends, on a loaded machine.
        "--linger".into(),
        "600".into(),
        // Every message delivered, however far planloc falls behind (a search takes seconds):
        // the comparisons are scan by scan. (rmw_zenoh drops for keep-last topics instead.)
        "--congestion".into(),
        "block".into(),
        "--out".into(),
        out.to_str().unwrap().into(),
    ];
    args.extend(peer_args.iter().map(|a| a.to_string()));
    let mut peer = Killed(
        Command::new("python3")
            .args(&args)
            .stderr(Stdio::piped())
            .spawn()
            .expect("python3 (with the packages of ops/test.sh) runs the peer"),
    );
    // The robot's router must listen before planloc connects.
    let deadline = Instant::now() + Duration::from_secs(60);
    while !peer_lines(&out).iter().any(|l| l["kind"] == "ready") {
        assert!(Instant::now() < deadline, "the peer did not start");
        assert!(peer.0.try_wait().unwrap().is_none(), "the peer exited early");
        std::thread::sleep(Duration::from_millis(100));
    }
    let report = dir.join("report.json");
    let mut planloc = Killed(
        Command::new(PLANLOC)
            .args(["edge", "--config", config.to_str().unwrap(), "--live", "--ros-connect", &endpoint])
            .args(["--idle-secs", "4", "--flush-secs", "0", "--report", report.to_str().unwrap()])
            .args(planloc_args)
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let status = wait_with_deadline(&mut planloc.0, Duration::from_secs(300), "planloc edge --live");
    let mut stderr = String::new();
    std::io::Read::read_to_string(planloc.0.stderr.as_mut().unwrap(), &mut stderr).unwrap();
    assert!(status.success(), "planloc edge --live: {status}\n{stderr}");
    // planloc published its last pose before it exited; give it a moment to arrive.
    std::thread::sleep(Duration::from_secs(1));
    assert!(peer.0.try_wait().unwrap().is_none(), "the peer ended early");
    let lines = peer_lines(&out);
    assert!(lines.iter().any(|l| l["kind"] == "played"), "the peer played the whole drive");
    drop(peer);
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    (lines, report, stderr)
}

fn of_kind<'a>(lines: &'a [Value], kind: &str) -> Vec<&'a Value> {
    lines.iter().filter(|l| l["kind"] == kind).collect()
}

fn floats(value: &Value) -> Vec<f64> {
    value.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect()
}

/// `planloc localise` on the bag: stamp -> (x, y, z, qx, qy, qz, qw, state).
fn bag_poses(dir: &Path, floorplan: &Path, bag: &Path) -> std::collections::BTreeMap<u64, (Vec<f64>, String)> {
    let csv = dir.join("bag-poses.csv");
    run(&[
        "localise",
        "--floorplan",
        floorplan.to_str().unwrap(),
        "--bag",
        bag.to_str().unwrap(),
        "--segmentation",
        "none",
        "--poses",
        csv.to_str().unwrap(),
    ]);
    let text = std::fs::read_to_string(&csv).unwrap();
    text.lines()
        .skip(1)
        .map(|line| {
            let cells: Vec<&str> = line.split(',').collect();
            let values = cells[2..9].iter().map(|c| c.parse::<f64>().unwrap()).collect();
            (cells[1].parse().unwrap(), (values, cells[9].to_string()))
        })
        .collect()
}

#[test]
fn a_live_robot_is_localised_as_its_bag_is_and_ros_tools_read_the_results() {
    let dir = tempfile::tempdir().unwrap();
    let scans = 100;
    let (floorplan, bag) = sim_office(dir.path(), scans);
    let expected = bag_poses(dir.path(), &floorplan, &bag);
    let (lines, report, _) = play_live(dir.path(), &floorplan, &bag, "", &[], &[]);

    let published = of_kind(&lines, "scan_published");
    assert_eq!(published.len(), scans);
    let poses = of_kind(&lines, "pose");
    assert_eq!(poses.len(), scans, "one /planloc/pose per scan");
    assert!(of_kind(&lines, "error").is_empty(), "undecodable messages: {:?}", of_kind(&lines, "error"));
    let mission = &report["missions"][0];
    assert_eq!(mission["live"], true);
    assert_eq!(mission["scans"], scans);

    // The same poses as the bag gives, scan by scan (frames are matched alike, live or not).
    let mut worst_mm: f64 = 0.0;
    for pose in &poses {
        assert_eq!(pose["attachment_ok"], true, "rmw_zenoh's 33-byte attachment on every message");
        assert_eq!(pose["frame_id"], "map");
        let stamp = pose["stamp_ns"].as_u64().unwrap();
        let (want, _) = &expected[&stamp];
        let position = floats(&pose["position"]);
        let off = ((position[0] - want[0]).powi(2) + (position[1] - want[1]).powi(2) + (position[2] - want[2]).powi(2))
            .sqrt();
        worst_mm = worst_mm.max(off * 1e3);
        let q = floats(&pose["orientation"]);
        let dot: f64 = q.iter().zip(&want[3..7]).map(|(a, b)| a * b).sum();
        assert!(dot.abs() > 1.0 - 1e-9, "orientation at {stamp}: {q:?} vs {:?}", &want[3..7]);
        // A covariance ROS tools accept: symmetric, positive on the diagonal.
        let c = floats(&pose["covariance"]);
        for i in 0..6 {
            assert!(c[i * 6 + i] > 0.0, "covariance diagonal {i}: {c:?}");
            for j in 0..6 {
                assert_eq!(c[i * 6 + j], c[j * 6 + i]);
            }
        }
    }
    assert!(worst_mm < 1.0, "live poses differ from the bag's by up to {worst_mm:.3} mm");

    // tf: map -> lidar (sim has no odometry), the pose itself, once a scan.
    let tf = of_kind(&lines, "tf");
    assert_eq!(tf.len(), scans);
    for t in &tf {
        assert_eq!((t["parent"].as_str(), t["child"].as_str()), (Some("map"), Some("lidar")));
        let (want, _) = &expected[&t["stamp_ns"].as_u64().unwrap()];
        let translation = floats(&t["translation"]);
        assert!((0..3).all(|i| (translation[i] - want[i]).abs() < 1e-6), "{translation:?} vs {want:?}");
    }

    // Diagnostics: OK exactly where the tracker says `tracking`, the state named.
    let diagnostics = of_kind(&lines, "diagnostics");
    assert_eq!(diagnostics.len(), scans);
    for d in &diagnostics {
        let status = &d["status"][0];
        assert_eq!(status["name"], "planloc: localisation");
        assert_eq!(status["hardware_id"], "rover-1");
        let (_, state) = &expected[&d["stamp_ns"].as_u64().unwrap()];
        assert_eq!(status["values"]["state"], state.as_str());
        assert_eq!(status["level"] == 0, state == "tracking", "{status}");
    }

    // Latency from a scan's publication to its pose (reported, not asserted: no timing tests).
    let sent: std::collections::HashMap<u64, i64> =
        published.iter().map(|p| (p["stamp_ns"].as_u64().unwrap(), p["wall_ns"].as_i64().unwrap())).collect();
    let mut latency_ms: Vec<f64> = poses
        .iter()
        .map(|p| (p["recv_wall_ns"].as_i64().unwrap() - sent[&p["stamp_ns"].as_u64().unwrap()]) as f64 / 1e6)
        .collect();
    latency_ms.sort_by(f64::total_cmp);
    eprintln!(
        "scan to /planloc/pose: p50 {:.1} ms, p95 {:.1} ms, max {:.1} ms",
        latency_ms[scans / 2],
        latency_ms[scans * 95 / 100],
        latency_ms[scans - 1]
    );
}

#[test]
fn an_operators_pose_finds_a_robot_that_may_not_search_the_plan() {
    let dir = tempfile::tempdir().unwrap();
    let scans = 60;
    let (floorplan, bag) = sim_office(dir.path(), scans);
    let truth: Vec<nalgebra::Isometry3<f64>> =
        planloc_edge::sensors::BagSensors::open(&bag, &planloc_config::SensorTopics::default())
            .unwrap()
            .frames()
            .map(|f| f.unwrap().gt_map_from_lidar.unwrap())
            .collect();
    // Started 8 m from where it is, not allowed to search the whole plan, with windows that do
    // not grow: the robot cannot find itself for 26 scans (it takes a lookalike place 4 to 8 m
    // off, until a loss and a search near it at scan 26 happen on the truth). The
    // operator's pose at scan 15 (the truth, as a click in rviz gives it, a few centimetres and
    // degrees off) must.
    let start = truth[0].translation.vector;
    let (_, _, yaw) = truth[0].rotation.euler_angles();
    let config = format!(
        "[tracking]\nglobal_search = false\nrecovery_growth_m_per_scan = 0.0\ninitial_pose = [{}, {}, {}, {}]\n",
        start.x + 8.0,
        start.y,
        start.z,
        yaw.to_degrees()
    );
    let (lines, report, _) = play_live(
        dir.path(),
        &floorplan,
        &bag,
        &config,
        &["--initialpose-at", "15", "--initialpose-offset", "0.05,0.03,2"],
        &[],
    );
    assert_eq!(report["missions"][0]["operator_poses"], 1);
    let index_of: std::collections::HashMap<u64, usize> = of_kind(&lines, "scan_published")
        .iter()
        .map(|p| (p["stamp_ns"].as_u64().unwrap(), p["index"].as_u64().unwrap() as usize))
        .collect();
    let mut errors_m = vec![f64::NAN; scans];
    for pose in of_kind(&lines, "pose") {
        let i = index_of[&pose["stamp_ns"].as_u64().unwrap()];
        let p = floats(&pose["position"]);
        errors_m[i] = ((p[0] - truth[i].translation.x).powi(2) + (p[1] - truth[i].translation.y).powi(2)).sqrt();
    }
    eprintln!("x-y error by scan, m: {errors_m:.2?}");
    // The pose is stamped with scan 15's stamp: it is taken at that scan however far behind the
    // robot planloc is, or at the next one if it comes just after planloc took scan 15.
    let before = &errors_m[..15];
    assert!(before.iter().all(|e| *e > 1.0), "lost until the operator's pose: {before:?}");
    // Found: within 0.1 m, as a global start must be, and from then on tracked as well as from
    // the true start (this office is tracked to 0.2 m at worst without segmentation, scans 22
    // to 25): never again off by the 0.3 m of a loss.
    let found = &errors_m[16..18];
    assert!(found.iter().all(|e| *e < 0.1), "found: {found:?}");
    let after = &errors_m[18..];
    assert!(after.iter().all(|e| *e < 0.3), "tracked from it on: {after:?}");
}

#[test]
fn a_model_on_a_live_robot_publishes_each_cameras_labels_and_the_viewer_bag_shows_them() {
    let dir = tempfile::tempdir().unwrap();
    let scans = 6;
    let (floorplan, bag) = sim_office(dir.path(), scans);
    // An untrained network stands in for a trained one: the topics, not its accuracy.
    let weights = dir.path().join("w.plnw");
    let config = planloc_model::FastScnnConfig::new().with_input_height(64).with_input_width(96);
    planloc_model::save(&config.init(&planloc_model::cpu_device()), &weights).unwrap();
    let extra = format!("[segmentation]\ninput_height = 64\ninput_width = 96\ninitial_model = {weights:?}\n");
    let viewer = dir.path().join("viewer");
    let (lines, _, _) = play_live(dir.path(), &floorplan, &bag, &extra, &[], &["--out-bag", viewer.to_str().unwrap()]);
    let labels = of_kind(&lines, "labels");
    assert_eq!(labels.len(), scans * 3, "three cameras a scan");
    for camera in ["cam0", "cam1", "cam2"] {
        let topic = format!("/planloc/{camera}/labels");
        let of_camera: Vec<_> = labels.iter().filter(|l| l["topic"] == topic.as_str()).collect();
        assert_eq!(of_camera.len(), scans, "{topic}");
        for l in of_camera {
            assert_eq!((l["width"].as_u64(), l["height"].as_u64()), (Some(64), Some(48)));
            assert_eq!(l["encoding"], "mono8");
            assert_eq!(l["frame_id"], camera);
            assert_eq!(l["attachment_ok"], true);
            let values = l["values"].as_object().unwrap();
            assert!(values.keys().all(|v| v == "0" || v == "255"), "0/255 only: {values:?}");
            assert_eq!(values.values().map(|n| n.as_u64().unwrap()).sum::<u64>(), 64 * 48);
        }
    }
    // The edge node's viewer bag: what `planloc localise --out-bag` writes, scan by scan.
    let reader = planloc_bag::BagReader::open(&viewer.join("live")).unwrap();
    let count = |topic: &str| reader.topics().iter().find(|t| t.name == topic).map_or(0, |t| t.message_count);
    assert_eq!(count("/planloc/floorplan"), 1);
    for topic in ["/tf", "/planloc/pose", "/planloc/scan", "/planloc/cam0/labels", "/planloc/cam2/labels"] {
        assert_eq!(count(topic), scans as u64, "{topic}");
    }
}

#[test]
fn a_camera_whose_calibration_never_comes_is_left_out_and_named() {
    let dir = tempfile::tempdir().unwrap();
    let scans = 10;
    let (floorplan, bag) = sim_office(dir.path(), scans);
    let config = "[ros2]\ncalibration_timeout_s = 2.0\n";
    let (lines, report, stderr) =
        play_live(dir.path(), &floorplan, &bag, config, &["--topics-exclude", "/cam1/camera_info"], &[]);
    assert!(
        stderr.contains("camera cam1 left out: no topic /cam1/camera_info (calibration)"),
        "the camera is named with the reason:\n{stderr}"
    );
    assert!(stderr.contains("2 camera(s)"), "{stderr}");
    // The scans that came while planloc waited for it are not lost.
    assert_eq!(report["missions"][0]["scans"], scans);
    assert_eq!(of_kind(&lines, "pose").len(), scans);
}

#[test]
fn no_router_at_the_endpoint_is_one_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let (floorplan, _) = sim_office(dir.path(), 2);
    let config = dir.path().join("robot.toml");
    let text = format!("[robot]\ndata_dir = {:?}\nfloorplan = {floorplan:?}\n", dir.path().join("data"));
    std::fs::write(&config, text).unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let out = Command::new(PLANLOC)
        .args(["edge", "--config", config.to_str().unwrap(), "--live", "--ros-connect", &endpoint])
        .args(["--flush-secs", "0"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    let last = stderr.lines().last().unwrap_or_default();
    assert!(last.starts_with("error: live mission: cannot reach the robot's Zenoh router at"), "{stderr}");
    assert!(last.contains(&endpoint), "{last}");
    // A live run needs no bag, and a bag run no router: the flags say which.
    let both = Command::new(PLANLOC)
        .args(["edge", "--config", config.to_str().unwrap(), "--live", "--bag", "x"])
        .output()
        .unwrap();
    assert_eq!(both.status.code(), Some(2));
}
