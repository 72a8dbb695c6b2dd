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
        vec!["router", "--help"],
        vec!["cloud", "--help"],
        vec!["cloud", "rollback", "--help"],
        vec!["cloud", "stats", "--help"],
        vec!["edge", "--help"],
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

/// A CPU-only build asked to train on the GPU says how to get one, before reading any data.
#[cfg(not(feature = "wgpu"))]
#[test]
fn train_on_wgpu_in_a_cpu_build_says_which_feature_is_missing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("w.plnw");
    let args = ["train", "--data", "/no/such/data", "--out", out.to_str().unwrap(), "--device", "wgpu"];
    let result = planloc(&args);
    assert_eq!(result.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(stderr.contains("--device") && stderr.contains("--features wgpu"), "{stderr}");
    let result = planloc(&["train", "--data", "/no/such/data", "--out", out.to_str().unwrap(), "--device", "tpu"]);
    assert_eq!(result.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&result.stderr).contains("cpu or wgpu"));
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

/// A small garage recording in `dir` (sim through the CLI), returning its floorplan and bag.
fn small_recording(dir: &std::path::Path, frames: &str) -> (String, String) {
    let out = dir.join("garage");
    let args =
        ["sim", "--style", "garage", "--seed", "5", "--frames", frames, "--image-size", "48x64", "--lidar", "16x360"];
    let result = planloc(&[&args[..], &["--out", out.to_str().unwrap()]].concat());
    assert!(result.status.success(), "{}", String::from_utf8_lossy(&result.stderr));
    let floorplan = out.join("floorplan.ply").to_str().unwrap().to_string();
    (floorplan, out.join("drive-0").to_str().unwrap().to_string())
}

