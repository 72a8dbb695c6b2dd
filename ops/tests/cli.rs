//! The command line as a user meets it: help, version, exit codes, one-line errors.

use std::process::{Command, Output};

fn planloc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_planloc")).args(args).output().expect("run planloc")
}

fn config_file(name: &str) -> String {
    format!("{}/config/{name}", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn version_and_help_succeed_for_every_subcommand() {
    let out = planloc(&["--version"]);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("planloc "));
    for args in [
        vec!["--help"],
        vec!["config", "--help"],
        vec!["config", "check", "--help"],
        vec!["config", "defaults", "--help"],
        vec!["config", "floorplan-id", "--help"],
    ] {
        let out = planloc(&args);
        assert!(out.status.success(), "{args:?}");
        assert!(String::from_utf8_lossy(&out.stdout).contains("Usage:"), "{args:?}");
    }
}

#[test]
fn bad_arguments_exit_2_with_one_line() {
    for args in
        [vec!["--no-such-flag"], vec!["no-such-command"], vec!["config", "check", "--kind", "toaster", "x.toml"]]
    {
        let out = planloc(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(stderr.trim_end().lines().count(), 1, "{args:?}: {stderr}");
        assert!(stderr.starts_with("error:"), "{stderr}");
    }
}

#[test]
fn config_check_accepts_the_examples_and_names_a_bad_key() {
    for (kind, file) in [("cloud", "cloud.toml"), ("edge", "robot-1.toml"), ("edge", "robot-2.toml")] {
        let out = planloc(&["config", "check", "--kind", kind, &config_file(file)]);
        assert!(out.status.success(), "{file}: {}", String::from_utf8_lossy(&out.stderr));
    }
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("robot.toml");
    std::fs::write(&bad, "[icp]\nmin_pionts = 3\n").unwrap();
    let out = planloc(&["config", "check", "--kind", "edge", bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("min_pionts") && stderr.contains("robot.toml"), "{stderr}");
}

#[test]
fn the_defaults_printed_are_a_valid_config() {
    let dir = tempfile::tempdir().unwrap();
    for kind in ["edge", "cloud"] {
        let out = planloc(&["config", "defaults", kind]);
        assert!(out.status.success());
        let file = dir.path().join(format!("{kind}.toml"));
        std::fs::write(&file, &out.stdout).unwrap();
        let check = planloc(&["config", "check", "--kind", kind, file.to_str().unwrap()]);
        assert!(check.status.success(), "{}", String::from_utf8_lossy(&check.stderr));
    }
}

#[test]
fn floorplan_id_is_the_sha256_of_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = dir.path().join("plan.ply");
    std::fs::write(&mesh, b"").unwrap();
    let out = planloc(&["config", "floorplan-id", mesh.to_str().unwrap()]);
    assert!(out.status.success());
    assert_eq!(
        String::from_utf8_lossy(&out.stdout).trim(),
        "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
    );
    let out = planloc(&["config", "floorplan-id", "/no/such/mesh.ply"]);
    assert_eq!(out.status.code(), Some(1));
}

#[test]
fn sim_refuses_bad_flags_with_exit_code_2() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    for (args, needle) in [
        (vec!["sim", "--style", "castle", "--out", out], "castle"),
        (vec!["sim", "--style", "garage", "--frames", "0", "--out", out], "--frames"),
        (vec!["sim", "--style", "garage", "--image-size", "0x64", "--out", out], "--image-size"),
        (vec!["sim", "--style", "garage", "--lidar", "16", "--out", out], "--lidar"),
        (vec!["sim", "--style", "garage"], "--out"),
    ] {
        let result = planloc(&args);
        assert_eq!(result.status.code(), Some(2), "{args:?}");
        let stderr = String::from_utf8_lossy(&result.stderr);
        assert_eq!(stderr.trim_end().lines().count(), 1, "{args:?}: {stderr}");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
    }
}

#[test]
fn sim_writes_a_floorplan_world_and_bags() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("garage");
    let args = [
        "sim",
        "--style",
        "garage",
        "--seed",
        "3",
        "--trajectories",
        "2",
        "--frames",
        "2",
        "--image-size",
        "24x32",
        "--lidar",
        "8x64",
        "--out",
        out.to_str().unwrap(),
    ];
    let result = planloc(&args);
    assert!(result.status.success(), "{}", String::from_utf8_lossy(&result.stderr));
    let world: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("world.json")).unwrap()).unwrap();
    assert_eq!(world["config"]["style"], "garage");
    assert_eq!(world["trajectories"].as_array().unwrap().len(), 2);
    for drive in ["drive-0", "drive-1"] {
        assert!(out.join(drive).join(format!("{drive}.mcap")).is_file());
        assert!(out.join(drive).join("metadata.yaml").is_file());
    }
    let id = planloc(&["config", "floorplan-id", out.join("floorplan.ply").to_str().unwrap()]);
    assert_eq!(String::from_utf8_lossy(&id.stdout).trim(), world["floorplan_id"]);
    // Running again into the same folder replaces the earlier bags.
    assert!(planloc(&args).status.success());
}
