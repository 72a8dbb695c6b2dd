//! The defaults files: every key of a config, section by section, with its default value and a
//! comment saying what it is; optional keys are commented out with an example value. Each parses
//! to the config's `Default` (`planloc config defaults edge|cloud|router` prints them).

/// A robot's config ([`EdgeConfig`](crate::EdgeConfig)), `config/defaults/edge.toml`.
pub const EDGE_DEFAULTS_TOML: &str = include_str!("../defaults/edge.toml");

/// The cloud's config ([`CloudConfig`](crate::CloudConfig)), `config/defaults/cloud.toml`.
pub const CLOUD_DEFAULTS_TOML: &str = include_str!("../defaults/cloud.toml");

/// A router's config ([`RouterConfig`](crate::RouterConfig)), `config/defaults/router.toml`.
pub const ROUTER_DEFAULTS_TOML: &str = include_str!("../defaults/router.toml");
