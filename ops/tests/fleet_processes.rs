//! Fault tests with separate `planloc` processes.
//!
//! The fleet across machines: a router, the cloud and two robots, each a separate `planloc`
//! process in its own Linux network namespace, joined to the router's namespace by a veth pair
//! with its own addresses. All traffic is mutual TLS through the router, under the access rules
//! of ops/config. Then the faults, in one timeline:
//!
//! 1. robot-1 is cut off from the router for 60 s (its link taken down): it goes on localising
//!    (the test prints its rate), its outbox grows, and it drains after;
//! 2. meanwhile the router is SIGKILLed and restarted, and then the cloud, mid-ingest;
//! 3. an unenrolled robot (robot-3's certificate) and an impostor (robot-1's certificate
//!    claiming to be robot-2) send frames: none is stored;
//! 4. robot-2 is SIGKILLed mid-mission (mid outbox write) and run again;
//! 5. the cloud restarts with rounds on, finds the untrained frames, is SIGKILLed mid-training,
//!    restarts and trains;
//! 6. robot-2 starts again and runs the cloud's newest version;
//! 7. `planloc cloud rollback --to 1` makes version 2 of version 1's weights, and robot-2,
//!    which ran version 1, takes it;
//! 8. robot-2 restarts with nothing newer: it fetches version 2 again, not its initial model.
//!
//! At the end it checks every frame: each robot's frames 1..next_seq are all stored (a SIGKILL
//! may skip one number, never lose a frame), no frame twice, no outbox left, no dead letter, the
//! registry's every version verifies.
//!
//! A second test fills the cloud's disk (a small tmpfs it mounts) and frees it, loses and
//! restores the cloud's signing key, and puts a poison frame (PNGs that do not decode) first in
//! a robot's outbox: refused with its reason, set aside, and everything after it delivered.
//!
//! Needs root (network namespaces, mount) and iproute2 and openssl, as CI has. The two tests run
//! side by side.

use std::collections::BTreeSet;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const PLANLOC: &str = env!("CARGO_BIN_EXE_planloc");
const FLEET: &str = "netns";
/// Scans per drive: 80 s at the recorded 5 Hz.
const SCANS: usize = 400;
const PARTITION: Duration = Duration::from_secs(60);

/// What a robot's progress line says (`edge/src/mission.rs`), every 100 scans of its mission.
const PROGRESS: &str = " localised (";

/// Whether the test can go on: it needs root. Not root is a failure, unless ops/test.sh said
/// to skip (`PLANLOC_SKIP_ROOT_TESTS`, when a normal user runs it), which the test says.
fn runs_as_root(why: &str) -> bool {
    if Command::new("id").arg("-u").output().is_ok_and(|o| o.stdout.starts_with(b"0\n")) {
        return true;
    }
    assert!(
        std::env::var_os("PLANLOC_SKIP_ROOT_TESTS").is_some(),
        "this test {why}: run it as root (CI does), or set PLANLOC_SKIP_ROOT_TESTS=1 to skip it"
    );
    eprintln!("SKIPPED: this test {why}, which needs root");
    false
}

/// Drives through the office of seed 5 (the same building whatever the drives), small images.
/// A drive's first true pose as `tracking.initial_pose` takes it (`[x_m, y_m, z_m, yaw_deg]`),
/// from the world.json `planloc sim` wrote.
fn initial_pose(world: &Path, drive: usize) -> String {
    let info: planloc_sim::WorldInfo =
        serde_json::from_str(&fs::read_to_string(world.join("world.json")).unwrap()).unwrap();
    let [x, y, z, yaw] =
        planloc_edge::localise::tracking::xyz_yaw_of(&info.trajectories[drive].initial_pose.to_isometry().unwrap());
    format!("[{x}, {y}, {z}, {yaw}]")
}

fn sim_office(out: &Path, trajectories: usize, frames: usize) {
    let (trajectories, frames) = (trajectories.to_string(), frames.to_string());
    let out = out.to_str().unwrap();
    // Easy: the timeouts and counts below were set in worlds without realism effects.
    let args = [
        "sim",
        "--style",
        "office",
        "--seed",
        "5",
        "--realism",
        "easy",
        "--trajectories",
        &trajectories,
        "--frames",
        &frames,
    ];
    run(PLANLOC, &[&args[..], &["--image-size", "48x64", "--lidar", "16x512", "--out", out]].concat());
}

