//! Labelled camera images from disk, as training samples.
//!
//! One entry point, [`read_dataset`], reads any of the dataset kinds planloc knows, found by
//! their content ([`DatasetKind::detect`]), into [`LabelledImage`]s at the network size: a
//! [`Sample`] (RGB and labels 0 background, 1 foreground, 255 ignore) with an optional
//! field-of-view mask and where the frame came from. The kinds:
//!
//! - **sim bag** ([`sim`]): a ROS 2 bag (folder or `.mcap`) with `/camN/image_raw` (rgb8) and
//!   `/ground_truth/camN/labels` (mono8, 0/1/255), matched by header stamp. No field of view.
//! - **sim folder**: what `planloc sim` writes (`world.json`, `floorplan.ply`, `drive-N/`):
//!   every drive's bag.
//! - **pseudolabel folder** ([`pseudolabel`]): what `planloc pseudolabel` writes
//!   (`pseudolabels.jsonl`, `images/`, `labels/`, `fov/`, optional `gt/`); labels are the
//!   pseudolabels or, with [`LabelChoice::GroundTruth`], the ground truth.
//! - **NYU folder** ([`nyu`]): a real labelled set in NYU-Depth v2's layout: `images/`,
//!   `labels/` (8- or 16-bit class indices) and a class map; wall, floor and ceiling are
//!   background, class 0 is unlabelled (ignored), everything else foreground.
//!
//! A file that cannot be read or decoded is an error naming it (never skipped silently): a
//! training set with holes is a bug upstream, and the message says which file to look at.
//!
//! It never trains or runs the network and never writes files. Start at [`read_dataset`].

pub mod error;
mod image_io;
pub mod nyu;
pub mod pseudolabel;
pub mod sim;

use std::path::{Path, PathBuf};

pub use error::DataError;
pub use planloc_model::Sample;
use planloc_model::{INPUT_MULTIPLE, resize_labels_nearest, resize_rgb_bilinear};

/// Where a frame came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameSource {
    /// The dataset's name: the floorplan ID for pseudolabels, `<style>-seed<N>/drive-K` for a
    /// sim drive, the folder name otherwise.
    pub dataset: String,
    /// Camera name (`cam0`); empty where the dataset has none (NYU).
    pub camera: String,
    /// Image stamp, nanoseconds; 0 where the dataset has none.
    pub stamp_ns: u64,
    /// The file (image or bag) the frame was read from.
    pub file: PathBuf,
}

/// One labelled camera image at the size it was read at.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LabelledImage {
    /// RGB and labels (0 background, 1 foreground, [`planloc_model::IGNORE_LABEL`] ignore).
    pub sample: Sample,
    /// True inside the LiDAR's field of view, one per pixel; `None` where the dataset has no
    /// field of view (sim bags, NYU).
    pub fov: Option<Vec<bool>>,
    pub source: FrameSource,
}

impl LabelledImage {
    /// Checks that RGB, labels and FOV fit `height` x `width` and labels are 0, 1 or 255; the
    /// error says what is wrong (the caller names the place).
    fn new(
        rgb: Vec<u8>,
        labels: Vec<u8>,
        fov: Option<Vec<bool>>,
        (height, width): (usize, usize),
        source: FrameSource,
    ) -> Result<LabelledImage, String> {
        if rgb.len() != height * width * 3 {
            return Err(format!("RGB has {} bytes, {height}x{width} needs {}", rgb.len(), height * width * 3));
        }
        if labels.len() != height * width {
            return Err(format!("labels are {} pixels, the image {height}x{width}", labels.len()));
        }
        if let Some(v) = labels.iter().find(|&&v| v > 1 && v != planloc_model::IGNORE_LABEL) {
            return Err(format!("label value {v}: labels must be 0 (background), 1 (foreground) or 255 (ignore)"));
        }
        if let Some(fov) = &fov
            && fov.len() != height * width
        {
            return Err(format!("FOV mask is {} pixels, the image {height}x{width}", fov.len()));
        }
        Ok(LabelledImage { sample: Sample { rgb, labels, height, width }, fov, source })
    }

