//! A real labelled set in NYU-Depth v2's layout, for pretraining on the real thing.
//!
//! ```text
//! DIR/images/<stem>.png|.jpg|.jpeg   RGB (grey is converted)
//! DIR/labels/<stem>.png              class index per pixel, 8- or 16-bit grey, same size
//! DIR/classes.json                   the class map, either {"1": "bed", "11": "ceiling", ...}
//!                                    (index to name) or ["bed", "books", ...] (entry i is class
//!                                    i + 1, as NYU-Depth v2's `names` list)
//!   or DIR/class_map.txt             one class a line, "INDEX NAME" (names may hold spaces;
//!                                    blank lines and lines starting with # are skipped)
//! ```
//!
//! Labels become the two classes: wall, floor and ceiling (and the names in
//! [`ReadOptions::extra_background_classes`](crate::ReadOptions)) are background (0), class 0
//! and classes named unlabeled, unlabelled or void are ignored (255), every other class is
//! foreground (1). Names match case-insensitively. A label index the class map lacks is an
//! error naming the file: the map is probably for another label set.
//!
//! To export the official `nyu_depth_v2_labeled.mat`: write `images` as PNGs, `labels` as
//! 16-bit PNGs with the same stems, and `names` as the `classes.json` list.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::image_io::{read_class_indices, read_rgb, same_size};
use crate::{DataError, Dataset, DatasetKind, FrameSource, LabelKind, LabelledImage, ReadOptions};

/// Background in the paper: what a floorplan has.
pub const BACKGROUND_CLASSES: [&str; 3] = ["wall", "floor", "ceiling"];
/// Names that mean "no label".
const UNLABELLED_NAMES: [&str; 3] = ["unlabeled", "unlabelled", "void"];
const IMAGE_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

/// The class-map file of an NYU-layout folder (with `images/` and `labels/` beside it), if any.
pub fn class_map_file(dir: &Path) -> Option<PathBuf> {
    if !dir.join("images").is_dir() || !dir.join("labels").is_dir() {
        return None;
    }
    ["classes.json", "class_map.txt"].iter().map(|name| dir.join(name)).find(|p| p.is_file())
}

/// Class index to name, from `classes.json` or `class_map.txt`.
pub fn read_class_map(path: &Path) -> Result<HashMap<u16, String>, DataError> {
    let text = std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        action: "read",
        source,
    })?;
    let invalid = |problem: String| DataError::Invalid { path: path.to_path_buf(), problem };
    let index =
        |s: &str| s.trim().parse::<u16>().map_err(|_| invalid(format!("class index {s:?} is not a number 0..=65535")));
    let mut map = HashMap::new();
    if path.extension().is_some_and(|e| e == "json") {
        match serde_json::from_str::<serde_json::Value>(&text).map_err(|e| invalid(format!("not JSON: {e}")))? {
            serde_json::Value::Object(entries) => {
                for (key, name) in entries {
                    let name =
                        name.as_str().ok_or_else(|| invalid(format!("class {key}: the name must be a string")))?;
                    map.insert(index(&key)?, name.to_string());
                }
            }
            serde_json::Value::Array(names) => {
                for (i, name) in names.iter().enumerate() {
                    let name = name.as_str().ok_or_else(|| invalid(format!("entry {i}: the name must be a string")))?;
                    let class = u16::try_from(i + 1).map_err(|_| invalid("more than 65535 classes".into()))?;
                    map.insert(class, name.to_string());
                }
            }
            _ => return Err(invalid("must be an object {\"index\": \"name\"} or a list of names".into())),
        }
    } else {
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let (i, name) = line
                .split_once(char::is_whitespace)
                .ok_or_else(|| invalid(format!("line {}: {line:?} is not \"INDEX NAME\"", n + 1)))?;
            map.insert(index(i)?, name.trim().to_string());
        }
    }
    if map.is_empty() {
        return Err(invalid("holds no classes".into()));
    }
    Ok(map)
}

/// Class index to 0 (background), 1 (foreground) or 255 (ignore), for the indices the map has (and 0).
fn two_class_table(map: &HashMap<u16, String>, extra_background: &[String]) -> HashMap<u16, u8> {
    let background: Vec<String> = BACKGROUND_CLASSES
        .iter()
        .map(|s| s.to_string())
        .chain(extra_background.iter().map(|s| s.trim().to_lowercase()))
        .collect();
    let mut table: HashMap<u16, u8> = map
        .iter()
        .map(|(&i, name)| {
            let name = name.trim().to_lowercase();
            let label = if i == 0 || UNLABELLED_NAMES.contains(&name.as_str()) {
                planloc_model::IGNORE_LABEL
            } else if background.contains(&name) {
                0
            } else {
                1
            };
            (i, label)
        })
        .collect();
    table.insert(0, planloc_model::IGNORE_LABEL);
    table
}

/// Reads an NYU-layout folder.
pub fn read_nyu_dir(dir: &Path, options: &ReadOptions) -> Result<Dataset, DataError> {
    options.check()?;
    let map_path = class_map_file(dir).ok_or_else(|| DataError::Invalid {
        path: dir.to_path_buf(),
        problem: "an NYU-layout folder needs images/, labels/ and classes.json or class_map.txt".into(),
    })?;
    let table = two_class_table(&read_class_map(&map_path)?, &options.extra_background_classes);
    let images_dir = dir.join("images");
    let entries = std::fs::read_dir(&images_dir).map_err(|source| DataError::Io {
        path: images_dir.clone(),
        action: "list",
        source,
    })?;
    let mut images: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.extension().is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_string_lossy().to_lowercase().as_str()))
        })
        .collect();
    images.sort();
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let mut frames = Vec::new();
    for image_path in images.iter().step_by(options.every_nth) {
        let stem = image_path.file_stem().unwrap_or_default();
        let label_path = dir.join("labels").join(stem).with_extension("png");
        if !label_path.is_file() {
            return Err(DataError::Invalid {
                path: image_path.clone(),
                problem: format!("has no label image {}", label_path.display()),
            });
        }
        let (h, w, rgb) = read_rgb(image_path)?;
        let (lh, lw, classes) = read_class_indices(&label_path)?;
        same_size(&label_path, "label image", (lh, lw), (h, w))?;
        let mut labels = Vec::with_capacity(classes.len());
        for &class in &classes {
            labels.push(*table.get(&class).ok_or_else(|| DataError::Invalid {
                path: label_path.clone(),
                problem: format!("class index {class} is not in {}", map_path.display()),
            })?);
        }
        let source =
            FrameSource { dataset: name.clone(), camera: String::new(), stamp_ns: 0, file: image_path.clone() };
        let frame = LabelledImage::new(rgb, labels, None, (h, w), source)
            .map_err(|problem| DataError::Invalid { path: label_path.clone(), problem })?;
        frames.push(options.fit(frame)?);
    }
    Ok(Dataset {
        path: dir.to_path_buf(),
        kind: DatasetKind::Nyu,
        name,
        floorplan_id: None,
        labels: LabelKind::GroundTruth,
        frames,
    })
}
