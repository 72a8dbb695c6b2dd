//! Pseudolabel folders, as `planloc pseudolabel` writes them:
//!
//! ```text
//! DIR/pseudolabels.jsonl   one JSON object a line: {"frame": 12, "stamp_ns": 123, "camera": "cam0",
//!                          "floorplan_id": "<hex>", "map_from_camera": {...},
//!                          "image": "images/000012_cam0.png", "label": "labels/000012_cam0.png",
//!                          "fov": "fov/000012_cam0.png", "gt_label": "gt/000012_cam0.png"}
//! DIR/images/*.png         RGB8
//! DIR/labels/*.png         gray8: 0 background, 1 foreground, 255 ignore
//! DIR/fov/*.png            gray8: 255 inside the LiDAR field of view, 0 outside
//! DIR/gt/*.png             gray8 0/1 (255 ignore): ground truth, where known
//! ```
//!
//! Paths are relative to DIR; `gt_label` (and `fov`) may be missing. Unknown keys are allowed,
//! so a newer writer's extra fields do not break an older reader.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::image_io::{read_gray8, read_rgb, same_size};
use crate::{DataError, Dataset, DatasetKind, FrameSource, LabelChoice, LabelKind, LabelledImage, ReadOptions};

/// The index file that marks a pseudolabel folder.
pub const INDEX_FILE: &str = "pseudolabels.jsonl";

/// One line of `pseudolabels.jsonl` (the fields planloc reads).
#[derive(Debug, Clone, Deserialize)]
pub struct PseudolabelRecord {
    pub frame: u64,
    pub stamp_ns: u64,
    pub camera: String,
    pub floorplan_id: String,
    pub image: PathBuf,
    pub label: PathBuf,
    #[serde(default)]
    pub fov: Option<PathBuf>,
    #[serde(default)]
    pub gt_label: Option<PathBuf>,
}

/// The records of `DIR/pseudolabels.jsonl`, in file order (blank lines skipped).
pub fn read_index(dir: &Path) -> Result<Vec<PseudolabelRecord>, DataError> {
    let path = dir.join(INDEX_FILE);
    let text = std::fs::read_to_string(&path).map_err(|source| DataError::Io {
        path: path.clone(),
        action: "read",
        source,
    })?;
    text.lines()
        .enumerate()
        .filter(|(_, line)| !line.trim().is_empty())
        .map(|(i, line)| {
            serde_json::from_str(line).map_err(|e| DataError::Invalid {
                path: path.clone(),
                problem: format!("line {}: not a pseudolabel record: {e}", i + 1),
            })
        })
        .collect()
}

/// Reads a pseudolabel folder with the labels `options.labels` picks.
pub fn read_pseudolabel_dir(dir: &Path, options: &ReadOptions) -> Result<Dataset, DataError> {
    options.check()?;
    let records = read_index(dir)?;
    let ground_truth = match options.labels {
        LabelChoice::Pseudo => false,
        LabelChoice::GroundTruth => true,
        LabelChoice::GroundTruthIfPresent => !records.is_empty() && records.iter().all(|r| r.gt_label.is_some()),
    };
    let mut frames = Vec::new();
    for record in records.iter().step_by(options.every_nth) {
        let label_path = if ground_truth {
            record.gt_label.as_ref().ok_or_else(|| DataError::Invalid {
                path: dir.join(INDEX_FILE),
                problem: format!(
                    "frame {} {} has no gt_label; score against the pseudolabels instead",
                    record.frame, record.camera
                ),
            })?
        } else {
            &record.label
        };
        let image_path = dir.join(&record.image);
        let (h, w, rgb) = read_rgb(&image_path)?;
        let label_path = dir.join(label_path);
        let (lh, lw, labels) = read_gray8(&label_path)?;
        same_size(&label_path, "label image", (lh, lw), (h, w))?;
        let fov = match &record.fov {
            Some(fov) => {
                let fov_path = dir.join(fov);
                let (fh, fw, mask) = read_gray8(&fov_path)?;
                same_size(&fov_path, "FOV mask", (fh, fw), (h, w))?;
                Some(mask.iter().map(|&v| v >= 128).collect())
            }
            None => None,
        };
        let source = FrameSource {
            dataset: record.floorplan_id.clone(),
            camera: record.camera.clone(),
            stamp_ns: record.stamp_ns,
            file: image_path,
        };
        let frame = LabelledImage::new(rgb, labels, fov, (h, w), source)
            .map_err(|problem| DataError::Invalid { path: label_path.clone(), problem })?;
        frames.push(options.fit(frame)?);
    }
    let floorplan_id = records.first().map(|r| r.floorplan_id.clone());
    let name = match &floorplan_id {
        Some(id) => id.get(..12).unwrap_or(id).to_string(),
        None => dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
    };
    Ok(Dataset {
        path: dir.to_path_buf(),
        kind: DatasetKind::Pseudolabels,
        name,
        floorplan_id,
        labels: if ground_truth { LabelKind::GroundTruth } else { LabelKind::Pseudo },
        frames,
    })
}