    /// The same frame at `height` x `width`: RGB bilinear, labels and FOV nearest.
    pub fn resized(self, height: usize, width: usize) -> Result<LabelledImage, DataError> {
        let (h, w) = (self.sample.height, self.sample.width);
        if (h, w) == (height, width) {
            return Ok(self);
        }
        let invalid = |e: planloc_model::ModelError| DataError::Invalid {
            path: self.source.file.clone(),
            problem: e.to_string(),
        };
        let rgb = resize_rgb_bilinear(&self.sample.rgb, h, w, height, width).map_err(invalid)?;
        let labels = resize_labels_nearest(&self.sample.labels, h, w, height, width).map_err(invalid)?;
        let fov = match &self.fov {
            Some(fov) => {
                let bytes: Vec<u8> = fov.iter().map(|&b| u8::from(b)).collect();
                Some(
                    resize_labels_nearest(&bytes, h, w, height, width)
                        .map_err(invalid)?
                        .iter()
                        .map(|&b| b == 1)
                        .collect(),
                )
            }
            None => None,
        };
        Ok(LabelledImage { sample: Sample { rgb, labels, height, width }, fov, source: self.source })
    }
}

/// The dataset kinds [`read_dataset`] reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum DatasetKind {
    /// One ROS 2 bag with ground-truth labels (folder with `metadata.yaml` or `.mcap`, or a `.mcap` file).
    SimBag,
    /// A `planloc sim` output folder (`world.json`): all its drives.
    SimFolder,
    /// A `planloc pseudolabel` output folder (`pseudolabels.jsonl`).
    Pseudolabels,
    /// A folder in NYU-Depth v2's layout (`images/`, `labels/`, a class map).
    Nyu,
}

impl DatasetKind {
    /// What `path` holds, by its content.
    pub fn detect(path: &Path) -> Result<DatasetKind, DataError> {
        if path.is_file() {
            if path.extension().is_some_and(|e| e == "mcap") {
                return Ok(DatasetKind::SimBag);
            }
            return Err(DataError::UnknownKind { path: path.to_path_buf() });
        }
        if !path.is_dir() {
            return Err(DataError::Io {
                path: path.to_path_buf(),
                action: "open",
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or folder"),
            });
        }
        if path.join(pseudolabel::INDEX_FILE).is_file() {
            return Ok(DatasetKind::Pseudolabels);
        }
        if path.join(sim::WORLD_FILE).is_file() {
            return Ok(DatasetKind::SimFolder);
        }
        if nyu::class_map_file(path).is_some() {
            return Ok(DatasetKind::Nyu);
        }
        if path.join("metadata.yaml").is_file() || has_mcap(path) {
            return Ok(DatasetKind::SimBag);
        }
        Err(DataError::UnknownKind { path: path.to_path_buf() })
    }

    pub fn name(self) -> &'static str {
        match self {
            DatasetKind::SimBag => "sim-bag",
            DatasetKind::SimFolder => "sim-folder",
            DatasetKind::Pseudolabels => "pseudolabels",
            DatasetKind::Nyu => "nyu",
        }
    }
}

fn has_mcap(dir: &Path) -> bool {
    std::fs::read_dir(dir)
        .map(|entries| entries.flatten().any(|e| e.path().extension().is_some_and(|x| x == "mcap")))
        .unwrap_or(false)
}

/// Which labels a pseudolabel folder gives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum LabelChoice {
    /// The pseudolabels (what a robot trains on).
    #[default]
    Pseudo,
    /// The ground-truth labels (`gt_label`); an error for a frame without one.
    GroundTruth,
    /// Ground truth when every frame has it, pseudolabels otherwise (for evaluation).
    GroundTruthIfPresent,
}

/// Which labels the frames of a [`Dataset`] carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum LabelKind {
    /// Ground truth (sim, NYU, or a pseudolabel folder's `gt/`).
    GroundTruth,
    /// Pseudolabels.
    Pseudo,
}

impl LabelKind {
    pub fn name(self) -> &'static str {
        match self {
            LabelKind::GroundTruth => "ground-truth",
            LabelKind::Pseudo => "pseudo",
        }
    }
}

/// How [`read_dataset`] reads.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReadOptions {
    /// Resize every frame to this `(height, width)`, multiples of 32 (the network size);
    /// `None` keeps the stored size.
    pub size: Option<(usize, usize)>,
    /// Keep every n-th frame (per camera for bags; 1 keeps all).
    pub every_nth: usize,
    /// Pseudolabel folders: which labels.
    pub labels: LabelChoice,
    /// NYU folders: class names that are background besides wall, floor and ceiling.
    pub extra_background_classes: Vec<String>,
}