#[test]
fn localise_with_a_model_writes_csv_bag_and_report_that_agree() {
    let dir = tempfile::tempdir().unwrap();
    let (floorplan, bag) = small_recording(dir.path(), "4");
    // An untrained network stands in for a trained one: the pipeline, not its accuracy.
    let weights = dir.path().join("w.bin");
    let config = planloc_model::FastScnnConfig::new().with_input_height(64).with_input_width(96);
    planloc_model::save(&config.init(&planloc_model::cpu_device()), &weights).unwrap();
    let (csv, out_bag, json) = (dir.path().join("poses.csv"), dir.path().join("poses-bag"), dir.path().join("r.json"));
    let tum = dir.path().join("poses.tum");
    let segmentation = format!("model:{}", weights.display());
    let result = planloc(&[
        "localise",
        "--floorplan",
        &floorplan,
        "--bag",
        &bag,
        "--segmentation",
        &segmentation,
        "--poses",
        csv.to_str().unwrap(),
        "--out-bag",
        out_bag.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
        "--tum",
        tum.to_str().unwrap(),
    ]);
    assert!(result.status.success(), "{}", String::from_utf8_lossy(&result.stderr));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(report["segmentation"], "model");
    assert_eq!(report["frames"], 4);
    assert!(report["segmentation_ms"]["median"].as_f64().unwrap() > 0.0, "{report}");

    // The CSV: a header and one row per scan, poses finite.
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some(
            "index,stamp_ns,x_m,y_m,z_m,qx,qy,qz,qw,state,inlier_share,rms_residual_mm,weakest_constraint,see_through_share,xy_error_mm,failure"
        )
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 4);
    // The bag: the same poses on /planloc/pose, in order.
    let reader = planloc_bag::BagReader::open(&out_bag).unwrap();
    let poses: Vec<planloc_bag::PoseStamped> =
        reader.read_topic("/planloc/pose").unwrap().map(|m| m.unwrap().message).collect();
    assert_eq!(poses.len(), rows.len());
    for (row, pose) in rows.iter().zip(&poses) {
        assert_eq!(row[1].parse::<u64>().unwrap(), pose.header.stamp.to_ns());
        let x: f64 = row[2].parse().unwrap();
        let qw: f64 = row[8].parse().unwrap();
        assert!(x.is_finite() && (x - pose.pose.position.x).abs() < 1e-9);
        assert!((qw - pose.pose.orientation.w).abs() < 1e-9);
        assert_eq!(pose.header.frame_id, "map");
    }
    // The viewer's scene: the plan as one TRIANGLE_LIST marker, and per scan the pose as tf
    // and the scan coloured by segmentation.
    let markers: Vec<planloc_bag::Marker> =
        reader.read_topic("/planloc/floorplan").unwrap().map(|m| m.unwrap().message).collect();
    let plan = planloc_edge::floorplan::Floorplan::load(std::path::Path::new(&floorplan)).unwrap();
    let plan_triangles = plan.index.mesh().triangles.len();
    assert_eq!(markers.len(), 1);
    assert_eq!(
        (markers[0].marker_type, markers[0].points.len()),
        (planloc_bag::Marker::TRIANGLE_LIST, 3 * plan_triangles)
    );
    let tfs: Vec<planloc_bag::TFMessage> = reader.read_topic("/tf").unwrap().map(|m| m.unwrap().message).collect();
    assert_eq!(tfs.len(), rows.len());
    for (tf, pose) in tfs.iter().zip(&poses) {
        assert_eq!(
            (tf.transforms[0].header.frame_id.as_str(), tf.transforms[0].child_frame_id.as_str()),
            ("map", "lidar")
        );
        assert_eq!(tf.transforms[0].transform.translation.x, pose.pose.position.x);
    }
    let scans: Vec<planloc_bag::PointCloud2> =
        reader.read_topic("/planloc/scan").unwrap().map(|m| m.unwrap().message).collect();
    assert_eq!(scans.len(), rows.len());
    let fields: Vec<&str> = scans[0].fields.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(fields, ["x", "y", "z", "rgb"]);
    // The network's labels over each camera's image, every scan.
    for camera in ["cam0", "cam1", "cam2"] {
        let overlays: Vec<planloc_bag::Image> =
            reader.read_topic(&format!("/planloc/{camera}/labels")).unwrap().map(|m| m.unwrap().message).collect();
        assert_eq!(overlays.len(), rows.len(), "{camera}");
        assert_eq!(overlays[0].encoding, "rgb8");
    }
    // rosbags reads every message with ROS 2 Humble's own definitions and writes back the same
    // bytes; the marker holds the plan's triangles.
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/python/read_bag.py");
    let python = std::process::Command::new("python3").arg(&script).arg(&out_bag).output().unwrap();
    assert!(
        python.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&python.stdout),
        String::from_utf8_lossy(&python.stderr)
    );
    let seen: serde_json::Value = serde_json::from_slice(&python.stdout).unwrap();
    assert_eq!(seen["rosbags"]["marker"]["points"], 3 * plan_triangles, "{seen}");
    // Python `mcap` finds every schema in ros2msg and every message in CDR.
    let files = seen["mcap"]["files"].as_array().unwrap();
    assert_eq!(files.len(), 1, "{seen}");
    let file = &seen["mcap"][files[0].as_str().unwrap()];
    assert_eq!(
        (file["schema_encodings"].clone(), file["message_encodings"].clone()),
        (serde_json::json!(["ros2msg"]), serde_json::json!(["cdr"])),
        "{seen}"
    );
    for (topic, _) in seen["rosbags"]["topics"].as_object().unwrap() {
        assert_eq!(seen["rosbags"]["topics"][topic]["reserialized_identical"], true, "{topic}");
    }
    // The TUM file: a comment, then `stamp_s x y z qx qy qz qw` a line, the CSV's poses.
    let text = std::fs::read_to_string(&tum).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("# timestamp tx ty tz qx qy qz qw"));
    let tum_rows: Vec<Vec<f64>> = lines.map(|l| l.split(' ').map(|v| v.parse().unwrap()).collect()).collect();
    assert_eq!(tum_rows.len(), rows.len());
    for (tum_row, row) in tum_rows.iter().zip(&rows) {
        assert_eq!(tum_row.len(), 8);
        assert!((tum_row[0] - row[1].parse::<f64>().unwrap() / 1e9).abs() < 1e-6, "{tum_row:?} {row:?}");
        for (column, csv_column) in (1..8).zip(2..9) {
            assert_eq!(tum_row[column], row[csv_column].parse::<f64>().unwrap());
        }
    }
}

