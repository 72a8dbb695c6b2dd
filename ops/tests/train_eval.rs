//! `planloc train` and `planloc eval` as a user runs them: datasets found by content, weights,
//! checkpoints and JSON reports with the figures named in the issue.

use std::path::Path;
use std::process::{Command, Output};

use image::{GrayImage, RgbImage};

fn planloc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_planloc")).args(args).output().expect("run planloc")
}

fn ok(args: &[&str]) -> Output {
    let out = planloc(args);
    assert!(out.status.success(), "planloc {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    out
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn s(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// A pseudolabel folder as `planloc pseudolabel` writes it: 4 frames of 64x96, the FOV the
/// left half, the ground truth the inverse of the pseudolabel.
fn write_pseudolabels(dir: &Path) {
    for sub in ["images", "labels", "fov", "gt"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
    }
    let (h, w) = (64u32, 96u32);
    let mut index = String::new();
    for k in 0..4u32 {
        let name = format!("{k:06}_cam0.png");
        RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 2) as u8, (y * 3) as u8, (k * 40) as u8]))
            .save(dir.join("images").join(&name))
            .unwrap();
        let label = |x: u32, y: u32| u8::from((x + k * 8) % 48 < 20 && y > 10);
        GrayImage::from_fn(w, h, |x, y| image::Luma([label(x, y)])).save(dir.join("labels").join(&name)).unwrap();
        GrayImage::from_fn(w, h, |x, y| image::Luma([1 - label(x, y)])).save(dir.join("gt").join(&name)).unwrap();
        GrayImage::from_fn(w, h, |x, _| image::Luma([if x < w / 2 { 255 } else { 0 }]))
            .save(dir.join("fov").join(&name))
            .unwrap();
        let record = serde_json::json!({
            "frame": k, "stamp_ns": 1000 + k, "camera": "cam0", "floorplan_id": "ef".repeat(32),
            "map_from_camera": {"translation_m": [0.0, 0.0, 0.0], "rotation_xyzw": [0.0, 0.0, 0.0, 1.0]},
            "image": format!("images/{name}"), "label": format!("labels/{name}"),
            "fov": format!("fov/{name}"), "gt_label": format!("gt/{name}"),
        });
        index.push_str(&format!("{record}\n"));
    }
    std::fs::write(dir.join("pseudolabels.jsonl"), index).unwrap();
}

#[test]
fn train_writes_weights_checkpoints_and_a_report_and_eval_scores_them() {
    let dir = tempfile::tempdir().unwrap();
    let sim = dir.path().join("source");
    ok(&["sim", "--style", "source", "--seed", "2", "--out", s(&sim), "--trajectories", "1", "--frames", "4"]
        .into_iter()
        .chain(["--image-size", "48x64", "--lidar", "4x90"])
        .collect::<Vec<_>>());
    let (weights, checkpoints, report) =
        (dir.path().join("w.plnw"), dir.path().join("ckpt"), dir.path().join("train.json"));
    let out = ok(&[
        "train",
        "--data",
        s(&sim),
        "--out",
        s(&weights),
        "--size",
        "64x96",
        "--epochs",
        "2",
        "--batch-size",
        "4",
        "--checkpoint-dir",
        s(&checkpoints),
        "--json",
        s(&report),
    ]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("trained 2 epochs"));
    let train = json(&report);
    assert_eq!(train["epochs"], 2);
    assert_eq!(train["stop"], "max-epochs");
    assert_eq!(train["frames"], 12, "4 frames x 3 cameras: {train}");
    assert_eq!(train["size"], serde_json::json!([64, 96]));
    assert_eq!(train["config"]["learning_rate"], 1e-4, "the pretraining rate by default");
    assert_eq!(train["history"].as_array().unwrap().len(), 2);
    assert!(train["final_train_loss"].as_f64().unwrap() > 0.0 && train["duration_secs"].as_f64().unwrap() > 0.0);
    assert_eq!(train["datasets"][0]["kind"], "sim-folder");
    for epoch in ["epoch-0001.plnw", "epoch-0002.plnw"] {
        assert!(checkpoints.join(epoch).is_file(), "{epoch}");
    }
    let model = planloc_model::load(&weights, &planloc_model::cpu_device()).unwrap();
    assert_eq!((model.config().input_height, model.config().input_width), (64, 96));

    // Evaluated on the same bag: whole-image figures; a bag has no field of view.
    let eval_report = dir.path().join("eval.json");
    ok(&["eval", "--model", s(&weights), "--data", s(&sim.join("drive-0")), "--json", s(&eval_report)]);
    let eval = json(&eval_report);
    let miou = eval["miou_full"].as_f64().unwrap();
    let iou = [eval["iou"]["background"].as_f64().unwrap(), eval["iou"]["foreground"].as_f64().unwrap()];
    assert!((miou - (iou[0] + iou[1]) / 2.0).abs() < 1e-12, "{eval}");
    assert!(eval["miou_fov"].is_null() && eval["fov_frames"] == 0);
    assert_eq!(eval["frames"], 12);

    // Adapting from those weights starts at the adaptation rate.
    let adapted = dir.path().join("adapted.plnw");
    let pseudo = dir.path().join("pseudo");
    write_pseudolabels(&pseudo);
    ok(&[
        "train",
        "--data",
        s(&pseudo),
        "--init",
        s(&weights),
        "--out",
        s(&adapted),
        "--epochs",
        "1",
        "--json",
        s(&report),
    ]);
    assert_eq!(json(&report)["config"]["learning_rate"], 1e-5);
    assert_eq!(json(&report)["size"], serde_json::json!([64, 96]), "the size of the --init weights");
}

