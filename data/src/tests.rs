//! Fixtures are written to temp folders: tiny bags, pseudolabel folders and NYU folders.

use std::path::Path;

use image::{GrayImage, ImageBuffer, Luma, RgbImage};
use planloc_bag::{BagWriter, Header, Image, Time};

use super::*;

const H: usize = 64;
const W: usize = 96;

/// RGB whose red channel encodes `tag`, and labels: left third foreground, rest background,
/// the top row ignored, with `tag`'s parity flipping which side is foreground.
fn frame(tag: u8) -> (Vec<u8>, Vec<u8>) {
    let rgb = (0..H * W).flat_map(|p| [tag, (p % W) as u8, 7]).collect();
    let labels = (0..H * W)
        .map(|p| {
            let (y, x) = (p / W, p % W);
            if y == 0 { 255 } else { u8::from((x < W / 3) ^ (tag % 2 == 1)) }
        })
        .collect();
    (rgb, labels)
}

fn write_bag(dir: &Path, frames: usize, cameras: &[&str], with_labels: bool) {
    let mut bag = BagWriter::create(dir).unwrap();
    for k in 0..frames {
        for (c, camera) in cameras.iter().enumerate() {
            let stamp_ns = 1_000_000_000 + k as u64 * 200_000_000 + c as u64;
            let header = Header { stamp: Time::from_ns(stamp_ns), frame_id: format!("{camera}_optical") };
            let tag = (k * 10 + c) as u8;
            let (rgb, labels) = frame(tag);
            let image = Image::rgb8(header.clone(), W as u32, H as u32, rgb).unwrap();
            bag.write(&format!("/{camera}/image_raw"), stamp_ns, &image).unwrap();
            if with_labels {
                let labels = Image::mono8(header, W as u32, H as u32, labels).unwrap();
                bag.write(&format!("/ground_truth/{camera}/labels"), stamp_ns, &labels).unwrap();
            }
        }
    }
    bag.finish().unwrap();
}

#[test]
fn a_bag_gives_each_cameras_images_with_the_labels_of_the_same_stamp() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("drive-0");
    write_bag(&bag, 4, &["cam0", "cam1"], true);
    assert_eq!(DatasetKind::detect(&bag).unwrap(), DatasetKind::SimBag);
    let options = ReadOptions { every_nth: 2, ..ReadOptions::default() };
    let dataset = read_dataset(&bag, &options).unwrap();
    assert_eq!(dataset.frames.len(), 4, "2 cameras x frames 0 and 2");
    for f in &dataset.frames {
        let tag = f.sample.rgb[0];
        assert_eq!(f.sample.labels, frame(tag).1, "{}: labels of another frame", f.source.camera);
        assert_eq!(f.source.camera, format!("cam{}", tag % 10));
        assert!(f.fov.is_none());
    }
    let tags: Vec<u8> = dataset.frames.iter().map(|f| f.sample.rgb[0]).collect();
    assert_eq!(tags, vec![0, 20, 1, 21]);

    let resized = read_dataset(&bag, &ReadOptions { size: Some((32, 64)), ..ReadOptions::default() }).unwrap();
    let f = &resized.frames[0].sample;
    assert_eq!((f.height, f.width, f.rgb.len(), f.labels.len()), (32, 64, 32 * 64 * 3, 32 * 64));
    assert!(f.labels.iter().all(|&l| l == 0 || l == 1 || l == 255));
}

#[test]
fn a_sim_folder_reads_every_drive_world_json_lists() {
    let dir = tempfile::tempdir().unwrap();
    write_bag(&dir.path().join("drive-0"), 2, &["cam0"], true);
    write_bag(&dir.path().join("drive-1"), 3, &["cam0"], true);
    let world = serde_json::json!({
        "config": {"style": "office", "seed": 4},
        "floorplan_id": "ab".repeat(32),
        "trajectories": [{"bag": "drive-0"}, {"bag": "drive-1"}],
    });
    std::fs::write(dir.path().join("world.json"), world.to_string()).unwrap();
    let dataset = read_dataset(dir.path(), &ReadOptions::default()).unwrap();
    assert_eq!(dataset.kind, DatasetKind::SimFolder);
    assert_eq!(dataset.frames.len(), 5);
    assert_eq!(dataset.name, "office-seed4");
    assert_eq!(dataset.frames[4].source.dataset, "office-seed4/drive-1");
    assert_eq!(dataset.floorplan_id.as_deref(), Some("ab".repeat(32).as_str()));
    // One drive alone takes the world's name.
    let drive = read_dataset(&dir.path().join("drive-1"), &ReadOptions::default()).unwrap();
    assert_eq!((drive.name.as_str(), drive.frames.len()), ("office-seed4/drive-1", 3));
}