fn run(program: &str, args: &[&str]) {
    let out = Command::new(program).args(args).output().unwrap_or_else(|e| panic!("{program}: {e}"));
    assert!(out.status.success(), "{program} {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

/// The test's network: one namespace per node, each joined to the router's by a veth pair
/// (router side 10.213.N.1, node side 10.213.N.2). Deleted on drop, with what runs in it.
struct Network {
    prefix: String,
    nodes: Vec<&'static str>,
}

impl Network {
    fn create(nodes: &[&'static str]) -> Network {
        let network = Network { prefix: format!("pl{}", std::process::id() % 100_000), nodes: nodes.to_vec() };
        run("ip", &["netns", "add", &network.ns("router")]);
        run("ip", &["-n", &network.ns("router"), "link", "set", "lo", "up"]);
        for (i, node) in nodes.iter().enumerate() {
            let ns = network.ns(node);
            let (outer, inner) = (format!("{}{i}a", network.prefix), network.link(node));
            run("ip", &["netns", "add", &ns]);
            run("ip", &["-n", &ns, "link", "set", "lo", "up"]);
            run("ip", &["link", "add", &outer, "type", "veth", "peer", "name", &inner]);
            run("ip", &["link", "set", &outer, "netns", &network.ns("router")]);
            run("ip", &["link", "set", &inner, "netns", &ns]);
            run(
                "ip",
                &["-n", &network.ns("router"), "addr", "add", &format!("{}/24", router_address(i)), "dev", &outer],
            );
            run("ip", &["-n", &ns, "addr", "add", &format!("10.213.{}.2/24", i + 1), "dev", &inner]);
            run("ip", &["-n", &network.ns("router"), "link", "set", &outer, "up"]);
            run("ip", &["-n", &ns, "link", "set", &inner, "up"]);
        }
        network
    }

    fn ns(&self, node: &str) -> String {
        format!("{}-{node}", self.prefix)
    }

    /// The node side of a node's veth pair.
    fn link(&self, node: &str) -> String {
        let i = self.nodes.iter().position(|n| *n == node).expect("a node of the network");
        format!("{}{i}b", self.prefix)
    }

    /// The router's address on `node`'s link.
    fn router_for(&self, node: &str) -> String {
        router_address(self.nodes.iter().position(|n| *n == node).expect("a node of the network"))
    }

    fn set_link(&self, node: &str, up: bool) {
        run("ip", &["-n", &self.ns(node), "link", "set", &self.link(node), if up { "up" } else { "down" }]);
    }
}

fn router_address(i: usize) -> String {
    format!("10.213.{}.1", i + 1)
}

impl Drop for Network {
    fn drop(&mut self) {
        // Deleting a namespace deletes its veth ends, and so the pairs.
        for node in self.nodes.iter().copied().chain(["router"]) {
            let _ = Command::new("ip").args(["netns", "del", &self.ns(node)]).status();
        }
    }
}

/// A `planloc` process in a namespace, logging to a file; SIGKILLed on drop if still running.
struct Node {
    child: Child,
    log: PathBuf,
}

impl Node {
    /// `planloc args` in `dir`, inside network namespace `ns` if one is given.
    fn start(ns: Option<&str>, dir: &Path, log_name: &str, args: &[&str]) -> Node {
        let log = dir.join(format!("{log_name}.log"));
        let file = fs::File::create(&log).unwrap();
        let mut command = match ns {
            Some(ns) => {
                let mut c = Command::new("ip");
                c.args(["netns", "exec", ns, PLANLOC]);
                c
            }
            None => Command::new(PLANLOC),
        };
        let child = command
            .args(args)
            .current_dir(dir)
            .env("NO_COLOR", "1")
            .stdout(file.try_clone().unwrap())
            .stderr(file)
            .stdin(Stdio::null())
            .spawn()
            .expect("start planloc");
        Node { child, log }
    }

    /// [`Node::start`] in `node`'s namespace of `network`.
    fn start_in(network: &Network, node: &str, dir: &Path, log_name: &str, args: &[&str]) -> Node {
        Node::start(Some(&network.ns(node)), dir, log_name, args)
    }

    fn log_text(&self) -> String {
        fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Waits for a log line containing `needle`.
    fn wait_for(&mut self, needle: &str, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        while !self.log_text().contains(needle) {
            if let Ok(Some(status)) = self.child.try_wait() {
                panic!("{} exited ({status}) before logging {needle:?}:\n{}", self.log.display(), self.log_text());
            }
            assert!(
                Instant::now() < deadline,
                "{} did not log {needle:?} in {timeout:?}:\n{}",
                self.log.display(),
                self.log_text()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    fn sigkill(mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }

    fn sigterm(mut self) {
        run("kill", &["-TERM", &self.child.id().to_string()]);
        let deadline = Instant::now() + Duration::from_secs(20);
        while self.child.try_wait().unwrap().is_none() {
            assert!(Instant::now() < deadline, "{} did not stop on SIGTERM", self.log.display());
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Waits for the process to exit by itself, successfully.
    fn finish(self, timeout: Duration) {
        let name = self.log.display().to_string();
        let status = self.exit_status(timeout);
        assert!(status.success(), "{name} exited with {status} (its log is above)");
    }

    /// Waits for the process to exit by itself; its exit status.
    fn exit_status(mut self, timeout: Duration) -> std::process::ExitStatus {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                if !status.success() {
                    eprintln!("{} exited with {status}:\n{}", self.log.display(), self.log_text());
                }
                return status;
            }
            assert!(Instant::now() < deadline, "{} still running after {timeout:?}", self.log.display());
            std::thread::sleep(Duration::from_millis(200));
        }
    }
}

impl Drop for Node {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `[fleet]` of a node: mutual TLS with its own certificate and the access rules of ops/config.
fn fleet_toml(mode: &str, endpoint_key: &str, endpoint: &str, certificate: &str, rules: &str) -> String {
    format!(
        "[fleet]\nname = \"{FLEET}\"\n[fleet.zenoh]\nmode = \"{mode}\"\n{endpoint_key} = [\"{endpoint}\"]\n\
         access_control = \"{}/config/{rules}\"\n[fleet.zenoh.tls]\nroot_ca_certificate = \"certs/ca.pem\"\n\
         certificate = \"certs/{certificate}.pem\"\nprivate_key = \"certs/{certificate}.key\"\n",
        env!("CARGO_MANIFEST_DIR")
    )
}

fn cloud_toml(network: &Network, min_new_frames: usize) -> String {
    let fleet = fleet_toml(
        "client",
        "connect",
        &format!("tls/{}:7447", network.router_for("cloud")),
        "cloud",
        "acl-cloud.json5",
    );
    format!(
        "{fleet}[cloud]\ndata_dir = \"cloud\"\nsigning_key = \"cloud/signing.key\"\n\
         [rounds]\nmin_new_frames = {min_new_frames}\n\
         [training]\ninput_height = 64\ninput_width = 64\nmax_epochs = 1\nbatch_size = 4\n"
    )
}

/// A robot's config: `id` on the wire, `certificate` in its TLS, its data in `data_dir`.
fn robot_toml(network: &Network, node: &str, id: &str, certificate: &str) -> String {
    let fleet = fleet_toml(
        "client",
        "connect",
        &format!("tls/{}:7447", network.router_for(node)),
        certificate,
        "acl-robot.json5",
    );
    format!(
        "{fleet}[robot]\nid = \"{id}\"\ndata_dir = \"{id}-{certificate}\"\nfloorplan = \"office/floorplan.ply\"\n\
         cloud_public_key = \"cloud/signing.key.pub\"\n\
         [segmentation]\ninput_height = 64\ninput_width = 64\n\
         [pseudolabel]\nevery_nth_frame = 8\n[outbox]\nresend_after_secs = 0.5\n"
    )
}

/// Frames waiting in a robot's outbox (`<seq>.cbor` files).
fn outbox_depth(dir: &Path) -> usize {
    fs::read_dir(dir.join("outbox"))
        .map(|entries| {
            entries.filter(|e| e.as_ref().is_ok_and(|e| e.path().extension().is_some_and(|x| x == "cbor"))).count()
        })
        .unwrap_or(0)
}

/// Scans per second over the robot's progress lines ("N scans: ...") logged between `from` and
/// `to` seconds of the day (UTC).
fn scan_rate(log: &str, from: f64, to: f64) -> Option<f64> {
    let points: Vec<(f64, f64)> = log
        .lines()
        .filter_map(|line| {
            let clock = line.get(11..26)?;
            let mut hms = clock.split(':').map(|p| p.parse::<f64>().ok());
            let seconds = hms.next()?? * 3600.0 + hms.next()?? * 60.0 + hms.next()??;
            let message = line.get(27..)?.trim_start().strip_prefix("INFO")?.trim_start();
            let scans: f64 = message.split(" scans:").next()?.parse().ok()?;
            Some((seconds, scans))
        })
        .filter(|(t, _)| (from..=to).contains(t))
        .collect();
    let (first, last) = (points.first()?, points.last()?);
    (last.0 > first.0).then(|| (last.1 - first.1) / (last.0 - first.0))
}

/// The logs of the nodes named, for a failing assertion's message.
fn node_logs(dir: &Path, names: &[&str]) -> String {
    names.iter().map(|n| format!("\n--- {n}:\n{}", fs::read_to_string(dir.join(n)).unwrap_or_default())).collect()
}

fn seconds_of_day() -> f64 {
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_secs_f64();
    now % 86_400.0
}

fn report(dir: &Path, name: &str) -> serde_json::Value {
    let path = dir.join(name);
    serde_json::from_str(&fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).unwrap()
}

#[test]
fn a_fleet_across_namespaces_survives_a_partition_router_and_cloud_kills_and_attacks() {
    if !runs_as_root("makes network namespaces") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let network = Network::create(&["cloud", "r1", "r2", "r3"]);

    // Two drives through one office, and certificates naming each node's address.
    sim_office(&d.join("office"), 2, SCANS);
    // The same office (same seed), a short drive: for the attackers and the last robot.
    sim_office(&d.join("short"), 1, 40);
    assert_eq!(
        fs::read(d.join("short/floorplan.ply")).unwrap(),
        fs::read(d.join("office/floorplan.ply")).unwrap(),
        "one building"
    );
    let certs = d.join("certs");
    let make_certs = format!("{}/tls/make-certs.sh", env!("CARGO_MANIFEST_DIR"));
    let san: Vec<String> = (0..4).map(|i| format!("IP:{}", router_address(i))).collect();
    let out =
        Command::new("bash").arg(&make_certs).arg(&certs).arg("router").env("SAN", san.join(",")).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    run("bash", &[&make_certs, certs.to_str().unwrap(), "cloud", "robot-1", "robot-2", "robot-3"]);

    let router_toml = fleet_toml("router", "listen", "tls/0.0.0.0:7447", "router", "acl-router.json5");
    fs::write(d.join("router.toml"), router_toml).unwrap();
    fs::write(d.join("cloud.toml"), cloud_toml(&network, 1_000_000)).unwrap();
    fs::write(d.join("robot-1.toml"), robot_toml(&network, "r1", "robot-1", "robot-1")).unwrap();
    fs::write(d.join("robot-2.toml"), robot_toml(&network, "r2", "robot-2", "robot-2")).unwrap();
    fs::write(d.join("robot-3.toml"), robot_toml(&network, "r3", "robot-3", "robot-3")).unwrap();
    // robot-1's certificate, claiming robot-2's id.
    fs::write(d.join("impostor.toml"), robot_toml(&network, "r3", "robot-2", "robot-1")).unwrap();

    let mut router = Node::start_in(&network, "router", d, "router", &["router", "--config", "router.toml"]);
    router.wait_for("routing fleet", Duration::from_secs(30));
    // Rounds off for now: training would take the robots' CPU (phase 5 trains).
    let mut cloud = Node::start_in(&network, "cloud", d, "cloud-1", &["cloud", "--config", "cloud.toml"]);
    cloud.wait_for("cloud running", Duration::from_secs(60));

    // `wait_secs`: how long the robot waits for the cloud's newest model before it drives.
    let edge = |node: &str, config: &str, log: &str, bag: &str, pace: &str, flush_secs: &str, wait_secs: &str| {
        let report = format!("{log}.json");
        Node::start_in(
            &network,
            node,
            d,
            log,
            &[
                "edge",
                "--config",
                config,
                "--bag",
                bag,
                "--pace",
                pace,
                "--flush-secs",
                flush_secs,
                "--wait-for-model-secs",
                wait_secs,
                "--report",
                &report,
            ],
        )
    };
    let mut robot_1 = edge("r1", "robot-1.toml", "robot-1", "office/drive-0", "recorded", "120", "0");
    let mut robot_2 = edge("r2", "robot-2.toml", "robot-2a", "office/drive-1", "recorded", "120", "0");
    // The first progress line: 100 or more of the mission's scans have come (at the recorded
    // pace a robot that falls behind drops scans, so fewer may have been localised).
    robot_1.wait_for(PROGRESS, Duration::from_secs(60));
    robot_2.wait_for(PROGRESS, Duration::from_secs(60));

    // 1. robot-1 cut off for 60 s; 2. meanwhile the router, then the cloud, die and come back.
    let robot_1_dir = d.join("robot-1-robot-1");
    let (depth_before, cut_at) = (outbox_depth(&robot_1_dir), seconds_of_day());
    network.set_link("r1", false);
    let partition_started = Instant::now();
    std::thread::sleep(Duration::from_secs(15));
    router.sigkill();
    std::thread::sleep(Duration::from_secs(3));
    let mut router = Node::start_in(&network, "router", d, "router-2", &["router", "--config", "router.toml"]);
    router.wait_for("routing fleet", Duration::from_secs(30));
    std::thread::sleep(Duration::from_secs(12));
    cloud.sigkill();
    std::thread::sleep(Duration::from_secs(3));
    let mut cloud = Node::start_in(&network, "cloud", d, "cloud-2", &["cloud", "--config", "cloud.toml"]);
    cloud.wait_for("cloud running", Duration::from_secs(60));
    std::thread::sleep(PARTITION.saturating_sub(partition_started.elapsed()));
    let (depth_cut_off, healed_at) = (outbox_depth(&robot_1_dir), seconds_of_day());
    network.set_link("r1", true);

    robot_1.finish(Duration::from_secs(300));
    robot_2.finish(Duration::from_secs(300));
    let rate = scan_rate(&fs::read_to_string(d.join("robot-1.log")).unwrap(), cut_at, healed_at);
    eprintln!(
        "robot-1 cut off for {PARTITION:?}: outbox {depth_before} -> {depth_cut_off} frames, {rate:?} scans/s meanwhile"
    );
    // The robot goes on while cut off: it labels and queues (its rate is a figure for
    // RELIABILITY.md, not asserted: it depends on what else shares the cores).
    assert!(
        depth_cut_off >= depth_before + 5,
        "the outbox did not grow while cut off: {depth_before} -> {depth_cut_off}"
    );
    let logs = |names: &[&str]| node_logs(d, names);
    for (name, log) in [("robot-1.json", "robot-1.log"), ("robot-2a.json", "robot-2a.log")] {
        let outbox = &report(d, name)["outbox"];
        assert_eq!(outbox["flushed"], true, "{name}: {outbox}{}", logs(&[log, "cloud-2.log", "router-2.log"]));
        assert_eq!(outbox["dead_letters"], 0, "{name}: {outbox}");
    }

    // 3. Attacks: an unenrolled certificate, and a fleet certificate speaking for another robot.
    for (config, log) in [("robot-3.toml", "robot-3"), ("impostor.toml", "impostor")] {
        let attacker = edge("r3", config, log, "short/drive-0", "fastest", "5", "0");
        attacker.finish(Duration::from_secs(120));
        let outbox = &report(d, &format!("{log}.json"))["outbox"];
        assert_eq!(outbox["flushed"], false, "{log}'s frames were acked: {outbox}");
    }

    // 4. robot-2 SIGKILLed mid-mission, then run again with the same data.
    let mut robot_2 = edge("r2", "robot-2.toml", "robot-2b", "office/drive-1", "fastest", "60", "0");
    robot_2.wait_for(PROGRESS, Duration::from_secs(120));
    robot_2.sigkill();
    let robot_2 = edge("r2", "robot-2.toml", "robot-2c", "short/drive-0", "fastest", "120", "0");
    robot_2.finish(Duration::from_secs(300));
    assert_eq!(report(d, "robot-2c.json")["outbox"]["flushed"], true);

    // 5. Rounds on: the restarted cloud finds the untrained frames; killed mid-round; again.
    cloud.sigterm();
    fs::write(d.join("cloud.toml"), cloud_toml(&network, 50)).unwrap();
    let mut cloud = Node::start_in(&network, "cloud", d, "cloud-3", &["cloud", "--config", "cloud.toml"]);
    cloud.wait_for(": training,", Duration::from_secs(60));
    std::thread::sleep(Duration::from_secs(1));
    cloud.sigkill();
    let mut cloud = Node::start_in(&network, "cloud", d, "cloud-4", &["cloud", "--config", "cloud.toml"]);
    cloud.wait_for(": version 1 from", Duration::from_secs(400));

    // 6. A robot that starts now runs the newest version (rounds off again, so it stays newest).
    cloud.sigterm();
    fs::write(d.join("cloud.toml"), cloud_toml(&network, 1_000_000)).unwrap();
    let mut cloud = Node::start_in(&network, "cloud", d, "cloud-5", &["cloud", "--config", "cloud.toml"]);
    cloud.wait_for("cloud running", Duration::from_secs(60));
    let robot_2 = edge("r2", "robot-2.toml", "robot-2d", "short/drive-0", "fastest", "60", "120");
    robot_2.finish(Duration::from_secs(300));
    let robot_2_end = report(d, "robot-2d.json");
    assert_eq!(robot_2_end["model_version"], 1, "{robot_2_end}{}", logs(&["robot-2d.log", "cloud-5.log"]));

    // 7. `planloc cloud rollback --to 1` with the cloud stopped: version 2 carries version 1's
    // weights, and a robot that ran version 1 takes it.
    cloud.sigterm();
    let out = Command::new(PLANLOC)
        .args(["cloud", "rollback", "--config", "cloud.toml", "--to", "1"])
        .current_dir(d)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "2");
    let mut cloud = Node::start_in(&network, "cloud", d, "cloud-6", &["cloud", "--config", "cloud.toml"]);
    cloud.wait_for("cloud running", Duration::from_secs(60));
    let robot_2 = edge("r2", "robot-2.toml", "robot-2e", "short/drive-0", "fastest", "60", "120");
    robot_2.finish(Duration::from_secs(300));
    let robot_2_end = report(d, "robot-2e.json");
    assert_eq!(robot_2_end["model_version"], 2, "{robot_2_end}{}", logs(&["robot-2e.log", "cloud-6.log"]));

    // 8. Restarted with nothing newer: it fetches the version it ran before, not its initial model.
    let robot_2 = edge("r2", "robot-2.toml", "robot-2f", "short/drive-0", "fastest", "60", "120");
    robot_2.finish(Duration::from_secs(300));
    cloud.sigterm();
    router.sigterm();
    let robot_2_end = report(d, "robot-2f.json");
    assert_eq!(robot_2_end["model_version"], 2, "{robot_2_end}{}", logs(&["robot-2f.log", "cloud-6.log"]));

    // Every frame: stored = produced, none twice, each robot's numbers without a hole but the
    // one a SIGKILL may skip.
    let store = planloc_cloud::DatasetStore::open(d.join("cloud/store"), u64::MAX).unwrap();
    let mut keys = Vec::new();
    for floorplan in store.floorplans() {
        keys.extend(store.frames(floorplan).iter().map(|f| f.key.clone()));
    }
    let unique: BTreeSet<_> = keys.iter().cloned().collect();
    assert_eq!(unique.len(), keys.len(), "a frame stored twice");
    let numbering = |name: &str| {
        let outbox = &report(d, name)["outbox"];
        (outbox["incarnation"].as_u64().unwrap(), outbox["next_seq"].as_u64().unwrap())
    };
    let genuine = [("robot-1", numbering("robot-1.json").0), ("robot-2", numbering("robot-2f.json").0)];
    let attackers: Vec<_> = keys.iter().filter(|k| !genuine.contains(&(k.robot.as_str(), k.incarnation))).collect();
    assert!(attackers.is_empty(), "frames of the unenrolled robot or the impostor were stored: {attackers:?}");
    for (robot, report_name, kills) in [("robot-1", "robot-1.json", 0), ("robot-2", "robot-2f.json", 1)] {
        let (incarnation, next_seq) = numbering(report_name);
        let produced = next_seq - 1;
        let stored: BTreeSet<u64> =
            keys.iter().filter(|k| k.robot == robot && k.incarnation == incarnation).map(|k| k.seq).collect();
        let missing: Vec<u64> = (1..=produced).filter(|s| !stored.contains(s)).collect();
        eprintln!("{robot}: {produced} frames numbered, {} stored, missing {missing:?}", stored.len());
        assert!(missing.len() <= kills, "{robot}: frames {missing:?} of 1..={produced} never stored");
        assert!(stored.iter().all(|s| *s <= produced), "{robot}: a stored number beyond {produced}");
    }
    // The registry: every version's signature and weights check out.
    let key = planloc_cloud::CloudKey::load(&d.join("cloud/signing.key")).unwrap();
    let registry = planloc_cloud::Registry::open(d.join("cloud/registry"), key, FLEET).unwrap();
    let versions: Vec<u64> = registry.entries().map(|e| e.manifest.version).collect();
    assert_eq!(versions, [1, 2], "one round trained, one rollback");
    registry.verify(1).unwrap();
    registry.verify(2).unwrap();
    assert_eq!(registry.entry(2).unwrap().rollback_of, Some(1));
    assert_eq!(registry.entry(2).unwrap().manifest.fleet, FLEET);
}

/// A tmpfs of `size` at `path`, unmounted on drop.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(path: &Path, size: &str) -> Tmpfs {
        fs::create_dir_all(path).unwrap();
        run("mount", &["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs", path.to_str().unwrap()]);
        Tmpfs(path.into())
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_full_disk_holds_frames_back_a_lost_key_stops_the_cloud_and_a_poison_frame_is_set_aside() {
    if !runs_as_root("mounts a tmpfs") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    sim_office(&d.join("office"), 1, 40);
    let disk = Tmpfs::mount(&d.join("disk"), "64m");
    let endpoint = planloc_config::session::free_loopback_endpoint().unwrap();
    fs::write(
        d.join("cloud.toml"),
        format!(
            "[fleet]\nname = \"faults\"\n[fleet.zenoh]\nlisten = [\"{endpoint}\"]\n\
             [cloud]\ndata_dir = \"disk/cloud\"\nsigning_key = \"keys/signing.key\"\n\
             [rounds]\nmin_new_frames = 30\n\
             [training]\ninput_height = 64\ninput_width = 64\nmax_epochs = 1\nbatch_size = 4\n"
        ),
    )
    .unwrap();
    fs::write(
        d.join("robot.toml"),
        format!(
            "[fleet]\nname = \"faults\"\n[fleet.zenoh]\nconnect = [\"{endpoint}\"]\n\
             [robot]\nid = \"robot-1\"\ndata_dir = \"robot-1\"\nfloorplan = \"office/floorplan.ply\"\n\
             cloud_public_key = \"keys/signing.key.pub\"\n\
             [segmentation]\ninput_height = 64\ninput_width = 64\n\
             [pseudolabel]\nevery_nth_frame = 1\n[outbox]\nresend_after_secs = 0.5\n\
             [tracking]\ninitial_pose = {}\n",
            // From the true start: searched for, the office's alike rooms can leave every scan
            // ambiguous (no pseudolabels, nothing to hold back) with a model from one epoch on
            // however many frames had arrived.
            initial_pose(&d.join("office"), 0)
        ),
    )
    .unwrap();
    let edge = |log: &str, flush_secs: &str, wait_secs: &str| {
        let report_name = format!("{log}.json");
        let args = [
            "edge",
            "--config",
            "robot.toml",
            "--bag",
            "office/drive-0",
            "--pace",
            "fastest",
            "--flush-secs",
            flush_secs,
            "--wait-for-model-secs",
            wait_secs,
            "--report",
            &report_name,
        ];
        let status = Node::start(None, d, log, &args).exit_status(Duration::from_secs(300));
        assert!(status.success(), "{log}: {status}");
        report(d, &report_name)
    };

    let mut cloud = Node::start(None, d, "cloud-1", &["cloud", "--config", "cloud.toml"]);
    cloud.wait_for("cloud running", Duration::from_secs(60));
    let first = edge("robot-a", "60", "0");
    assert_eq!(first["outbox"]["flushed"], true, "{first}");
    cloud.wait_for(": version 1 from", Duration::from_secs(300));

    // The disk fills (a file takes what is left): frames are not stored, so not acked, and the
    // robot keeps them.
    let filler = d.join("disk/filler");
    let _ = Command::new("dd").args(["if=/dev/zero", &format!("of={}", filler.display()), "bs=64k"]).output();
    let second = edge("robot-b", "5", "0");
    assert_eq!(second["outbox"]["flushed"], false, "frames were acked on a full disk: {second}");
    let held_back = second["outbox"]["depth"].as_u64().unwrap();
    assert!(held_back > 0);
    cloud.wait_for("not stored for now", Duration::from_secs(10));

    // Freed: the robot's next run delivers what was held back, and its own frames.
    fs::remove_file(&filler).unwrap();
    let third = edge("robot-c", "60", "0");
    assert_eq!(third["outbox"]["flushed"], true, "{third}");
    assert_eq!(third["outbox"]["dead_letters"], 0);
    cloud.sigterm();

    // Every frame the robot numbered is stored, once.
    let stats =
        Command::new(PLANLOC).args(["cloud", "stats", "--config", "cloud.toml"]).current_dir(d).output().unwrap();
    assert!(stats.status.success(), "{}", String::from_utf8_lossy(&stats.stderr));
    let stats: serde_json::Value = serde_json::from_slice(&stats.stdout).unwrap();
    let produced = third["outbox"]["next_seq"].as_u64().unwrap() - 1;
    let robots = stats["robots"].as_array().unwrap();
    assert_eq!(robots.len(), 1, "{stats}");
    assert_eq!(robots[0]["frames"].as_u64(), Some(produced), "{stats}");
    assert_eq!(robots[0]["highest_seq"].as_u64(), Some(produced), "{stats}");
    eprintln!("{produced} frames produced and stored; {held_back} held back while the disk was full");

    // The signing key is lost: the cloud refuses to start (its versions could not be signed
    // for again). Restored: it starts, and a robot still verifies its version.
    let key = d.join("keys/signing.key");
    fs::rename(&key, d.join("keys/signing.key.saved")).unwrap();
    let refused = Node::start(None, d, "cloud-2", &["cloud", "--config", "cloud.toml"]);
    let status = refused.exit_status(Duration::from_secs(60));
    assert!(!status.success());
    assert!(!key.exists(), "a new key was made behind the operator's back");
    let log = fs::read_to_string(d.join("cloud-2.log")).unwrap();
    assert!(log.contains("--new-signing-key"), "the error does not say what to do: {log}");
    fs::rename(d.join("keys/signing.key.saved"), &key).unwrap();
    let mut cloud = Node::start(None, d, "cloud-3", &["cloud", "--config", "cloud.toml"]);
    cloud.wait_for("cloud running", Duration::from_secs(60));

    // A poison frame waits first in the robot's outbox (PNGs that do not decode, as from a
    // broken camera driver): the cloud refuses it with its reason and goes on, the robot sets it
    // aside in dead-letter/ and delivers everything after it.
    let poison_seq = {
        use planloc_protocol::{Pose, PseudolabelFrame, WIRE_SCHEMA, encode};
        let mut outbox = planloc_edge::outbox::Outbox::open(&d.join("robot-1/outbox"), 1 << 30).unwrap();
        let incarnation = outbox.incarnation();
        let floorplan =
            planloc_protocol::FloorplanId::from_mesh_bytes(&fs::read(d.join("office/floorplan.ply")).unwrap());
        let pushed = outbox
            .push(|seq| {
                let poison = PseudolabelFrame {
                    schema: WIRE_SCHEMA,
                    robot: "robot-1".into(),
                    incarnation,
                    seq,
                    floorplan,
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
        match pushed {
            planloc_edge::outbox::Pushed::Queued { seq } => seq,
            other => panic!("the poison frame was not queued: {other:?}"),
        }
    };
    let fourth = edge("robot-d", "60", "120");
    let logs = |names: &[&str]| node_logs(d, names);
    assert!(
        fourth["model_version"].as_u64().is_some_and(|v| v >= 1),
        "no version verified: {fourth}{}",
        logs(&["robot-d.log", "cloud-3.log"])
    );
    assert_eq!(fourth["outbox"]["flushed"], true, "the outbox stalled behind the poison frame: {fourth}");
    assert_eq!(fourth["outbox"]["dead_letters"], 1, "{fourth}");
    let reason = fs::read_to_string(d.join(format!("robot-1/outbox/dead-letter/{poison_seq:020}.reason"))).unwrap();
    assert!(reason.contains("PNG"), "the refusal does not say why: {reason}");
    cloud.sigterm();
    let stats =
        Command::new(PLANLOC).args(["cloud", "stats", "--config", "cloud.toml"]).current_dir(d).output().unwrap();
    let stats: serde_json::Value = serde_json::from_slice(&stats.stdout).unwrap();
    let produced = fourth["outbox"]["next_seq"].as_u64().unwrap() - 1;
    assert_eq!(stats["robots"][0]["frames"].as_u64(), Some(produced - 1), "all but the poison frame: {stats}");
    eprintln!(
        "poison frame {poison_seq} refused ({}); {} frames stored after it",
        reason.trim(),
        produced - poison_seq
    );
    drop(disk);
}
