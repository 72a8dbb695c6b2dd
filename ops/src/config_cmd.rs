//! `planloc config ...`: check a config file, print the defaults, name a floorplan.

use anyhow::{Context, Result};
use clap::{Subcommand, ValueEnum};
use planloc_protocol::FloorplanId;
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum NodeKind {
    /// A robot (`planloc edge --config`).
    Edge,
    /// The cloud (`planloc cloud --config`).
    Cloud,
    /// A router (`planloc router --config`).
    Router,
}

#[derive(Debug, Subcommand)]
pub enum ConfigCommand {
    /// Load and validate a config file; print it with every default filled in.
    Check {
        /// Which node the file configures.
        #[arg(long, value_enum)]
        kind: NodeKind,
        /// The TOML file.
        file: PathBuf,
    },
    /// Print the default configuration (the paper's parameters) as TOML: every key with a
    /// comment and its default, optional keys commented out with an example.
    Defaults {
        #[arg(value_enum)]
        kind: NodeKind,
    },
    /// Print a mesh file's floorplan ID (the hex SHA-256 of its bytes), the task it trains.
    FloorplanId {
        /// The floorplan mesh (PLY, OBJ, STL or OFF).
        mesh: PathBuf,
    },
}

pub fn run(command: ConfigCommand) -> Result<()> {
    match command {
        ConfigCommand::Check { kind, file } => {
            let text = match kind {
                NodeKind::Edge => toml::to_string(&planloc_config::load_edge(&file)?)?,
                NodeKind::Cloud => toml::to_string(&planloc_config::load_cloud(&file)?)?,
                NodeKind::Router => toml::to_string(&planloc_config::load_router(&file)?)?,
            };
            tracing::info!("{} is valid", file.display());
            print!("{text}");
        }
        ConfigCommand::Defaults { kind } => {
            let text = match kind {
                NodeKind::Edge => planloc_config::EDGE_DEFAULTS_TOML,
                NodeKind::Cloud => planloc_config::CLOUD_DEFAULTS_TOML,
                NodeKind::Router => planloc_config::ROUTER_DEFAULTS_TOML,
            };
            print!("{text}");
        }
        ConfigCommand::FloorplanId { mesh } => {
            let bytes = std::fs::read(&mesh).with_context(|| format!("reading {}", mesh.display()))?;
            println!("{}", FloorplanId::from_mesh_bytes(&bytes));
        }
    }
    Ok(())
}