#[test]
fn a_bag_without_ground_truth_labels_is_refused_with_the_fix() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("real");
    write_bag(&bag, 1, &["cam0"], false);
    let err = read_dataset(&bag, &ReadOptions::default()).unwrap_err().to_string();
    assert!(err.contains("planloc pseudolabel") && err.contains("/cam0/image_raw"), "{err}");
}

/// A pseudolabel folder of three frames; frames 0 and 1 have ground truth (the inverse of the
/// pseudolabel, so the two are told apart), and the FOV is the left half.
fn write_pseudolabels(dir: &Path, gt_for_all: bool) {
    for sub in ["images", "labels", "fov", "gt"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
    }
    let mut index = String::new();
    for k in 0..3u8 {
        let (rgb, labels) = frame(k);
        let name = format!("{k:06}_cam0.png");
        RgbImage::from_raw(W as u32, H as u32, rgb).unwrap().save(dir.join("images").join(&name)).unwrap();
        GrayImage::from_raw(W as u32, H as u32, labels.clone()).unwrap().save(dir.join("labels").join(&name)).unwrap();
        let fov: Vec<u8> = (0..H * W).map(|p| if p % W < W / 2 { 255 } else { 0 }).collect();
        GrayImage::from_raw(W as u32, H as u32, fov).unwrap().save(dir.join("fov").join(&name)).unwrap();
        let gt: Vec<u8> = labels.iter().map(|&l| if l == 255 { 255 } else { 1 - l }).collect();
        GrayImage::from_raw(W as u32, H as u32, gt).unwrap().save(dir.join("gt").join(&name)).unwrap();
        let mut record = serde_json::json!({
            "frame": k, "stamp_ns": 100 + k as u64, "camera": "cam0", "floorplan_id": "cd".repeat(32),
            "map_from_camera": {"translation_m": [0.0, 0.0, 0.0], "rotation_xyzw": [0.0, 0.0, 0.0, 1.0]},
            "image": format!("images/{name}"), "label": format!("labels/{name}"), "fov": format!("fov/{name}"),
        });
        if k < 2 || gt_for_all {
            record["gt_label"] = format!("gt/{name}").into();
        }
        index.push_str(&record.to_string());
        index.push('\n');
    }
    std::fs::write(dir.join("pseudolabels.jsonl"), index).unwrap();
}

#[test]
fn a_pseudolabel_folder_gives_pseudolabels_or_ground_truth_with_the_fov() {
    let dir = tempfile::tempdir().unwrap();
    write_pseudolabels(dir.path(), true);
    assert_eq!(DatasetKind::detect(dir.path()).unwrap(), DatasetKind::Pseudolabels);
    let pseudo = read_dataset(dir.path(), &ReadOptions::default()).unwrap();
    assert_eq!((pseudo.frames.len(), pseudo.labels), (3, LabelKind::Pseudo));
    let f = &pseudo.frames[1];
    assert_eq!(f.sample.labels, frame(1).1);
    assert_eq!((f.source.stamp_ns, f.source.camera.as_str(), f.source.dataset.len()), (101, "cam0", 64));
    let fov = f.fov.as_ref().unwrap();
    assert!(fov[0] && !fov[W - 1] && fov.iter().filter(|&&b| b).count() == H * W / 2);

    let options = ReadOptions { labels: LabelChoice::GroundTruthIfPresent, ..ReadOptions::default() };
    let gt = read_dataset(dir.path(), &options).unwrap();
    assert_eq!(gt.labels, LabelKind::GroundTruth);
    assert_eq!(gt.frames[1].sample.labels[W], 1 - frame(1).1[W]);
    // Resizing keeps the FOV with the image.
    let small = ReadOptions { size: Some((32, 32)), ..options };
    let fov = read_dataset(dir.path(), &small).unwrap().frames[0].fov.clone().unwrap();
    assert_eq!(fov.iter().filter(|&&b| b).count(), 32 * 16);
}

