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
    /// Load and validate a config file; print it with every default filled in. With --bag, a
    /// robot's [sensors] are checked against a recording of that robot instead.
    #[command(after_help = "Examples:\n  planloc config check --kind edge robot.toml\n  \
                            planloc config check --kind edge robot.toml --bag my-robot-bag/")]
    Check {
        /// Which node the file configures.
        #[arg(long, value_enum)]
        kind: NodeKind,
        /// The TOML file.
        file: PathBuf,
        /// A robot's recording (rosbag2 folder, .mcap or .db3): check that the LiDAR and every
        /// camera's topics are there with the right types, that every camera is reachable from
        /// the LiDAR in tf, and that the first scans come with their images.
        #[arg(long)]
        bag: Option<PathBuf>,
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
        ConfigCommand::Check { kind: NodeKind::Edge, file, bag: Some(bag) } => {
            let config = planloc_config::load_edge(&file)?;
            check_sensors_against_bag(&config.sensors, &bag)?;
        }
        ConfigCommand::Check { bag: Some(_), .. } => anyhow::bail!("--bag checks a robot's config: use --kind edge"),
        ConfigCommand::Check { kind, file, bag: None } => {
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

/// Scans read by `config check --bag` to see that images come with them.
const SCANS_CHECKED: usize = 10;

/// Prints what the robot's `[sensors]` find in `bag`; fails if a camera or a scan is unusable.
fn check_sensors_against_bag(sensors: &planloc_config::SensorTopics, bag: &std::path::Path) -> Result<()> {
    use planloc_edge::sensors::BagSensors;
    let opened =
        BagSensors::open(bag, sensors).with_context(|| format!("checking {} against the config", bag.display()))?;
    println!(
        "lidar: {} ({} scans, frame {})",
        sensors.lidar_points,
        opened.scan_count(),
        opened.layout.lidar_frame.as_deref().unwrap_or("unknown: no scan decodes")
    );
    for calibration in opened.cameras() {
        let t = calibration.lidar_from_camera.translation.vector;
        let c = &calibration.camera;
        println!(
            "camera {}: {}x{} {:?}, at ({:.3}, {:.3}, {:.3}) m in the lidar's frame",
            calibration.name, c.width, c.height, c.distortion, t.x, t.y, t.z
        );
    }
    for (name, reason) in &opened.layout.missing_cameras {
        println!("camera {name}: UNUSABLE: {reason}");
    }
    match &opened.layout.odometry {
        Ok(odometry) => println!("odometry: {} -> {} on {}", odometry.odom_frame, odometry.base_frame, odometry.topic),
        Err(reason) => println!("odometry: none ({reason}); scans are tracked without it"),
    }
    let mut problems: Vec<String> =
        opened.layout.missing_cameras.iter().map(|(name, _)| format!("camera {name} unusable")).collect();
    let mut matched = vec![0usize; opened.cameras().len()];
    let mut scans = 0;
    for frame in opened.frames().take(SCANS_CHECKED) {
        match frame {
            Ok(frame) => {
                scans += 1;
                for (count, image) in matched.iter_mut().zip(&frame.images) {
                    *count += usize::from(image.is_some());
                }
            }
            Err(e) => problems.push(e.to_string()),
        }
    }
    for (calibration, count) in opened.cameras().iter().zip(&matched) {
        println!(
            "camera {}: an image within {} ms of {count} of the first {scans} scans",
            calibration.name, sensors.image_tolerance_ms
        );
        if *count == 0 && scans > 0 {
            problems.push(format!("camera {} has no image near any of the first {scans} scans", calibration.name));
        }
    }
    if scans == 0 {
        problems.push("no scan decodes".into());
    }
    if !problems.is_empty() {
        anyhow::bail!("{} does not fit the config: {}", bag.display(), problems.join("; "));
    }
    println!("{} fits the config", bag.display());
    Ok(())
}
