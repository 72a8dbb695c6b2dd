//! `planloc pseudolabel` as a user meets it: the output folder's layout, the report, and the three
//! pose sources agreeing.

use planloc_protocol::{LabelMask, Pose};
use std::path::Path;
use std::process::{Command, Output};

fn planloc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_planloc")).args(args).output().expect("run planloc")
}

fn ok(out: Output) -> Output {
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    out
}

fn report(dir: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(dir.join("report.json")).unwrap()).unwrap()
}

#[test]
fn pseudolabel_writes_image_label_pairs_a_jsonl_index_and_a_report() {
    let dir = tempfile::tempdir().unwrap();
    let world = dir.path().join("garage");
    let sim = ["sim", "--style", "garage", "--realism", "easy", "--seed", "5", "--frames", "6", "--trajectories", "1"];
    ok(planloc(
        &[&sim[..], &["--image-size", "48x64", "--lidar", "16x360", "--out", world.to_str().unwrap()]].concat(),
    ));
    let (floorplan, bag) = (world.join("floorplan.ply"), world.join("drive-0"));
    let (floorplan, bag) = (floorplan.to_str().unwrap(), bag.to_str().unwrap());
    let out = dir.path().join("labels-gt");
    ok(planloc(&[
        "pseudolabel",
        "--floorplan",
        floorplan,
        "--bag",
        bag,
        "--out",
        out.to_str().unwrap(),
        "--every",
        "2",
    ]));

    // Scans 0, 2 and 4, three cameras each.
    let report = report(&out);
    assert_eq!(report["frames"], 3, "{report}");
    assert_eq!(report["images"], 9, "{report}");
    assert!(report["pseudolabel_miou"].as_f64().unwrap() > 0.5, "{report}");
    assert!(report["coverage"].as_f64().unwrap() > 0.2, "{report}");
    assert!(report["ms_per_frame"]["median"].as_f64().unwrap() > 0.0, "{report}");

    let jsonl = std::fs::read_to_string(out.join("pseudolabels.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = jsonl.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 9);
    let id = planloc_protocol::FloorplanId::from_mesh_bytes(&std::fs::read(floorplan).unwrap());
    for line in &lines {
        assert_eq!(line["floorplan_id"], id.as_str());
        let frame = line["frame"].as_u64().unwrap();
        let camera = line["camera"].as_str().unwrap();
        assert!(frame % 2 == 0 && line["stamp_ns"].as_u64().unwrap() > 0);
        assert_eq!(line["image"], format!("images/{frame:06}_{camera}.png"));
        let pose: Pose = serde_json::from_value(line["map_from_camera"].clone()).unwrap();
        assert!(pose.to_isometry().is_some());
        let png = |key: &str| std::fs::read(out.join(line[key].as_str().unwrap())).unwrap();
        assert_eq!(&png("image")[1..4], b"PNG");
        let labels = LabelMask::from_png(&png("label")).unwrap();
        assert_eq!((labels.width(), labels.height()), (64, 48));
        let fov = LabelMask::from_png(&png("fov")).unwrap();
        assert!(fov.labels().iter().all(|&v| v == 0 || v == 255));
        assert!(fov.labels().contains(&255));
        let gt = LabelMask::from_png(&png("gt_label")).unwrap();
        assert_eq!(gt.labels().len(), labels.labels().len());
        // What a viewer shows: background black, foreground white, ignore grey (not 0/1 grey).
        for (key, mask) in [("label", &labels), ("gt_label", &gt)] {
            let shown = image::load_from_memory(&png(key)).unwrap().into_rgb8();
            for (pixel, label) in shown.pixels().zip(mask.labels()) {
                let expected = match *label {
                    LabelMask::BACKGROUND => [0, 0, 0],
                    LabelMask::FOREGROUND => [255, 255, 255],
                    _ => [128, 128, 128],
                };
                assert_eq!(pixel.0, expected, "{key} of {line}");
            }
        }
    }
    let note = std::fs::read_to_string(out.join("LABELS.md")).unwrap();
    assert!(note.contains("255 ignore"), "{note}");

    // Poses from a localisation CSV, and localising in the same run, label the same scans the
    // same way, and nearly as the ground-truth poses do (both localise without segmentation,
    // from the first ground-truth pose: this garage is symmetric, so a search leaves the first
    // scans ambiguous, and flagged poses label nothing).
    let csv = dir.path().join("poses.csv");
    let localise = ["localise", "--floorplan", floorplan, "--bag", bag, "--initial-pose", "gt"];
    ok(planloc(&[&localise[..], &["--poses", csv.to_str().unwrap()]].concat()));
    let mut mious = Vec::new();
    for (poses, name) in [(csv.to_str().unwrap(), "labels-csv"), ("localise", "labels-localise")] {
        let out = dir.path().join(name);
        let args = ["--out", out.to_str().unwrap(), "--every", "2", "--poses", poses, "--initial-pose", "gt"];
        ok(planloc(&[&["pseudolabel", "--floorplan", floorplan, "--bag", bag][..], &args].concat()));
        let r = self::report(&out);
        assert_eq!(r["frames"], 3, "{poses}: {r}");
        let miou = r["pseudolabel_miou"].as_f64().unwrap();
        assert!((miou - report["pseudolabel_miou"].as_f64().unwrap()).abs() < 0.05, "{poses}: {r}");
        mious.push(miou);
    }
    assert!((mious[0] - mious[1]).abs() < 1e-6, "CSV poses and localising here differ: {mious:?}");
}

#[test]
fn pseudolabel_refuses_a_bad_poses_file_with_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("poses.csv");
    std::fs::write(&csv, "frame,x\n1,2\n").unwrap();
    let world = dir.path().join("w");
    let sim = ["sim", "--style", "garage", "--realism", "easy", "--seed", "5", "--frames", "2", "--trajectories", "1"];
    ok(planloc(
        &[&sim[..], &["--image-size", "48x64", "--lidar", "16x360", "--out", world.to_str().unwrap()]].concat(),
    ));
    let out = planloc(&[
        "pseudolabel",
        "--floorplan",
        world.join("floorplan.ply").to_str().unwrap(),
        "--bag",
        world.join("drive-0").to_str().unwrap(),
        "--out",
        dir.path().join("out").to_str().unwrap(),
        "--poses",
        csv.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr}");
    assert!(stderr.contains("poses.csv") && stderr.contains("index,stamp_ns"), "{stderr}");
}
