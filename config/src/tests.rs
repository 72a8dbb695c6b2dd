use super::*;
use std::path::Path;

fn example(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../ops/config").join(name)
}

fn parse_edge(text: &str) -> Result<EdgeConfig, ConfigError> {
    parse(text, Path::new("robot.toml"), Path::new("/nonexistent-base"))
}

fn parse_cloud(text: &str) -> Result<CloudConfig, ConfigError> {
    parse(text, Path::new("cloud.toml"), Path::new("/nonexistent-base"))
}

#[test]
fn the_example_files_load_and_hold_the_paper_defaults() {
    let cloud = load_cloud(&example("cloud.toml")).unwrap();
    assert_eq!(cloud.training, TrainingConfig::default());
    assert_eq!(cloud.continual, ContinualConfig::default());
    assert_eq!(cloud.online, OnlineLearningConfig::default());
    assert_eq!(cloud.fleet.zenoh.listen, vec!["tcp/127.0.0.1:7447".to_string()]);
    for (file, id) in [("robot-1.toml", "robot-1"), ("robot-2.toml", "robot-2")] {
        let robot = load_edge(&example(file)).unwrap();
        assert_eq!(robot.robot.id, id);
        assert_eq!(robot.icp, IcpConfig::default());
        assert_eq!(robot.pseudolabel, PseudolabelConfig::default());
        assert_eq!(robot.fleet.zenoh.connect, cloud.fleet.zenoh.listen, "robots connect to the cloud");
        assert!(robot.robot.data_dir.is_absolute(), "paths are resolved against the file's folder");
    }
}

#[test]
fn an_empty_file_gives_the_paper_values() {
    let edge = parse_edge("").unwrap();
    assert_eq!(edge.icp.min_points, 500);
    assert_eq!(edge.icp.trimmed_ratio, 0.8);
    assert_eq!(edge.icp.max_normal_angle_rad, 1.5);
    assert_eq!(edge.icp.dof, Dof::Six);
    assert_eq!(edge.pseudolabel.distance_threshold_m, 0.1);
    assert_eq!(edge.pseudolabel.superpixels, 400);
    assert!(!edge.fleet.zenoh.multicast_scouting);
    let cloud = parse_cloud("").unwrap();
    assert_eq!(cloud.training.batch_size, 10);
    assert_eq!(cloud.continual.strategy, Strategy::Replay);
    assert_eq!(cloud.continual.replay_fraction, 0.1);
}

#[test]
fn defaults_survive_a_toml_round_trip() {
    let text = toml::to_string(&EdgeConfig::default()).unwrap();
    assert_eq!(parse_edge(&text).unwrap().icp, IcpConfig::default());
    let text = toml::to_string(&CloudConfig::default()).unwrap();
    assert_eq!(parse_cloud(&text).unwrap().continual, ContinualConfig::default());
}

#[test]
fn an_unknown_key_is_an_error_naming_the_key_and_file() {
    let err = parse_edge("[icp]\nmin_pionts = 3\n").unwrap_err().to_string();
    assert!(err.contains("robot.toml"), "{err}");
    assert!(err.contains("min_pionts"), "{err}");
    let err = parse_cloud("[clod]\ndata_dir = \"x\"\n").unwrap_err().to_string();
    assert!(err.contains("clod") && err.contains("cloud.toml"), "{err}");
}

#[test]
fn the_training_device_is_cpu_or_wgpu() {
    assert_eq!(parse_cloud("").unwrap().training.device, TrainingDevice::Cpu);
    assert_eq!(parse_cloud("[training]\ndevice = \"wgpu\"\n").unwrap().training.device, TrainingDevice::Wgpu);
    let err = parse_cloud("[training]\ndevice = \"tpu\"\n").unwrap_err().to_string();
    assert!(err.contains("line 2 in [training]") && err.contains("tpu") && err.contains("wgpu"), "{err}");
    assert_eq!("wgpu".parse::<TrainingDevice>(), Ok(TrainingDevice::Wgpu));
    assert!("gpu".parse::<TrainingDevice>().unwrap_err().contains("cpu or wgpu"));
}