#[test]
fn ground_truth_for_a_frame_without_it_is_refused_and_if_present_falls_back_to_pseudolabels() {
    let dir = tempfile::tempdir().unwrap();
    write_pseudolabels(dir.path(), false);
    let options = ReadOptions { labels: LabelChoice::GroundTruthIfPresent, ..ReadOptions::default() };
    assert_eq!(read_dataset(dir.path(), &options).unwrap().labels, LabelKind::Pseudo);
    let options = ReadOptions { labels: LabelChoice::GroundTruth, ..ReadOptions::default() };
    let err = read_dataset(dir.path(), &options).unwrap_err().to_string();
    assert!(err.contains("pseudolabels.jsonl") && err.contains("frame 2") && err.contains("gt_label"), "{err}");
}

#[test]
fn a_broken_image_or_index_line_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    write_pseudolabels(dir.path(), true);
    let broken = dir.path().join("labels").join("000001_cam0.png");
    let bytes = std::fs::read(&broken).unwrap();
    std::fs::write(&broken, &bytes[..bytes.len() / 2]).unwrap();
    let err = read_dataset(dir.path(), &ReadOptions::default()).unwrap_err().to_string();
    assert!(err.contains("000001_cam0.png") && err.contains("labels"), "{err}");

    RgbImage::new(W as u32, H as u32).save(&broken).unwrap();
    let err = read_dataset(dir.path(), &ReadOptions::default()).unwrap_err().to_string();
    assert!(err.contains("000001_cam0.png") && err.contains("8-bit grey"), "{err}");

    // A PNG whose header claims 100,000 x 100,000 pixels is refused before they are allocated.
    let mut bytes = std::fs::read(&broken).unwrap();
    bytes[16..20].copy_from_slice(&100_000u32.to_be_bytes());
    bytes[20..24].copy_from_slice(&100_000u32.to_be_bytes());
    let crc = crc32fast::hash(&bytes[12..29]);
    bytes[29..33].copy_from_slice(&crc.to_be_bytes());
    std::fs::write(&broken, &bytes).unwrap();
    let err = read_dataset(dir.path(), &ReadOptions::default()).unwrap_err().to_string();
    assert!(err.contains("000001_cam0.png") && err.contains("too large"), "{err}");
    RgbImage::new(W as u32, H as u32).save(&broken).unwrap();

    let index = dir.path().join("pseudolabels.jsonl");
    let mut text = std::fs::read_to_string(&index).unwrap();
    text.push_str("{\"frame\": 3}\n");
    std::fs::write(&index, text).unwrap();
    let err = read_dataset(dir.path(), &ReadOptions::default()).unwrap_err().to_string();
    assert!(err.contains("pseudolabels.jsonl") && err.contains("line 4"), "{err}");
}

/// An NYU folder: two 16-bit label images over classes 0 (unlabelled), 1 bed, 11 ceiling,
/// 21 wall, 300 chair, 500 floor.
fn write_nyu(dir: &Path, class_map: (&str, &str)) {
    std::fs::create_dir_all(dir.join("images")).unwrap();
    std::fs::create_dir_all(dir.join("labels")).unwrap();
    std::fs::write(dir.join(class_map.0), class_map.1).unwrap();
    let classes: [u16; 6] = [0, 1, 11, 21, 300, 500];
    for (n, stem) in ["0001", "0002"].iter().enumerate() {
        let rgb = RgbImage::from_fn(W as u32, H as u32, |x, y| image::Rgb([x as u8, y as u8, n as u8]));
        rgb.save(dir.join("images").join(format!("{stem}.png"))).unwrap();
        let labels: ImageBuffer<Luma<u16>, Vec<u16>> =
            ImageBuffer::from_fn(W as u32, H as u32, |x, _| Luma([classes[x as usize % classes.len()]]));
        labels.save(dir.join("labels").join(format!("{stem}.png"))).unwrap();
    }
}

