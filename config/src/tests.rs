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
fn invalid_values_say_what_is_wrong() {
    let cases: &[(&str, &str)] = &[
        ("[pseudolabel]\ndistance_threshold_m = -0.1\n", "pseudolabel.distance_threshold_m"),
        ("[icp]\ntrimmed_ratio = 1.5\n", "icp.trimmed_ratio"),
        ("[fleet]\nname = \"\"\n", "fleet.name"),
        ("[robot]\nid = \"a/b\"\n", "robot.id"),
        ("[fleet.zenoh]\nmode = \"client\"\n", "fleet.zenoh.connect"),
        ("[fleet.zenoh]\nconnect = [\"udp/1.2.3.4:1\"]\n", "fleet.zenoh.connect"),
        ("[fleet.zenoh]\nconnect = [\"tls/127.0.0.1:7447\"]\n", "fleet.zenoh.tls"),
        ("[segmentation]\ninput_height = 100\n", "segmentation.input_height"),
        ("[icp]\nnormal_neighbours = 1000000000\n", "icp.normal_neighbours"),
        ("[icp]\nmax_iterations = 18446744073709551615\n", "icp.max_iterations"),
        (
            "[sensors]\ncameras = [\"cam0\", \"a-camera-name-of-sixty-five-characters-is-one-too-long-for-the-wire\"]\n",
            "sensors.cameras",
        ),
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