#[test]
fn a_toml_error_is_one_line_that_names_the_line_the_table_and_the_key() {
    let text = "[robot]\nid = \"r1\"\n\n[icp]\ntrimmed_ratio = 0.8\nnormal_neighbours = \"ten\"\n";
    let err = parse_edge(text).unwrap_err().to_string();
    assert!(!err.contains('\n'), "{err}");
    assert!(err.contains("robot.toml") && err.contains("line 6 in [icp]"), "{err}");
    assert!(err.contains("normal_neighbours = \"ten\""), "{err}");
    assert!(err.contains("invalid type"), "{err}");
    let err = parse_edge("[icp]\nmin_pionts = 3\n").unwrap_err().to_string();
    assert!(err.contains("line 2 in [icp]") && err.contains("unknown field `min_pionts`"), "{err}");
}

#[test]
fn invalid_values_say_what_is_wrong() {
    let cases: &[(&str, &str)] = &[
        ("[pseudolabel]\ndistance_threshold_m = -0.1\n", "pseudolabel.distance_threshold_m"),
        ("[icp]\ntrimmed_ratio = 1.5\n", "icp.trimmed_ratio"),
        ("[fleet]\nname = \"\"\n", "fleet.name"),
        ("[robot]\nid = \"a/b\"\n", "robot.id"),
        ("[fleet.zenoh]\nmode = \"client\"\n", "fleet.zenoh.connect"),
        ("[fleet.zenoh]\nconnect = [\"udp/1.2.3.4:1\"]\n", "fleet.zenoh.connect"),
        ("[fleet.zenoh]\nconnect = [\"tls/127.0.0.1:7447\"]\n", "fleet.zenoh.tls"),
        ("[segmentation]\ninput_height = 100\ninput_width = 128\n", "segmentation.input_height"),
        ("[segmentation]\ninput_width = 128\n", "segmentation.input_height"),
        ("[icp]\nnormal_neighbours = 1000000000\n", "icp.normal_neighbours"),
        ("[icp]\nmax_iterations = 18446744073709551615\n", "icp.max_iterations"),
        (
            "[sensors]\ncameras = [\"cam0\", \"a-camera-name-of-sixty-five-characters-is-one-too-long-for-the-wire\"]\n",
            "sensors.cameras",
        ),
        ("[sensors]\ncameras = [\"cam0\", { name = \"cam0\", image = \"/other\" }]\n", "sensors.cameras"),
        ("[sensors]\ncameras = [{ name = \"c\", image = \"no-slash\" }]\n", "sensors.cameras (c: image)"),
        ("[sensors]\nbase_frame = \"/base_link\"\n", "sensors.base_frame"),
        ("[sensors.lidar]\nmin_range_m = 5.0\nmax_range_m = 2.0\n", "sensors.lidar.max_range_m"),
        ("[sensors.lidar]\nbody_box = { min = [0, 0, 0], max = [1, -1, 1] }\n", "sensors.lidar.body_box"),
    ];
    for (text, key) in cases {
        match parse_edge(text) {
            Err(ConfigError::Invalid { key: got, reason, .. }) => assert_eq!(&got, key, "{text}: {reason}"),
            other => panic!("{text}: expected Invalid for {key}, got {other:?}"),
        }
    }
    match parse_cloud("[continual]\nstrategy = \"forget-everything\"\n") {
        Err(ConfigError::Parse { message, .. }) => assert!(message.contains("forget-everything"), "{message}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn access_rules_need_tls_and_an_existing_file() {
    let rules = Path::new(env!("CARGO_MANIFEST_DIR")).join("../ops/config/acl-robot.json5");
    let text = format!("[fleet.zenoh]\naccess_control = {:?}\n", rules.display().to_string());
    match parse_edge(&text) {
        Err(ConfigError::Invalid { key, reason, .. }) => {
            assert_eq!(key, "fleet.zenoh.access_control");
            assert!(reason.contains("fleet.zenoh.tls"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
    // Access rules with a peer that has no certificate: TLS that does not ask for one, or a
    // plain TCP endpoint.
    let file = format!("{:?}", rules.display().to_string());
    let tls = format!("[fleet.zenoh.tls]\nroot_ca_certificate = {file}\ncertificate = {file}\nprivate_key = {file}\n");
    let secure = format!("[fleet.zenoh]\nlisten = [\"tls/127.0.0.1:7447\"]\naccess_control = {file}\n{tls}");
    assert!(parse_edge(&secure).is_ok(), "{secure}");
    for (text, key) in [
        (format!("{secure}mutual = false\n"), "fleet.zenoh.tls.mutual"),
        (secure.replace("[\"tls/127.0.0.1:7447\"]", "[\"tls/127.0.0.1:7447\", \"tcp/127.0.0.1:7448\"]"), "fleet.zenoh"),
    ] {
        match parse_edge(&text) {
            Err(ConfigError::Invalid { key: got, .. }) => assert_eq!(got, key, "{text}"),
            other => panic!("{text}: {other:?}"),
        }
    }
    match parse_edge("[fleet.zenoh]\naccess_control = \"no-such-rules.json5\"\n") {
        Err(ConfigError::MissingFile { key, .. }) => assert_eq!(key, "fleet.zenoh.access_control"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_missing_file_is_named() {
    match parse_edge("[robot]\nfloorplan = \"no-such-plan.ply\"\n") {
        Err(ConfigError::MissingFile { key, file, .. }) => {
            assert_eq!(key, "robot.floorplan");
            assert_eq!(file, Path::new("/nonexistent-base/no-such-plan.ply"));
        }
        other => panic!("{other:?}"),
    }
    let err = load_edge(Path::new("/no/such/robot.toml")).unwrap_err().to_string();
    assert!(err.contains("/no/such/robot.toml"), "{err}");
}

// The commented defaults files of `planloc config defaults` (config/defaults/*.toml).

use serde::Serialize;
use std::collections::BTreeSet;

/// Each defaults file parses to exactly the config's `Default` (paths resolved the same way).
fn assert_parses_to_default<T>(name: &str, text: &str)
where
    T: Default + DeserializeOwned + Validate + ResolvePaths + PartialEq + std::fmt::Debug,
{
    let base = Path::new("/nonexistent-base");
    let mut expected = T::default();
    expected.resolve_paths(base);
    let parsed: T = parse(text, Path::new(name), base).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(parsed, expected, "{name} does not hold the defaults");
}

#[test]
fn each_defaults_file_parses_to_the_default_config() {
    assert_parses_to_default::<EdgeConfig>("edge.toml", EDGE_DEFAULTS_TOML);
    assert_parses_to_default::<CloudConfig>("cloud.toml", CLOUD_DEFAULTS_TOML);
    assert_parses_to_default::<RouterConfig>("router.toml", ROUTER_DEFAULTS_TOML);
}

/// The dotted path of every key in `table`, tables included: `fleet`, `fleet.zenoh`,
/// `fleet.zenoh.mode`, ...
fn dotted_keys(table: &toml::Table) -> BTreeSet<String> {
    fn walk(table: &toml::Table, prefix: &str, keys: &mut BTreeSet<String>) {
        for (key, value) in table {
            let path = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
            if let toml::Value::Table(inner) = value {
                walk(inner, &path, keys);
            }
            keys.insert(path);
        }
    }
    let mut keys = BTreeSet::new();
    walk(table, "", &mut keys);
    keys
}

/// The dotted keys of `config` written as TOML (an option that is `None` is left out).
fn keys_of<T: Serialize>(config: &T) -> BTreeSet<String> {
    dotted_keys(&toml::to_string(config).unwrap().parse().unwrap())
}

/// Those of `expected` that `text` (TOML) lacks.
fn keys_missing(expected: &BTreeSet<String>, text: &str) -> Vec<String> {
    let table: toml::Table = text.parse().unwrap_or_else(|e| panic!("{e}\n{text}"));
    expected.difference(&dotted_keys(&table)).cloned().collect()
}

/// The file with its commented-out examples switched on: a comment line whose text is TOML on
/// its own (`# key = value`, `# [table]`) becomes that text; prose stays a comment.
fn uncomment(text: &str) -> String {
    let is_toml = |rest: &str| rest.parse::<toml::Table>().is_ok_and(|table| !table.is_empty());
    let lines: Vec<&str> = text
        .lines()
        .map(|line| match line.strip_prefix("# ") {
            Some(rest) if is_toml(rest) => rest,
            _ => line,
        })
        .collect();
    lines.join("\n")
}

/// Every key of the default config is in the file, and with its examples uncommented the file
/// has every key of `full` (a config with every option set) and still reads as a `T`.
fn assert_holds_every_key<T: Serialize + DeserializeOwned + Default>(name: &str, text: &str, full: &T) {
    assert!(keys_of(full).is_superset(&keys_of(&T::default())), "{name}: the reference lacks keys");
    assert_eq!(keys_missing(&keys_of(&T::default()), text), Vec::<String>::new(), "{name} leaves these keys out");
    let uncommented = uncomment(text);
    if let Err(e) = toml::from_str::<T>(&uncommented) {
        panic!("{name} with its examples uncommented: {e}\n{uncommented}");
    }
    assert_eq!(
        keys_missing(&keys_of(full), &uncommented),
        Vec::<String>::new(),
        "{name} leaves these optional keys out, even commented"
    );
}

/// `fleet` with TLS and access rules.
fn fleet_with_every_option(mut fleet: FleetConfig) -> FleetConfig {
    fleet.zenoh.tls = Some(TlsConfig {
        root_ca_certificate: "ca.pem".into(),
        certificate: "node.pem".into(),
        private_key: "node.key".into(),
        mutual: true,
    });
    fleet.zenoh.access_control = Some("acl.json5".into());
    fleet
}

fn edge_with_every_option() -> EdgeConfig {
    let mut edge = EdgeConfig::default();
    edge.fleet = fleet_with_every_option(edge.fleet);
    edge.robot.floorplan = Some("floorplan.ply".into());
    edge.robot.cloud_public_key = Some("signing.key.pub".into());
    edge.segmentation.initial_model = Some("pretrained.plnw".into());
    edge.tracking.initial_pose = Some([1.0, 2.0, 0.0, 90.0]);
    edge
}

fn cloud_with_every_option() -> CloudConfig {
    let mut cloud = CloudConfig::default();
    cloud.fleet = fleet_with_every_option(cloud.fleet);
    cloud.cloud.initial_model = Some("pretrained.plnw".into());
    cloud
}

fn router_with_every_option() -> RouterConfig {
    let mut router = RouterConfig::default();
    router.fleet = fleet_with_every_option(router.fleet);
    router
}

#[test]
fn each_defaults_file_holds_every_key_and_every_optional_key_commented_out() {
    assert_holds_every_key("edge.toml", EDGE_DEFAULTS_TOML, &edge_with_every_option());
    assert_holds_every_key("cloud.toml", CLOUD_DEFAULTS_TOML, &cloud_with_every_option());
    assert_holds_every_key("router.toml", ROUTER_DEFAULTS_TOML, &router_with_every_option());
}

#[test]
fn the_key_check_notices_a_key_or_an_optional_key_left_out() {
    let without_key = EDGE_DEFAULTS_TOML.replace("min_direction_weight = 30.0\n", "");
    let without_option = EDGE_DEFAULTS_TOML.replace("# mutual = true\n", "");
    assert!(without_key != EDGE_DEFAULTS_TOML && without_option != EDGE_DEFAULTS_TOML);
    assert_eq!(keys_missing(&keys_of(&EdgeConfig::default()), &without_key), ["icp.min_direction_weight"]);
    assert_eq!(keys_missing(&keys_of(&EdgeConfig::default()), &without_option), Vec::<String>::new());
    assert_eq!(
        keys_missing(&keys_of(&edge_with_every_option()), &uncomment(&without_option)),
        ["fleet.zenoh.tls.mutual"]
    );
    // Prose stays a comment; an example, table header included, is switched on.
    assert_eq!(
        uncomment("# Off: no TLS.\n# [fleet.zenoh.tls]\n# mutual = true"),
        "# Off: no TLS.\n[fleet.zenoh.tls]\nmutual = true"
    );
}

#[test]
fn a_real_robots_sensors_are_described_by_name_or_by_table() {
    let text = r#"
[sensors]
lidar_points = "/ouster/points"
cameras = [
    { name = "camera/color", image = "/camera/color/image_raw/compressed", camera_info = "/camera/color/camera_info" },
    { name = "left/color" },
    "right",
]
base_frame = "base_link"
[sensors.lidar]
min_range_m = 0.3
body_box = { min = [-0.5, -0.3, -0.6], max = [0.2, 0.3, 0.1] }
"#;
    let config = parse_edge(text).unwrap();
    let cameras = &config.sensors.cameras;
    assert_eq!(cameras[0].name, "camera/color");
    assert_eq!(cameras[0].image, "/camera/color/image_raw/compressed");
    assert_eq!(cameras[0].camera_info, "/camera/color/camera_info");
    // Topics left out follow the name.
    assert_eq!(cameras[1], CameraTopics::named("left/color"));
    assert_eq!(cameras[1].image, "/left/color/image_raw");
    assert_eq!(cameras[2].camera_info, "/right/camera_info");
    assert_eq!(config.sensors.base_frame, "base_link");
    assert_eq!(config.sensors.lidar.body_box.unwrap().max, [0.2, 0.3, 0.1]);
    // A misspelt key in a camera table is named.
    let err = parse_edge("[sensors]\ncameras = [{ name = \"c\", imgae = \"/c\" }]\n").unwrap_err().to_string();
    assert!(err.contains("unknown field `imgae`"), "{err}");
}