/// A corrupt chunk in the middle of a bag stops reading there: the scans before it are
/// localised and written, and the exit status and the last line say the work is partial.
#[test]
fn a_bag_that_ends_early_is_partial_work_and_exits_1() {
    let dir = tempfile::tempdir().unwrap();
    let (floorplan, bag) = small_recording(dir.path(), "10");
    let file = std::path::Path::new(&bag).join("drive-0.mcap");
    let mut bytes = std::fs::read(&file).unwrap();
    let chunks = mcap::Summary::read(&bytes).unwrap().unwrap().chunk_indexes;
    assert!(chunks.len() >= 2, "{} chunks", chunks.len());
    let last = &chunks[chunks.len() - 1];
    for b in &mut bytes[last.chunk_start_offset as usize + 80..last.chunk_start_offset as usize + 200] {
        *b ^= 0x5a;
    }
    let corrupt = dir.path().join("corrupt.mcap");
    std::fs::write(&corrupt, &bytes).unwrap();
    let poses = dir.path().join("poses.csv");
    let result = planloc(&[
        "localise",
        "--floorplan",
        &floorplan,
        "--bag",
        corrupt.to_str().unwrap(),
        "--segmentation",
        "none",
        "--initial-pose",
        "gt",
        "--poses",
        poses.to_str().unwrap(),
    ]);
    assert_eq!(result.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(stderr.lines().last().unwrap_or_default().contains("partial"), "{stderr}");
    let written = std::fs::read_to_string(&poses).unwrap().lines().count() - 1;
    assert!(written > 0 && written < 10, "{written} poses written");
}

/// Logs into a pipe or a file carry no colour codes.
#[test]
fn logs_to_a_pipe_are_plain_text() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("garage");
    let result = planloc(&[
        "sim",
        "--style",
        "garage",
        "--seed",
        "5",
        "--frames",
        "2",
        "--image-size",
        "48x64",
        "--lidar",
        "16x360",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(result.status.success());
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(stderr.contains("INFO"), "{stderr}");
    assert!(!stderr.contains('\x1b'), "colour codes in a pipe: {stderr:?}");
}

#[test]
fn localise_refuses_a_broken_model_with_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let (floorplan, bag) = small_recording(dir.path(), "2");
    let weights = dir.path().join("broken.bin");
    std::fs::write(&weights, b"not weights").unwrap();
    let segmentation = format!("model:{}", weights.display());
    let result = planloc(&["localise", "--floorplan", &floorplan, "--bag", &bag, "--segmentation", &segmentation]);
    assert_eq!(result.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(stderr.contains("segmentation model") && stderr.contains("broken.bin"), "{stderr}");
    let result = planloc(&["localise", "--floorplan", &floorplan, "--bag", &bag, "--segmentation", "model:"]);
    assert_eq!(result.status.code(), Some(2));
}

#[test]
fn a_missing_file_is_one_line_that_names_it_and_its_cause_once() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nowhere.ply");
    let result = planloc(&["localise", "--floorplan", missing.to_str().unwrap(), "--bag", "nowhere"]);
    assert_eq!(result.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&result.stderr);
    let error = stderr.lines().find(|l| l.starts_with("error:")).unwrap_or_else(|| panic!("no error line: {stderr}"));
    assert!(error.contains("nowhere.ply"), "{error}");
    assert_eq!(error.matches("os error 2").count(), 1, "the cause is said twice: {error}");
}

#[test]
fn the_router_refuses_a_config_that_is_not_a_router() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("router.toml");
    std::fs::write(&config, "[fleet.zenoh]\nmode = \"peer\"\n").unwrap();
    let result = planloc(&["router", "--config", config.to_str().unwrap()]);
    assert_eq!(result.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(stderr.contains("fleet.zenoh.mode") && stderr.contains("router.toml"), "{stderr}");
    let result = planloc(&["config", "check", "--kind", "router", &config_file("router.toml")]);
    assert!(result.status.success(), "{}", String::from_utf8_lossy(&result.stderr));
}

#[test]
fn the_quick_demo_runs_the_whole_loop_and_writes_its_report() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let result = planloc(&["demo", "--quick", "--out", out.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(result.status.success(), "{stderr}");
    assert!(!stderr.contains("WARN Gossip") && !stderr.contains("Using ZID"), "Zenoh's start-up noise: {stderr}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    for building in ["garage", "office"] {
        for segmentation in ["none", "pretrained", "self_improving"] {
            let row = &report["buildings"][building][segmentation];
            assert!(row["scans"].as_u64().is_some_and(|n| n > 0), "{building} {segmentation}: {row}");
            assert_eq!(row["unnoticed_losses"], 0, "{building} {segmentation}: {row}");
        }
    }
    // Both robots ended on a version the cloud trained and pushed.
    for robot in report["robots"].as_array().unwrap() {
        let versions = robot["model_versions"].as_array().unwrap();
        assert!(versions.last().is_some_and(|v| v.as_u64().is_some_and(|v| v >= 1)), "{robot}");
    }
    // Rounds are named by building, not by floorplan hash.
    let rounds = report["rounds"].as_array().unwrap();
    let trained_on: Vec<&str> = rounds.iter().map(|r| r["trained_on"].as_str().unwrap()).collect();
    assert_eq!(trained_on, ["garage", "office"], "{}", report["rounds"]);
    for round in rounds {
        let hash = round["floorplan_id"].as_str().unwrap();
        assert!(!round["metrics"].to_string().contains(&hash[..12]), "a floorplan hash in {round}");
    }
    assert!(out.join("plot.png").is_file());
}

/// `planloc online --quick`: a mission at the recorded pace against a cloud learning online;
/// the robot ends on a version the cloud published during the drive, and every version it ran
/// is scored on the second drive.
#[test]
fn the_quick_online_experiment_learns_during_the_mission_and_scores_each_version() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("online");
    // 60 scans: 12 s of driving, time for the cloud to publish and the robot to take it on a
    // loaded machine.
    let result = planloc(&["online", "--quick", "--scans", "60", "--out", out.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(result.status.success(), "{stderr}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert!(report["online_steps"].as_u64().is_some_and(|n| n >= 1), "{report}");
    assert!(report["versions_published"].as_u64().is_some_and(|n| n >= 1), "{report}");
    let versions = report["versions"].as_array().unwrap();
    // The pretrained start, then at least one version taken while driving, in order.
    assert!(versions[0]["version"].is_null(), "{report}");
    assert!(versions.len() >= 2, "no version was taken during the mission: {report}");
    let taken: Vec<f64> = versions.iter().map(|v| v["taken_at_secs"].as_f64().unwrap()).collect();
    assert!(taken.windows(2).all(|w| w[0] <= w[1]), "{taken:?}");
    for version in versions {
        let miou = version["reference"]["miou_fov"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&miou), "{version}");
    }
}

/// `planloc paper --quick` runs every part of the paper bench and writes every table and plot
/// (numbers at this size mean nothing; the bench's are in BENCHMARKS.md).
#[test]
fn the_quick_paper_bench_writes_every_table_and_plot() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("paper");
    let result = planloc(&["paper", "--quick", "--seeds", "1", "--out", out.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(result.status.success(), "{stderr}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for heading in ["## Targets", "## Table 1", "## Table 3", "## Table 6", "## The loop over rounds", "## Plots"] {
        assert!(md.contains(heading), "no {heading:?} in report.md:\n{md}");
    }
    assert!(md.contains("| p95 | max | unnoticed scans |"), "Table 1 shows the tail and the unnoticed losses");
    for building in ["garage", "construction", "office"] {
        for method in ["none", "pretrained", "self_improved"] {
            assert!(md.contains(&format!("| paper | {building} | {method} |")), "Table 1 lacks {building} {method}");
        }
        for variant in ["default", "no_depth_filter", "no_slic"] {
            assert!(md.contains(&format!("| {building} | {variant} |")), "Table 3 lacks {building} {variant}");
        }
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let run = &report["runs"][0];
    assert!(run["failure"].is_null(), "{run}");
    for building in ["garage", "construction", "office"] {
        let miou = run["table_1"][building]["self_improved"]["miou_fov"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&miou), "{building}: {miou}");
    }
    assert_eq!(run["rounds"].as_array().unwrap().len(), 4, "the pretrained model and three rounds");
    for strategy in ["replay", "finetune"] {
        assert_eq!(run["table_6"][strategy].as_array().unwrap().len(), 4, "{strategy}: a row per stage");
    }
    for plot in ["table1-miou-paper.png", "table1-error-paper.png", "rounds-miou.png", "rounds-error.png"] {
        let image = image::open(out.join(plot)).unwrap_or_else(|e| panic!("{plot}: {e}"));
        assert!(image.width() >= 600 && image.height() >= 300, "{plot}");
        assert!(md.contains(plot), "report.md does not show {plot}");
    }
    assert!(!md.contains("Unfinished"), "every seed ran:\n{md}");
    // The finetuning sequence reads the poses the replay sequence's robot localised.
    assert!(stderr.contains("the poses localised by an earlier run"), "localised twice:\n{stderr}");
    // Run again with the same settings: the finished seed is taken as it was, not run again.
    let again = planloc(&["paper", "--quick", "--seeds", "1", "--out", out.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(again.status.success(), "{stderr}");
    assert!(stderr.contains("taken from"), "the seed ran again:\n{stderr}");
    let report_again: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report_again["runs"], report["runs"]);
}
