//! The fleet over real Zenoh sessions on loopback: robots stream pseudolabels to the cloud,
//! the cloud trains per floorplan and rolls the new version out, and a robot refuses bundles
//! that are not what the cloud signed.

use planloc_cloud::node::CloudNode;
use planloc_config::session::free_loopback_endpoint;
use planloc_config::{CloudConfig, EdgeConfig};
use planloc_edge::mission::Pace;
use planloc_edge::node::EdgeNode;
use planloc_model::{FastScnnConfig, cpu_device};
use planloc_sim::Style;
use planloc_tests::simulate_small;
use std::path::Path;
use std::time::{Duration, Instant};

/// Network input in these tests: small, so a round trains in seconds.
const INPUT: (u32, u32) = (64, 64);

fn cloud_config(dir: &Path, endpoint: &str) -> CloudConfig {
    let mut config = CloudConfig::default();
    config.fleet.name = "test".into();
    config.fleet.zenoh.listen = vec![endpoint.into()];
    config.cloud.data_dir = dir.join("cloud");
    config.cloud.signing_key = dir.join("cloud").join("signing.key");
    config.training.input_height = INPUT.0;
    config.training.input_width = INPUT.1;
    config.training.max_epochs = 2;
    config.training.batch_size = 4;
    config.training.adapt_learning_rate = 1e-4;
    config
}

fn robot_config(dir: &Path, id: &str, floorplan: &Path, endpoint: &str, cloud_key: &Path) -> EdgeConfig {
    let mut config = EdgeConfig::default();
    config.fleet.name = "test".into();
    config.fleet.zenoh.listen = vec!["tcp/127.0.0.1:0".into()];
    config.fleet.zenoh.connect = vec![endpoint.into()];
    config.robot.id = id.into();
    config.robot.data_dir = dir.join(id);
    config.robot.floorplan = Some(floorplan.into());
    config.robot.cloud_public_key = Some(cloud_key.into());
    config.segmentation.input_height = Some(INPUT.0);
    config.segmentation.input_width = Some(INPUT.1);
    config.pseudolabel.every_nth_frame = 1;
    config.outbox.resend_after_secs = 0.5;
    // The operator places the robot where its drive starts: these short drives in symmetric
    // garages would leave a search ambiguous, and an ambiguous robot labels nothing.
    config.tracking.initial_pose = Some(planloc_tests::first_pose(&floorplan.with_file_name("drive-0")));
    config
}

