//! The paper's experiments, as library code the `planloc` command line calls: [`demo`] is the
//! whole loop on one machine (`planloc demo`: two buildings, a cloud and two robots, learning
//! between two missions, with its [`plot`]), [`online`] learning while a robot drives
//! (`planloc online`), [`paper`] the paper's tables over seeds in realistic worlds (`planloc
//! paper`), and [`sequence`] the continual-learning
//! experiment over buildings (`planloc train --sequence`, the paper's forgetting table). Start
//! reading at [`demo::run`] and [`sequence::run`].
//!
//! Each experiment drives the other crates as a user would (sim, edge, cloud, model) and writes
//! a report; the command line only parses flags. Errors are `anyhow`: an experiment is a top
//! level, its errors go to a person.

pub mod demo;
pub mod online;
pub mod paper;
pub mod plot;
pub mod sequence;

use anyhow::{Context, Result};
use planloc_model::FastScnn;
use std::path::{Path, PathBuf};

/// `HxW`, both positive multiples of 32 (the network size), for flags.
pub fn parse_size(s: &str) -> Result<(usize, usize), String> {
    let (h, w) = s.split_once('x').ok_or_else(|| format!("{s:?} is not HEIGHTxWIDTH, e.g. 480x640"))?;
    let parse = |v: &str| v.trim().parse::<usize>().map_err(|_| format!("{v:?} in {s:?} is not a whole number"));
    let (h, w) = (parse(h)?, parse(w)?);
    if h == 0 || w == 0 || h % 32 != 0 || w % 32 != 0 {
        return Err(format!("{s:?}: both sides must be positive multiples of 32 (e.g. 480x640, 256x320)"));
    }
    Ok((h, w))
}

/// Mean and sample standard deviation (0 for one value); `None` for none. Over seeds, in the
/// paper bench's tables and plots.
pub fn mean_and_std(values: &[f64]) -> Option<(f64, f64)> {
    if values.is_empty() {
        return None;
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = if values.len() > 1 { values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    Some((mean, var.sqrt()))
}

/// Saves through a temporary file and a rename, so `path` always holds a whole weight file.
pub fn save_atomic(model: &FastScnn, path: &Path) -> Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    planloc_model::save(model, &tmp)?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))?;
    Ok(())
}

/// Writes a report as pretty JSON.
pub fn write_json(path: &Path, value: &serde_json::Value) -> Result<()> {
    let text = serde_json::to_string_pretty(value).expect("invariant: reports are plain data");
    std::fs::write(path, text + "\n").with_context(|| format!("writing --json {}", path.display()))
}