const NYU_JSON: &str =
    r#"{"0": "unlabeled", "1": "bed", "11": "Ceiling", "21": "wall", "300": "chair", "500": "floor"}"#;

#[test]
fn nyu_wall_floor_and_ceiling_are_background_class_0_is_ignored_and_the_rest_foreground() {
    let txt = "# index name\n0 unlabeled\n1 bed\n11 ceiling\n21 wall\n300 chair\n500 floor\n";
    for map in [("classes.json", NYU_JSON), ("class_map.txt", txt)] {
        let dir = tempfile::tempdir().unwrap();
        write_nyu(dir.path(), map);
        assert_eq!(DatasetKind::detect(dir.path()).unwrap(), DatasetKind::Nyu, "{}", map.0);
        let dataset = read_dataset(dir.path(), &ReadOptions::default()).unwrap();
        assert_eq!(dataset.frames.len(), 2);
        assert_eq!(&dataset.frames[0].sample.labels[..6], &[255, 1, 0, 0, 1, 0], "{}", map.0);
        assert_eq!(dataset.frames[1].sample.rgb[2], 1, "frames in stem order");
        let options = ReadOptions { extra_background_classes: vec!["Bed".into()], ..ReadOptions::default() };
        assert_eq!(&read_dataset(dir.path(), &options).unwrap().frames[0].sample.labels[..6], &[255, 0, 0, 0, 1, 0]);
    }
}

#[test]
fn nyus_names_list_is_one_based_and_an_index_outside_the_map_is_named() {
    let dir = tempfile::tempdir().unwrap();
    write_nyu(dir.path(), ("classes.json", r#"["bed", "books"]"#));
    let err = read_dataset(dir.path(), &ReadOptions::default()).unwrap_err().to_string();
    assert!(err.contains("0001.png") && err.contains("class index 11"), "{err}");
    let names: Vec<String> = (1..=500)
        .map(|i| match i {
            11 => "ceiling".into(),
            21 => "wall".into(),
            500 => "floor".into(),
            _ => format!("thing{i}"),
        })
        .collect();
    std::fs::write(dir.path().join("classes.json"), serde_json::to_string(&names).unwrap()).unwrap();
    let dataset = read_dataset(dir.path(), &ReadOptions::default()).unwrap();
    assert_eq!(&dataset.frames[0].sample.labels[..6], &[255, 1, 0, 0, 1, 0]);
}

#[test]
fn an_unknown_folder_and_a_bad_size_are_refused_with_what_would_fix_them() {
    let dir = tempfile::tempdir().unwrap();
    let err = read_dataset(dir.path(), &ReadOptions::default()).unwrap_err().to_string();
    assert!(err.contains("world.json") && err.contains("pseudolabels.jsonl"), "{err}");
    let err = read_dataset(dir.path(), &ReadOptions { size: Some((50, 64)), ..ReadOptions::default() }).unwrap_err();
    assert!(err.to_string().contains("multiple of 32"), "{err}");
}

#[test]
fn the_holdout_split_is_seeded_and_the_constant_predictor_scores_half_the_majority_share() {
    let items: Vec<usize> = (0..20).collect();
    let (a_train, a_val) = split_holdout(&items, 0.1, 3);
    let (b_train, b_val) = split_holdout(&items, 0.1, 3);
    assert_eq!((a_train.len(), a_val.len()), (18, 2));
    assert_eq!((&a_train, &a_val), (&b_train, &b_val));
    assert_ne!(split_holdout(&items, 0.1, 4).1, a_val);
    assert_eq!(constant_predictor_miou([75, 25]), Some(0.375));
    assert_eq!(constant_predictor_miou([0, 10]), Some(1.0));
    assert_eq!(constant_predictor_miou([0, 0]), None);
}