fn wait_until(what: &str, timeout: Duration, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !done() {
        assert!(Instant::now() < deadline, "timed out waiting until {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A cloud at `endpoint` with an untrained network of the test size, rounds by hand.
fn start_cloud(dir: &Path, endpoint: &str) -> CloudNode {
    start_cloud_with(cloud_config(dir, endpoint), false)
}

/// A cloud of `config` with an untrained network of the test size.
fn start_cloud_with(config: CloudConfig, automatic_rounds: bool) -> CloudNode {
    let initial = FastScnnConfig::new().with_input_height(INPUT.0 as usize).with_input_width(INPUT.1 as usize);
    CloudNode::start(config, Vec::new(), Some(initial.init(&cpu_device())), automatic_rounds).unwrap()
}

fn public_key_file(cloud: &CloudNode, dir: &Path) -> std::path::PathBuf {
    let path = dir.join("cloud.pub");
    std::fs::write(&path, cloud.public_key_hex()).unwrap();
    path
}

/// A manifest of `version` for weights of `weights_bytes` bytes hashing to `weights_sha256`,
/// signed by `signer`: what a cloud (or a forger) announces.
fn signed_manifest(
    version: u64,
    weights_sha256: String,
    weights_bytes: usize,
    signer: &planloc_cloud::CloudKey,
) -> planloc_protocol::ModelManifest {
    let mut m = planloc_protocol::ModelManifest {
        schema: planloc_protocol::WIRE_SCHEMA,
        fleet: "test".into(),
        version,
        parent: None,
        created_ns: 1,
        architecture: planloc_model::ARCHITECTURE.into(),
        input_height: INPUT.0,
        input_width: INPUT.1,
        parameter_count: 0,
        weights_sha256,
        weights_bytes: weights_bytes as u64,
        floorplans: Vec::new(),
        strategy: "replay".into(),
        metrics: Default::default(),
        signature: vec![0; 64],
    };
    m.signature = signer.sign(&m.signed_bytes()).to_bytes().to_vec();
    m
}

fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    hex::encode(sha2::Sha256::digest(bytes))
}

/// A bare session of fleet "test" listening on `endpoint` (a hand-made cloud).
fn listening_session(endpoint: &str) -> zenoh::Session {
    let mut fleet = planloc_config::FleetConfig { name: "test".into(), ..Default::default() };
    fleet.zenoh.listen = vec![endpoint.into()];
    planloc_config::session::open_session_blocking(&fleet).unwrap()
}

#[test]
fn two_robots_in_one_building_make_one_task_and_both_run_the_new_version() {
    let dir = tempfile::tempdir().unwrap();
    let garage = dir.path().join("garage");
    let world = simulate_small(Style::Garage, 11, 4, &garage);
    let endpoint = free_loopback_endpoint().unwrap();
    let cloud = start_cloud(dir.path(), &endpoint);
    let key = public_key_file(&cloud, dir.path());
    let floorplan = garage.join("floorplan.ply");
    let bag = garage.join(&world.trajectories[0].bag);
    let robots: Vec<EdgeNode> = ["r1", "r2"]
        .iter()
        .map(|id| EdgeNode::start(robot_config(dir.path(), id, &floorplan, &endpoint, &key)).unwrap())
        .collect();
    let mut queued = 0;
    for robot in &robots {
        let mission = robot.run_mission(&bag, Pace::Fastest).unwrap();
        assert_eq!(mission.scans, 4);
        assert!(mission.frames_queued > 0, "no pseudolabels made");
        queued += mission.frames_queued;
        assert!(robot.flush(Duration::from_secs(20)), "{} never got its acks", robot.robot());
    }
    // One building, one task, every frame of both robots in it.
    let tasks = cloud.frames_per_task();
    assert_eq!(tasks.len(), 1, "{tasks:?}");
    assert_eq!(tasks[0].0, *robots[0].floorplan_id());
    assert_eq!(tasks[0].1 as u64, queued);

    let round = cloud.train_round(&tasks[0].0).unwrap();
    assert_eq!(round.manifest.version, 1);
    for robot in &robots {
        let waited = Instant::now();
        while robot.model_version() != Some(1) {
            assert!(waited.elapsed() < Duration::from_secs(30), "{} events: {:?}", robot.robot(), robot.model_events());
            std::thread::sleep(Duration::from_millis(50));
        }
        let event = robot.model_events().into_iter().find(|e| e.version == 1).unwrap();
        eprintln!("{}: announced to swapped {:.3} s", robot.robot(), event.swapped_secs - event.announced_secs);
    }
    // A robot that joins after the announcement asks for the newest version at start.
    let late = EdgeNode::start(robot_config(dir.path(), "r3", &floorplan, &endpoint, &key)).unwrap();
    wait_until("the late robot runs version 1", Duration::from_secs(30), || late.model_version() == Some(1));
}

/// A frame the cloud will never store (its PNGs do not decode) sits first in the robot's outbox.
/// The cloud refuses it with its reason, the robot sets it aside in its dead letters, and every
/// frame after it is acked: nothing stalls. Then the robot's data folder is wiped and the same
/// drive runs again: its numbers start from 1 under a new incarnation, and every frame is
/// stored, none taken for a duplicate of the first run's.
#[test]
fn a_refused_frame_is_set_aside_and_a_wiped_robot_loses_nothing() {
    use planloc_protocol::{Pose, PseudolabelFrame, WIRE_SCHEMA, encode};
    let dir = tempfile::tempdir().unwrap();
    let garage = dir.path().join("garage");
    let world = simulate_small(Style::Garage, 15, 3, &garage);
    let endpoint = free_loopback_endpoint().unwrap();
    let cloud = start_cloud(dir.path(), &endpoint);
    let key = public_key_file(&cloud, dir.path());
    let floorplan = garage.join("floorplan.ply");
    let bag = garage.join(&world.trajectories[0].bag);
    let config = robot_config(dir.path(), "r1", &floorplan, &endpoint, &key);
    {
        let mut outbox = planloc_edge::outbox::Outbox::open(&config.robot.data_dir.join("outbox"), 1 << 30).unwrap();
        let incarnation = outbox.incarnation();
        let plan = planloc_edge::floorplan::Floorplan::load(&floorplan).unwrap();
        outbox
            .push(|seq| {
                let poison = PseudolabelFrame {
                    schema: WIRE_SCHEMA,
                    robot: "r1".into(),
                    incarnation,
                    seq,
                    floorplan: plan.id.clone(),
                    stamp_ns: 1,
                    camera: "cam0".into(),
                    map_from_camera: Pose::IDENTITY,
                    model_version: None,
                    rgb_png: b"not a png".to_vec(),
                    label_png: b"nor this".to_vec(),
                    fov_mask_png: Vec::new(),
                };
                Ok(encode(&poison).unwrap())
            })
            .unwrap();
    }
    let robot = EdgeNode::start(config.clone()).unwrap();
    let first = robot.run_mission(&bag, Pace::Fastest).unwrap();
    assert!(first.frames_queued > 0, "no pseudolabels made");
    assert!(robot.flush(Duration::from_secs(30)), "the outbox stalled behind the refused frame");
    assert_eq!(robot.dead_letters(), 1);
    let reason =
        std::fs::read_to_string(config.robot.data_dir.join("outbox/dead-letter/00000000000000000001.reason")).unwrap();
    assert!(reason.contains("PNG"), "{reason}");
    assert_eq!(cloud.frames_per_task()[0].1 as u64, first.frames_queued);
    drop(robot);

    std::fs::remove_dir_all(&config.robot.data_dir).unwrap();
    let robot = EdgeNode::start(config).unwrap();
    let second = robot.run_mission(&bag, Pace::Fastest).unwrap();
    assert!(robot.flush(Duration::from_secs(30)), "the wiped robot's frames were not all acked");
    assert_eq!(robot.dead_letters(), 0);
    assert_eq!(
        cloud.frames_per_task()[0].1 as u64,
        first.frames_queued + second.frames_queued,
        "frames of the wiped robot were taken for duplicates"
    );
}

/// An ack makes a robot delete frames, so only the cloud's counts: acks unsigned or signed by
/// another key leave the outbox as it is, the cloud's empties it.
#[test]
fn a_forged_ack_deletes_nothing() {
    use planloc_protocol::{Ack, Key, encode};
    use zenoh::Wait;
    let dir = tempfile::tempdir().unwrap();
    let garage = dir.path().join("garage");
    let world = simulate_small(Style::Garage, 16, 3, &garage);
    let endpoint = free_loopback_endpoint().unwrap();
    // A hand-made cloud: a bare session, and the cloud's key, whose public half the robot has.
    let session = listening_session(&endpoint);
    let cloud_key = planloc_cloud::CloudKey::from_secret([5; 32]);
    let key_file = dir.path().join("cloud.pub");
    std::fs::write(&key_file, cloud_key.public_hex()).unwrap();
    let config = robot_config(dir.path(), "r1", &garage.join("floorplan.ply"), &endpoint, &key_file);
    let incarnation =
        planloc_edge::outbox::Outbox::open(&config.robot.data_dir.join("outbox"), 1 << 30).unwrap().incarnation();
    let robot = EdgeNode::start(config).unwrap();
    let mission = robot.run_mission(&garage.join(&world.trajectories[0].bag), Pace::Fastest).unwrap();
    assert!(mission.frames_queued > 0);
    let queued = robot.outbox_depth();
    let everything = Ack { stored: vec![[1, 1_000_000]], ..Ack::stored("r1", incarnation, 1) };
    let ack_key = Key::Ack { fleet: "test".into(), robot: "r1".into() }.to_string();
    let forger = planloc_cloud::CloudKey::from_secret([6; 32]);
    let forged = Ack { signature: forger.sign(&everything.signed_bytes()).to_bytes().to_vec(), ..everything.clone() };
    for ack in [&everything, &forged] {
        for _ in 0..5 {
            session.put(&ack_key, encode(ack).unwrap()).wait().unwrap();
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    assert_eq!(robot.outbox_depth(), queued, "an ack not signed by the cloud deleted frames");
    let genuine = Ack { signature: cloud_key.sign(&everything.signed_bytes()).to_bytes().to_vec(), ..everything };
    wait_until("the cloud's ack empties the outbox", Duration::from_secs(10), || {
        session.put(&ack_key, encode(&genuine).unwrap()).wait().unwrap();
        std::thread::sleep(Duration::from_millis(100));
        robot.outbox_depth() == 0
    });
}

#[test]
fn a_robot_refuses_a_bundle_that_is_not_what_the_cloud_signed_and_keeps_its_model() {
    use planloc_protocol::{Key, encode};
    use zenoh::Wait;
    let dir = tempfile::tempdir().unwrap();
    let garage = dir.path().join("garage");
    simulate_small(Style::Garage, 12, 2, &garage);
    let endpoint = free_loopback_endpoint().unwrap();
    // The fleet's key, and a stranger's.
    let cloud_key = planloc_cloud::CloudKey::from_secret([7; 32]);
    let stranger = planloc_cloud::CloudKey::from_secret([9; 32]);
    let key_file = dir.path().join("cloud.pub");
    std::fs::write(&key_file, cloud_key.public_hex()).unwrap();
    let robot = EdgeNode::start(robot_config(dir.path(), "r1", &garage.join("floorplan.ply"), &endpoint, &key_file))
        .unwrap_or_else(|e| panic!("{e}"));

    // A hand-made "cloud" that serves good weights under a manifest whose hash is wrong (tampered
    // bundle), then a manifest signed by the stranger.
    let session = listening_session(&endpoint);
    let model = FastScnnConfig::new().with_input_height(64).with_input_width(64).init(&cpu_device());
    let weights = planloc_model::to_bytes(&model).unwrap();
    let served = weights.clone();
    let _queryable = session
        .declare_queryable(planloc_protocol::keys::all_weights("test"))
        .callback(move |query| {
            let _ = query.reply(query.key_expr().clone(), served.clone()).wait();
        })
        .wait()
        .unwrap();
    let manifest = |version: u64, sha: String, signer: &planloc_cloud::CloudKey| {
        signed_manifest(version, sha, weights.len(), signer)
    };
    let good_sha = sha256_hex(&weights);
    let tampered = manifest(1, "ab".repeat(32), &cloud_key);
    let forged = manifest(2, good_sha.clone(), &stranger);
    let key = Key::Manifest { fleet: "test".into() }.to_string();
    for m in [&tampered, &forged] {
        let version = m.version;
        wait_until("the robot has seen the manifest", Duration::from_secs(20), || {
            session.put(&key, encode(m).unwrap()).wait().unwrap();
            std::thread::sleep(Duration::from_millis(200));
            robot.model_events().iter().any(|e| e.version == version)
        });
    }
    let events = robot.model_events();
    let outcome = |v: u64| events.iter().find(|e| e.version == v).unwrap().outcome.clone().unwrap_err();
    assert!(outcome(1).contains("sha256"), "{}", outcome(1));
    assert!(outcome(2).contains("signature"), "{}", outcome(2));
    assert_eq!(robot.model_version(), None, "a refused bundle was swapped in");
    // And the real thing is taken.
    let good = manifest(3, good_sha, &cloud_key);
    wait_until("the robot runs version 3", Duration::from_secs(20), || {
        session.put(&key, encode(&good).unwrap()).wait().unwrap();
        std::thread::sleep(Duration::from_millis(200));
        robot.model_version() == Some(3)
    });
    assert!(robot.rollback());
    assert_eq!(robot.model_version(), None);
}

/// Online learning (`online.enabled`): nobody asks for a round. The cloud takes a step as each
/// frame is stored, scores the building's hold-out (frames it never trains on) as it goes, and
/// publishes a version once that beats the starting model; the robot, still connected, takes it.
#[test]
fn online_the_cloud_steps_on_each_frame_as_it_arrives_and_publishes_when_the_hold_out_improves() {
    let dir = tempfile::tempdir().unwrap();
    let garage = dir.path().join("garage");
    let world = simulate_small(Style::Garage, 15, 12, &garage);
    let endpoint = free_loopback_endpoint().unwrap();
    let mut config = cloud_config(dir.path(), &endpoint);
    config.online.enabled = true;
    config.online.learning_rate = 1e-3;
    config.online.evaluate_every_steps = 2;
    config.online.min_holdout_frames = 3;
    config.training.validation_fraction = 0.25;
    let cloud = start_cloud_with(config, true);
    let key = public_key_file(&cloud, dir.path());
    let robot =
        EdgeNode::start(robot_config(dir.path(), "r1", &garage.join("floorplan.ply"), &endpoint, &key)).unwrap();
    let mission = robot.run_mission(&garage.join(&world.trajectories[0].bag), Pace::Fastest).unwrap();
    assert!(mission.frames_queued >= 20, "{mission:?}");
    assert!(robot.flush(Duration::from_secs(30)), "no acks");
    wait_until("the cloud publishes a version online", Duration::from_secs(120), || cloud.latest().is_some());
    let manifest = cloud.latest().unwrap();
    let steps = cloud.counters().online_steps.load(std::sync::atomic::Ordering::Relaxed);
    let stored = cloud.counters().stored.load(std::sync::atomic::Ordering::Relaxed);
    eprintln!(
        "online: {stored} frames stored, {steps} steps, version {} metrics {:?}",
        manifest.version, manifest.metrics
    );
    assert_eq!(manifest.strategy, "online");
    assert_eq!(manifest.parent, None);
    assert_eq!(manifest.floorplans, vec![robot.floorplan_id().clone()]);
    // Every step trained on at least one frame, and only training frames are stepped on.
    assert!(steps >= 2 && steps <= stored, "{steps} steps for {stored} frames");
    let recorded_steps = manifest.metrics["online/steps"];
    assert!(recorded_steps >= 2.0 && recorded_steps <= steps as f64, "{recorded_steps}");
    let miou = manifest.metrics[&format!("{}/miou", robot.floorplan_id().as_str())];
    assert!(miou > 0.0 && miou <= 1.0, "{miou}");
    wait_until("the robot runs the online version", Duration::from_secs(30), || {
        robot.model_version() == Some(manifest.version)
    });
}

#[test]
fn robots_in_two_buildings_make_two_tasks_and_the_second_round_replays_the_first() {
    let dir = tempfile::tempdir().unwrap();
    let endpoint = free_loopback_endpoint().unwrap();
    let cloud = start_cloud(dir.path(), &endpoint);
    let key = public_key_file(&cloud, dir.path());
    let mut robots = Vec::new();
    for (id, style, seed) in [("r1", Style::Garage, 21), ("r2", Style::Office, 22)] {
        let building = dir.path().join(id).with_extension("world");
        let world = simulate_small(style, seed, 4, &building);
        let robot =
            EdgeNode::start(robot_config(dir.path(), id, &building.join("floorplan.ply"), &endpoint, &key)).unwrap();
        robot.run_mission(&building.join(&world.trajectories[0].bag), Pace::Fastest).unwrap();
        assert!(robot.flush(Duration::from_secs(20)));
        robots.push(robot);
    }
    let tasks = cloud.frames_per_task();
    assert_eq!(tasks.len(), 2, "{tasks:?}");
    assert_eq!(tasks[0].0, *robots[0].floorplan_id());
    assert_eq!(tasks[1].0, *robots[1].floorplan_id());
    let first = cloud.train_round(&tasks[0].0).unwrap();
    assert!(first.memory_tasks.is_empty(), "nothing to replay in the first task: {:?}", first.memory_tasks);
    let second = cloud.train_round(&tasks[1].0).unwrap();
    assert_eq!(second.memory_tasks, [tasks[0].0.as_str().to_string()]);
    assert!(second.replayed_frames > 0);
    assert_eq!(second.manifest.floorplans, [tasks[0].0.clone(), tasks[1].0.clone()]);
    assert_eq!(second.manifest.parent, Some(first.manifest.version));
    for robot in &robots {
        wait_until("both robots run version 2", Duration::from_secs(30), || robot.model_version() == Some(2));
    }
}

#[test]
fn a_python_zenoh_subscriber_receives_and_decodes_a_robots_frames() {
    use std::io::{BufRead, BufReader};
    let dir = tempfile::tempdir().unwrap();
    let garage = dir.path().join("garage");
    let world = simulate_small(Style::Garage, 11, 4, &garage);
    let robot_endpoint = free_loopback_endpoint().unwrap();
    let mut config =
        robot_config(dir.path(), "r1", &garage.join("floorplan.ply"), "tcp/127.0.0.1:1", Path::new("none"));
    config.fleet.zenoh.listen = vec![robot_endpoint.clone()];
    config.fleet.zenoh.connect = Vec::new();
    config.robot.cloud_public_key = None;
    let robot = EdgeNode::start(config).unwrap();
    let mut python = std::process::Command::new("python3")
        .arg(planloc_tests::python_script("subscribe_frames.py"))
        .args([&robot_endpoint, "test", "3", "30"])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("python3 with eclipse-zenoh (ops/test.sh installs it)");
    let mut lines = BufReader::new(python.stdout.take().unwrap()).lines();
    assert_eq!(lines.next().unwrap().unwrap(), "ready");
    // No cloud acks them, so the robot keeps resending: a late subscription still gets frames.
    let mission = robot.run_mission(&garage.join(&world.trajectories[0].bag), Pace::Recorded).unwrap();
    assert!(mission.frames_queued >= 3, "{mission:?}");
    let summary: serde_json::Value = serde_json::from_str(&lines.next().unwrap().unwrap()).unwrap();
    python.wait().unwrap();
    let frames = summary["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 3, "{summary}");
    for frame in frames {
        assert_eq!(frame["robot"], "r1");
        assert_eq!(frame["encoding"], "application/cbor");
        assert_eq!(frame["rgb_mode"], "RGB");
        assert_eq!(frame["rgb_size"], serde_json::json!([64, 48]));
        assert_eq!(frame["label_mode"], "L");
        assert!(frame["label_values"].as_array().unwrap().iter().all(|v| [0, 1, 255].contains(&v.as_u64().unwrap())));
        let key = frame["key"].as_str().unwrap();
        assert!(
            key.starts_with("planloc/test/env/") && key.ends_with(&format!("/robot/r1/pseudolabel/{}", frame["seq"]))
        );
    }
}

#[test]
fn the_model_gate_refuses_a_version_that_does_worse_on_the_robots_own_pseudolabels() {
    use planloc_protocol::{Key, encode};
    use zenoh::Wait;
    let dir = tempfile::tempdir().unwrap();
    let garage = dir.path().join("garage");
    let world = simulate_small(Style::Garage, 13, 6, &garage);
    // The robot's running model knows this building (trained on its ground truth); the
    // candidate is an untrained network.
    let size = (INPUT.0 as usize, INPUT.1 as usize);
    let options = planloc_data::ReadOptions { size: Some(size), ..Default::default() };
    let frames = planloc_data::read_dataset(&garage, &options).unwrap();
    let samples: Vec<_> = frames.samples().collect();
    let untrained = FastScnnConfig::new().with_input_height(size.0).with_input_width(size.1).init(&cpu_device());
    let config = planloc_model::TrainConfig::new().with_learning_rate(3e-3).with_max_epochs(15).with_batch_size(6);
    let (trained, _) =
        planloc_model::train(untrained.clone(), &samples, &config, &planloc_model::no_extra_loss, &mut |_| {
            std::ops::ControlFlow::Continue(())
        })
        .unwrap();
    let (good, bad) = (planloc_model::to_bytes(&trained).unwrap(), planloc_model::to_bytes(&untrained).unwrap());
    let initial = dir.path().join("initial.plnw");
    std::fs::write(&initial, &good).unwrap();

    let endpoint = free_loopback_endpoint().unwrap();
    let cloud_key = planloc_cloud::CloudKey::from_secret([7; 32]);
    let key_file = dir.path().join("cloud.pub");
    std::fs::write(&key_file, cloud_key.public_hex()).unwrap();
    let mut config = robot_config(dir.path(), "r1", &garage.join("floorplan.ply"), &endpoint, &key_file);
    config.segmentation.initial_model = Some(initial);
    config.model_gate.enabled = true;
    // The sparse test LiDAR (16x360) keeps few points after segmentation, so the default
    // treats these scans as weakly constrained and labels none of them; this test is about the
    // gate, not about localisation, so trust directions that 10 associations face.
    config.icp.min_direction_weight = 10.0;
    let robot = EdgeNode::start(config).unwrap_or_else(|e| panic!("{e}"));
    // Its own pseudolabels, from a first mission.
    let mission = robot.run_mission(&garage.join(&world.trajectories[0].bag), Pace::Fastest).unwrap();
    assert!(mission.frames_queued >= 6, "{mission:?}");

    // A hand-made cloud: version 1 is the untrained network, version 2 the robot's own model.
    let session = listening_session(&endpoint);
    let served = [bad.clone(), good.clone()];
    let _queryable = session
        .declare_queryable(planloc_protocol::keys::all_weights("test"))
        .callback(move |query| {
            let version = query.key_expr().as_str().rsplit('/').next().and_then(|v| v.parse::<usize>().ok());
            if let Some(bytes) = version.and_then(|v| served.get(v.wrapping_sub(1))) {
                let _ = query.reply(query.key_expr().clone(), bytes.clone()).wait();
            }
        })
        .wait()
        .unwrap();
    let manifest =
        |version: u64, weights: &[u8]| signed_manifest(version, sha256_hex(weights), weights.len(), &cloud_key);
    let key = Key::Manifest { fleet: "test".into() }.to_string();
    for (version, weights) in [(1, &bad), (2, &good)] {
        let m = manifest(version, weights);
        wait_until("the robot has decided on the manifest", Duration::from_secs(60), || {
            session.put(&key, encode(&m).unwrap()).wait().unwrap();
            std::thread::sleep(Duration::from_millis(300));
            robot.model_events().iter().any(|e| e.version == version)
        });
        if version == 1 {
            let refused = robot.model_events()[0].outcome.clone().unwrap_err();
            assert!(refused.contains("mIoU"), "{refused}");
            assert_eq!(robot.model_version(), None, "the untrained network was swapped in");
        }
    }
    // As good as the running model: taken.
    assert_eq!(robot.model_version(), Some(2), "{:?}", robot.model_events());
}

/// Certificates from the deployment script, for `names`, under `dir` (its own CA).
fn make_certs(dir: &Path, names: &[&str]) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../ops/tls/make-certs.sh");
    let out = std::process::Command::new("bash").arg(&script).arg(dir).args(names).output().expect("bash");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

fn tls(certs: &Path, name: &str) -> planloc_config::TlsConfig {
    planloc_config::TlsConfig {
        root_ca_certificate: certs.join("ca.pem"),
        certificate: certs.join(format!("{name}.pem")),
        private_key: certs.join(format!("{name}.key")),
        mutual: true,
    }
}

fn tls_endpoint() -> String {
    free_loopback_endpoint().unwrap().replacen("tcp/", "tls/", 1)
}

/// A bare session on the fleet's TLS network as `name`, connected to `connect`.
fn tls_session(certs: &Path, name: &str, connect: &[&str]) -> zenoh::Session {
    let mut fleet = planloc_config::FleetConfig { name: "test".into(), ..Default::default() };
    fleet.zenoh.listen = Vec::new();
    fleet.zenoh.connect = connect.iter().map(|e| e.to_string()).collect();
    fleet.zenoh.tls = Some(tls(certs, name));
    planloc_config::session::open_session_blocking(&fleet).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn over_mutual_tls_with_the_access_rules_only_fleet_members_connect_and_no_robot_speaks_for_another() {
    use planloc_protocol::{Key, Pose, PseudolabelFrame, WIRE_SCHEMA, encode};
    use zenoh::Wait;
    let dir = tempfile::tempdir().unwrap();
    let (certs, stranger_certs) = (dir.path().join("certs"), dir.path().join("stranger"));
    // robot-3 has a certificate of the fleet CA but is enrolled nowhere.
    make_certs(&certs, &["cloud", "robot-1", "robot-2", "robot-3"]);
    // Someone else's CA, and a certificate from it that claims to be robot-1.
    make_certs(&stranger_certs, &["robot-1"]);
    let acl = |file: &str| Path::new(env!("CARGO_MANIFEST_DIR")).join("../ops/config").join(file);
    let (cloud_endpoint, robot_endpoint) = (tls_endpoint(), tls_endpoint());

    let mut config = cloud_config(dir.path(), &cloud_endpoint);
    config.fleet.zenoh.tls = Some(tls(&certs, "cloud"));
    config.fleet.zenoh.access_control = Some(acl("acl-cloud.json5"));
    let cloud = start_cloud_with(config, false);
    let key = public_key_file(&cloud, dir.path());
    let garage = dir.path().join("garage");
    let world = simulate_small(Style::Garage, 14, 3, &garage);
    let mut config = robot_config(dir.path(), "robot-1", &garage.join("floorplan.ply"), &cloud_endpoint, &key);
    config.fleet.zenoh.listen = vec![robot_endpoint.clone()];
    config.fleet.zenoh.tls = Some(tls(&certs, "robot-1"));
    config.fleet.zenoh.access_control = Some(acl("acl-robot.json5"));
    let robot = EdgeNode::start(config).unwrap_or_else(|e| panic!("{e}"));

    // The loop works over TLS: frames in and acked, a version out.
    robot.run_mission(&garage.join(&world.trajectories[0].bag), Pace::Fastest).unwrap();
    assert!(robot.flush(Duration::from_secs(20)), "robot-1's frames were not acked over TLS");
    let task = cloud.frames_per_task()[0].clone();
    cloud.train_round(&task.0).unwrap();
    wait_until("robot-1 runs version 1", Duration::from_secs(30), || robot.model_version() == Some(1));

    // robot-2 (a fleet certificate) connects to both; the stranger to nobody.
    let robot_2 = tls_session(&certs, "robot-2", &[&cloud_endpoint, &robot_endpoint]);
    let stranger = tls_session(&stranger_certs, "robot-1", &[&cloud_endpoint, &robot_endpoint]);
    wait_until("robot-2 is connected to the cloud and robot-1", Duration::from_secs(10), || {
        robot_2.info().peers_zid().wait().count() == 2
    });
    assert_eq!(stranger.info().peers_zid().wait().count(), 0, "a certificate of another CA got a session");

    let png = |rgb: bool| {
        let (w, h) = (8, 8);
        if rgb {
            planloc_edge::pseudolabel::rgb_png(&[90; 8 * 8 * 3], w, h)
        } else {
            planloc_edge::pseudolabel::gray_png(&[0; 64], w, h)
        }
        .unwrap()
    };
    let frame = |robot: &str, seq: u64| {
        let frame = PseudolabelFrame {
            schema: WIRE_SCHEMA,
            robot: robot.into(),
            incarnation: 1,
            seq,
            floorplan: task.0.clone(),
            stamp_ns: 1,
            camera: "cam0".into(),
            map_from_camera: Pose::from_isometry(&nalgebra::Isometry3::identity()),
            model_version: None,
            rgb_png: png(true),
            label_png: png(false),
            fov_mask_png: png(false),
        };
        let key = Key::Pseudolabel { fleet: "test".into(), floorplan: task.0.clone(), robot: robot.into(), seq };
        (key.to_string(), encode(&frame).unwrap())
    };
    // Frames in robot-1's name from robot-2, the stranger and unenrolled robot-3, robot-3's own,
    // then robot-2's own.
    let robot_3 = tls_session(&certs, "robot-3", &[&cloud_endpoint]);
    wait_until("robot-3 has a session with the cloud", Duration::from_secs(10), || {
        robot_3.info().peers_zid().wait().count() == 1
    });
    let stored_before = cloud.frames_per_task()[0].1;
    for (session, (key, bytes)) in [
        (&robot_2, frame("robot-1", 1000)),
        (&stranger, frame("robot-1", 1001)),
        (&robot_3, frame("robot-1", 1002)),
        (&robot_3, frame("robot-3", 1)),
    ] {
        session.put(key, bytes).wait().unwrap();
    }
    std::thread::sleep(Duration::from_millis(500));
    let (key, bytes) = frame("robot-2", 1);
    robot_2.put(key, bytes).wait().unwrap();
    wait_until("robot-2's own frame is stored", Duration::from_secs(10), || {
        cloud.frames_per_task()[0].1 > stored_before
    });
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(
        cloud.frames_per_task()[0].1,
        stored_before + 1,
        "a frame in another robot's name, or from an unenrolled certificate, was stored"
    );

    // A manifest from robot-2 never reaches robot-1; the same from the cloud's certificate does
    // (and is refused there for its signature: nobody but the cloud holds the key).
    let stranger_key = planloc_cloud::CloudKey::from_secret([9; 32]);
    let mut manifest = cloud.latest().unwrap();
    manifest.version = 99;
    manifest.signature = stranger_key.sign(&manifest.signed_bytes()).to_bytes().to_vec();
    let manifest_key = Key::Manifest { fleet: "test".into() }.to_string();
    for _ in 0..5 {
        robot_2.put(&manifest_key, encode(&manifest).unwrap()).wait().unwrap();
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(robot.model_events().iter().all(|e| e.version != 99), "robot-2 announced a model to robot-1");
    let as_cloud = tls_session(&certs, "cloud", &[&robot_endpoint]);
    wait_until("robot-1 hears a manifest from the cloud's certificate", Duration::from_secs(20), || {
        as_cloud.put(&manifest_key, encode(&manifest).unwrap()).wait().unwrap();
        std::thread::sleep(Duration::from_millis(200));
        robot.model_events().iter().any(|e| e.version == 99)
    });
    assert_eq!(robot.model_version(), Some(1));
}
