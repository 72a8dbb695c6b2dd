//! Bags with ground-truth labels (what `planloc sim` records) and `planloc sim` folders.
//!
//! A camera `camN` counts when the bag has both `/camN/image_raw` (sensor_msgs/Image, rgb8,
//! bgr8 or mono8) and `/ground_truth/camN/labels` (sensor_msgs/Image, mono8, 0 background,
//! 1 foreground, 255 ignore); an image and its labels are matched by header stamp. A sim folder
//! (`world.json`, `floorplan.ply`, `drive-N/`) is read drive by drive as `world.json` lists them.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use planloc_bag::{BagReader, Image};

use crate::{DataError, Dataset, DatasetKind, FrameSource, LabelKind, LabelledImage, ReadOptions};

/// The file that marks a `planloc sim` folder.
pub const WORLD_FILE: &str = "world.json";

/// What planloc reads of a `world.json`.
struct World {
    name: String,
    floorplan_id: Option<String>,
    bags: Vec<PathBuf>,
}

fn read_world(dir: &Path) -> Result<World, DataError> {
    let path = dir.join(WORLD_FILE);
    let text = std::fs::read_to_string(&path).map_err(|source| DataError::Io {
        path: path.clone(),
        action: "read",
        source,
    })?;
    let invalid = |problem: String| DataError::Invalid { path: path.clone(), problem };
    let world: serde_json::Value = serde_json::from_str(&text).map_err(|e| invalid(format!("not JSON: {e}")))?;
    let style = world["config"]["style"].as_str().unwrap_or("sim");
    let name = match world["config"]["seed"].as_u64() {
        Some(seed) => format!("{style}-seed{seed}"),
        None => style.to_string(),
    };
    let trajectories =
        world["trajectories"].as_array().ok_or_else(|| invalid("has no \"trajectories\" list".into()))?;
    let bags = trajectories
        .iter()
        .enumerate()
        .map(|(i, t)| {
            t["bag"]
                .as_str()
                .map(|bag| dir.join(bag))
                .ok_or_else(|| invalid(format!("trajectories[{i}] has no \"bag\"")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(World { name, floorplan_id: world["floorplan_id"].as_str().map(str::to_owned), bags })
}

/// Reads every drive of a `planloc sim` folder.
pub fn read_sim_folder(dir: &Path, options: &ReadOptions) -> Result<Dataset, DataError> {
    options.check()?;
    let world = read_world(dir)?;
    let mut frames = Vec::new();
    for bag in &world.bags {
        let drive = bag.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        frames.extend(read_bag_frames(bag, &format!("{}/{drive}", world.name), options)?);
    }
    Ok(Dataset {
        path: dir.to_path_buf(),
        kind: DatasetKind::SimFolder,
        name: world.name,
        floorplan_id: world.floorplan_id,
        labels: LabelKind::GroundTruth,
        frames,
    })
}

/// Reads one bag's camera images with their ground-truth labels. Inside a sim folder the
/// dataset takes the world's name and floorplan ID.
pub fn read_sim_bag(bag: &Path, options: &ReadOptions) -> Result<Dataset, DataError> {
    options.check()?;
    let bag_dir = if bag.is_dir() { bag } else { bag.parent().unwrap_or(Path::new(".")) };
    let folder = bag_dir.parent().filter(|p| p.join(WORLD_FILE).is_file());
    let world = folder.map(read_world).transpose()?;
    let file_name = |p: &Path| p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let name = match &world {
        Some(world) => format!("{}/{}", world.name, file_name(bag_dir)),
        None => file_name(bag),
    };
    let frames = read_bag_frames(bag, &name, options)?;
    Ok(Dataset {
        path: bag.to_path_buf(),
        kind: DatasetKind::SimBag,
        name,
        floorplan_id: world.and_then(|w| w.floorplan_id),
        labels: LabelKind::GroundTruth,
        frames,
    })
}

fn read_bag_frames(bag: &Path, dataset: &str, options: &ReadOptions) -> Result<Vec<LabelledImage>, DataError> {
    let bag_error = |source| DataError::Bag { path: bag.to_path_buf(), source };
    let reader = BagReader::open(bag).map_err(bag_error)?;
    let topics = reader.topics();
    let has = |name: &str| topics.iter().any(|t| t.name == name);
    let mut cameras: Vec<String> = topics
        .iter()
        .filter_map(|t| t.name.strip_prefix("/ground_truth/")?.strip_suffix("/labels").map(str::to_owned))
        .filter(|camera| has(&format!("/{camera}/image_raw")))
        .collect();
    cameras.sort();
    if cameras.is_empty() {
        let present: Vec<&str> = topics.iter().map(|t| t.name.as_str()).collect();
        return Err(DataError::Invalid {
            path: bag.to_path_buf(),
            problem: format!(
                "no camera with both /<camera>/image_raw and /ground_truth/<camera>/labels (topics: [{}]); \
                 a bag without ground-truth labels needs `planloc pseudolabel` first",
                present.join(", ")
            ),
        });
    }
    let mut frames = Vec::new();
    for camera in &cameras {
        let label_topic = format!("/ground_truth/{camera}/labels");
        // Labels of the kept frames, by header stamp.
        let mut labels: HashMap<u64, Image> = HashMap::new();
        for (k, message) in reader.read_topic::<Image>(&label_topic).map_err(bag_error)?.enumerate() {
            let message = message.map_err(bag_error)?.message;
            if k % options.every_nth == 0 {
                labels.insert(message.header.stamp.to_ns(), message);
            }
        }
        let image_topic = format!("/{camera}/image_raw");
        for (k, message) in reader.read_topic::<Image>(&image_topic).map_err(bag_error)?.enumerate() {
            if k % options.every_nth != 0 {
                continue;
            }
            let stamped = message.map_err(bag_error)?;
            let stamp_ns = stamped.message.header.stamp.to_ns();
            let at = |problem: String| DataError::Invalid {
                path: bag.to_path_buf(),
                problem: format!("{image_topic} at {stamp_ns} ns: {problem}"),
            };
            let label = labels
                .remove(&stamp_ns)
                .ok_or_else(|| at(format!("no message on {label_topic} with the same header stamp")))?;
            let (width, height, rgb) =
                stamped.message.to_rgb8().map_err(|e| bag_error(e.at(&image_topic, stamped.log_time_ns)))?;
            if label.encoding != "mono8" {
                return Err(at(format!("labels are {}, must be mono8", label.encoding)));
            }
            if (label.width, label.height) != (width, height) {
                return Err(at(format!("labels are {}x{}, the image {height}x{width}", label.height, label.width)));
            }
            let (h, w) = (height as usize, width as usize);
            let step = label.step as usize;
            if step < w || label.data.len() < step * h {
                return Err(at(format!("labels have step {step} and {} bytes for {h}x{w}", label.data.len())));
            }
            let labels_hw: Vec<u8> = label.data.chunks(step).take(h).flat_map(|row| &row[..w]).copied().collect();
            let source =
                FrameSource { dataset: dataset.to_string(), camera: camera.clone(), stamp_ns, file: bag.to_path_buf() };
            let frame = LabelledImage::new(rgb, labels_hw, None, (h, w), source).map_err(at)?;
            frames.push(options.fit(frame)?);
        }
    }
    Ok(frames)
}