#[test]
fn eval_on_a_pseudolabel_folder_scores_ground_truth_or_pseudolabels_inside_the_fov_too() {
    let dir = tempfile::tempdir().unwrap();
    let pseudo = dir.path().join("pseudo");
    write_pseudolabels(&pseudo);
    let weights = dir.path().join("w.plnw");
    let config = planloc_model::FastScnnConfig::new().with_input_height(64).with_input_width(96);
    planloc_model::save(&config.init(&planloc_model::cpu_device()), &weights).unwrap();
    let mut reports = Vec::new();
    for labels in ["auto", "gt", "pseudo"] {
        let report = dir.path().join(format!("{labels}.json"));
        ok(&["eval", "--model", s(&weights), "--data", s(&pseudo), "--labels", labels, "--json", s(&report)]);
        reports.push(json(&report));
    }
    assert_eq!(
        reports[0]["datasets"][0]["labels"], "ground-truth",
        "auto picks the ground truth when every frame has it"
    );
    assert_eq!(reports[0]["miou_full"], reports[1]["miou_full"]);
    assert_eq!(reports[2]["datasets"][0]["labels"], "pseudo");
    assert_ne!(reports[1]["miou_full"], reports[2]["miou_full"]);
    for r in &reports {
        assert_eq!(r["fov_frames"], 4);
        assert!(r["miou_fov"].as_f64().is_some() && r["iou_fov"]["foreground"].as_f64().is_some(), "{r}");
        assert_ne!(r["miou_fov"], r["miou_full"]);
    }
}

#[test]
fn bad_train_and_eval_arguments_fail_with_one_line_naming_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let out = planloc(&["train", "--data", "x", "--out", "w.plnw", "--size", "50x64"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("multiples of 32"));

    let missing = dir.path().join("no-such-set");
    let out = planloc(&["train", "--data", s(&missing), "--out", s(&dir.path().join("w.plnw")), "--size", "64x96"]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr}");
    assert!(stderr.contains("no-such-set"), "{stderr}");

    let not_weights = dir.path().join("w.plnw");
    std::fs::write(&not_weights, b"hello").unwrap();
    let out = planloc(&["eval", "--model", s(&not_weights), "--data", s(dir.path())]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("w.plnw"));
}

#[test]
fn train_and_eval_explain_their_flags() {
    for (command, flag) in
        [("train", "--init"), ("train", "--checkpoint-dir"), ("eval", "--labels"), ("eval", "--model")]
    {
        let out = ok(&[command, "--help"]);
        assert!(String::from_utf8_lossy(&out.stdout).contains(flag), "{command} --help lacks {flag}");
    }
}