impl Default for ReadOptions {
    fn default() -> Self {
        ReadOptions { size: None, every_nth: 1, labels: LabelChoice::Pseudo, extra_background_classes: Vec::new() }
    }
}

impl ReadOptions {
    fn check(&self) -> Result<(), DataError> {
        if self.every_nth == 0 {
            return Err(DataError::Options("every_nth is 0, must be at least 1".into()));
        }
        if let Some((h, w)) = self.size
            && (h == 0 || w == 0 || !h.is_multiple_of(INPUT_MULTIPLE) || !w.is_multiple_of(INPUT_MULTIPLE))
        {
            return Err(DataError::Options(format!(
                "size {h}x{w}: each side must be a positive multiple of {INPUT_MULTIPLE}"
            )));
        }
        Ok(())
    }

    /// Resizes a frame as asked.
    fn fit(&self, frame: LabelledImage) -> Result<LabelledImage, DataError> {
        match self.size {
            Some((h, w)) => frame.resized(h, w),
            None => Ok(frame),
        }
    }
}

/// The frames of one dataset on disk.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub path: PathBuf,
    pub kind: DatasetKind,
    /// A short name for reports: the sim style and seed, the floorplan ID, or the folder name.
    pub name: String,
    /// The floorplan ID (hex SHA-256 of the plan) where the dataset names one.
    pub floorplan_id: Option<String>,
    pub labels: LabelKind,
    pub frames: Vec<LabelledImage>,
}

impl Dataset {
    /// The frames as training samples.
    pub fn samples(&self) -> impl Iterator<Item = &Sample> {
        self.frames.iter().map(|f| &f.sample)
    }
}

/// Reads the dataset at `path`, whatever its kind ([`DatasetKind::detect`]).
pub fn read_dataset(path: &Path, options: &ReadOptions) -> Result<Dataset, DataError> {
    options.check()?;
    let dataset = match DatasetKind::detect(path)? {
        DatasetKind::SimBag => sim::read_sim_bag(path, options)?,
        DatasetKind::SimFolder => sim::read_sim_folder(path, options)?,
        DatasetKind::Pseudolabels => pseudolabel::read_pseudolabel_dir(path, options)?,
        DatasetKind::Nyu => nyu::read_nyu_dir(path, options)?,
    };
    if dataset.frames.is_empty() {
        return Err(DataError::Empty { path: path.to_path_buf() });
    }
    Ok(dataset)
}

/// A seeded hold-out split of `items`: (kept, held out), `round(len * fraction)` held out (at
/// least one when `fraction > 0` and there are two or more). The split [`planloc_model::train`]
/// makes with the same seed.
pub fn split_holdout<T>(items: &[T], fraction: f64, seed: u64) -> (Vec<&T>, Vec<&T>) {
    let (train, held_out) = planloc_model::holdout_split(items.len(), fraction, seed);
    (train.iter().map(|&i| &items[i]).collect(), held_out.iter().map(|&i| &items[i]).collect())
}

/// Labelled pixels per class (background, foreground) over `frames`.
pub fn class_pixels<'a>(frames: impl IntoIterator<Item = &'a LabelledImage>) -> [u64; 2] {
    let mut counts = [0u64; 2];
    for frame in frames {
        for &l in &frame.sample.labels {
            if l < 2 {
                counts[l as usize] += 1;
            }
        }
    }
    counts
}

/// The mIoU of the best constant predictor (every pixel the majority class): that class's
/// share of labelled pixels over 2 (its IoU is its share, the other class's is 0). The bar
/// a trained network must clear.
pub fn constant_predictor_miou(class_pixels: [u64; 2]) -> Option<f64> {
    let total = class_pixels[0] + class_pixels[1];
    if total == 0 {
        return None;
    }
    let majority = class_pixels[0].max(class_pixels[1]);
    // With one class present the constant predictor is perfect.
    Some(if majority == total { 1.0 } else { majority as f64 / total as f64 / 2.0 })
}

#[cfg(test)]
mod tests;
