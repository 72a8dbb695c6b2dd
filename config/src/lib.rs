//! Typed configuration of a planloc robot ([`EdgeConfig`]), the cloud ([`CloudConfig`]), a router
//! ([`RouterConfig`]) and the fleet they share ([`FleetConfig`]), read from TOML.
//!
//! Every option has a default in code (the paper's values, see its appendix) and a doc comment;
//! `config/defaults/*.toml` write every key out with a comment (`planloc config defaults`), and
//! the files under `ops/config/` are working examples. Unknown keys are errors, and so
//! are invalid values and missing files: [`load_edge`] and [`load_cloud`] either return a config
//! that passed [`Validate`] or an error that names the file, the key and what is wrong.
//! [`session::open_session`] opens the Zenoh session a fleet config describes.
//!
//! Start reading at [`load_edge`] and [`nodes::EdgeConfig`]; each section's type says what its
//! keys mean.

pub mod algorithms;
pub mod defaults;
pub mod fleet;
pub mod nodes;
pub mod session;

pub use algorithms::{
    ContinualConfig, Dof, IcpConfig, OnlineLearningConfig, PseudolabelConfig, Strategy, TrackingConfig, TrainingConfig,
    TrainingDevice,
};
pub use defaults::{CLOUD_DEFAULTS_TOML, EDGE_DEFAULTS_TOML, ROUTER_DEFAULTS_TOML};
pub use fleet::{FleetConfig, TlsConfig, ZenohConfig, ZenohMode};
pub use nodes::{
    BodyBox, CameraTopics, CloudConfig, CloudNodeConfig, EdgeConfig, LidarFilterConfig, ModelGateConfig, OutboxConfig,
    RobotConfig, Ros2Config, RosDistro, RoundConfig, RouterConfig, SegmentationConfig, SensorTopics, StoreConfig,
};

use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("config {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("config {path}: `{key}` {reason}")]
    Invalid { path: PathBuf, key: String, reason: String },
    #[error("config {path}: `{key}` names {file}, which does not exist")]
    MissingFile { path: PathBuf, key: String, file: PathBuf },
}

/// One invalid value: the dotted key and why. [`Validate`] returns these; the loader adds the
/// file path.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    pub key: String,
    pub reason: String,
    /// The file that should exist, for "missing file" problems.
    pub missing_file: Option<PathBuf>,
}

impl Problem {
    pub fn new(key: impl Into<String>, reason: impl Into<String>) -> Self {
        Problem { key: key.into(), reason: reason.into(), missing_file: None }
    }
}

/// Checks a config's values; paths are already resolved against the config file's folder.
pub trait Validate {
    fn validate(&self) -> Result<(), Problem>;
}

/// Paths in a config file are relative to that file's folder; this makes them absolute.
pub trait ResolvePaths {
    fn resolve_paths(&mut self, base_dir: &Path);
}

pub(crate) fn resolve(path: &mut PathBuf, base_dir: &Path) {
    if path.is_relative() && !path.as_os_str().is_empty() {
        *path = base_dir.join(&*path);
    }
}

/// A problem unless `file` exists.
pub(crate) fn require_file(key: &str, file: &Path) -> Result<(), Problem> {
    if file.is_file() {
        Ok(())
    } else {
        Err(Problem { key: key.into(), reason: "names a missing file".into(), missing_file: Some(file.into()) })
    }
}

/// A problem unless `value` is finite and inside `range`.
pub(crate) fn require_range(key: &str, value: f64, range: std::ops::RangeInclusive<f64>) -> Result<(), Problem> {
    if value.is_finite() && range.contains(&value) {
        Ok(())
    } else {
        Err(Problem::new(key, format!("is {value}, must be in {}..={}", range.start(), range.end())))
    }
}

/// A problem unless `value` is finite and > 0.
pub(crate) fn require_positive(key: &str, value: f64) -> Result<(), Problem> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(Problem::new(key, format!("is {value}, must be greater than 0")))
    }
}

/// Parses TOML text as a config, resolves its paths against `base_dir` and validates it.
/// `path` is only used in error messages.
pub fn parse<T>(text: &str, path: &Path, base_dir: &Path) -> Result<T, ConfigError>
where
    T: DeserializeOwned + Validate + ResolvePaths,
{
    let mut config: T =
        toml::from_str(text).map_err(|e| ConfigError::Parse { path: path.into(), message: describe(text, &e) })?;
    config.resolve_paths(base_dir);
    config.validate().map_err(|problem| match problem.missing_file {
        Some(file) => ConfigError::MissingFile { path: path.into(), key: problem.key, file },
        None => ConfigError::Invalid { path: path.into(), key: problem.key, reason: problem.reason },
    })?;
    Ok(config)
}

/// A TOML error on one line: where (line, table, the line itself) and what is wrong. toml's own
/// message spreads over several lines with a caret, and its first line names no key.
fn describe(text: &str, error: &toml::de::Error) -> String {
    let what = error.message().trim().replace('\n', " ");
    let Some(before) = error.span().and_then(|span| text.get(..span.start)) else { return what };
    let line_number = before.matches('\n').count() + 1;
    let line = text.lines().nth(line_number - 1).unwrap_or("").trim();
    let table = before.lines().rev().map(str::trim).find(|l| l.starts_with('['));
    let shown: String = line.chars().take(80).collect();
    match table {
        Some(table) if table != line => format!("line {line_number} in {table}, `{shown}`: {what}"),
        _ => format!("line {line_number}, `{shown}`: {what}"),
    }
}

/// Reads, parses and validates a config file.
pub fn load<T>(path: &Path) -> Result<T, ConfigError>
where
    T: DeserializeOwned + Validate + ResolvePaths,
{
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: path.into(), source })?;
    let base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    parse(&text, path, &base_dir)
}

/// Loads a robot's config (`planloc edge --config robot.toml`).
pub fn load_edge(path: &Path) -> Result<EdgeConfig, ConfigError> {
    load(path)
}

/// Loads the cloud's config (`planloc cloud --config cloud.toml`).
pub fn load_cloud(path: &Path) -> Result<CloudConfig, ConfigError> {
    load(path)
}

/// Loads a router's config (`planloc router --config router.toml`).
pub fn load_router(path: &Path) -> Result<RouterConfig, ConfigError> {
    load(path)
}

#[cfg(test)]
mod tests;
