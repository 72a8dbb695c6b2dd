//! `planloc sim`: generate a building (or furnish the user's own plan) and record drives through it.

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use planloc_sim::{Effects, Realism, SimConfig, Style};
use std::path::PathBuf;
use std::str::FromStr;

/// Generate a synthetic building (floorplan + cluttered world) and record ROS 2 bags of a robot
/// driving through it, with ground-truth poses and labels. With --floorplan, use your own
/// building's plan instead, to rehearse a deployment in it.
#[derive(Debug, Args)]
pub struct SimArgs {
    /// Building style: garage, construction, office or source (the pretraining set). With
    /// --floorplan it picks the clutter, materials and lighting added to your plan.
    #[arg(long, value_parser = parse_style)]
    style: Style,
    /// Your building's plan (PLY, OBJ, STL or OFF; metres, z up) instead of a generated one.
    /// Its floor (the largest upward-facing area with room above it), ceiling and free space
    /// are found, the style's clutter is added where the plan leaves room, and the robot drives
    /// at floor + LiDAR height. floorplan.ply is your plan rewritten as binary PLY (its SHA-256
    /// is the floorplan ID); world.json records the source file and its SHA-256 too.
    #[arg(long, value_name = "MESH")]
    floorplan: Option<PathBuf>,
    /// Seed: the same seed and flags give the same bags.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder: floorplan.ply, world.json and one bag folder per drive (drive-N/).
    #[arg(long)]
    out: PathBuf,
    /// Independent drives through the building.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=1000))]
    trajectories: u64,
    /// LiDAR scans per drive (5 Hz).
    #[arg(long, default_value_t = 300, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    frames: u64,
    /// Camera image size, HEIGHTxWIDTH.
    #[arg(long, default_value = "480x640", value_parser = parse_size)]
    image_size: (u32, u32),
    /// LiDAR beams and steps per revolution, RINGSxSTEPS.
    #[arg(long, default_value = "16x1024", value_parser = parse_size)]
    lidar: (u32, u32),
    /// Std of the LiDAR range noise, metres.
    #[arg(long, default_value_t = 0.01)]
    range_noise_m: f64,
    /// Stamp images this many milliseconds after the moment they were taken (a sync error to
    /// test against). Default: the realism level's (0 at easy, 20 at paper, 40 at hard).
    #[arg(long)]
    camera_offset_ms: Option<f64>,
    /// How far the world departs from an ideal one. easy: walls within 4 cm of the plan, a
    /// perfect instantaneous LiDAR, perfect calibration (the worlds of planloc before realism
    /// levels). paper: as the paper's real buildings (walls up to 15 cm off, glass, mirrors,
    /// people walking, ceiling ducts, LiDAR motion distortion and dropouts, camera exposure,
    /// blur and vignetting, extrinsics off by 0.5 degrees, a 20 ms time offset). hard: worse.
    /// world.json records the level and every knob.
    #[arg(long, default_value = "paper", value_parser = Realism::from_str)]
    realism: Realism,
    /// A JSON file of realism knobs to use instead of the level's, e.g.
    /// {"lidar": {"sweep_distortion": true}}; knobs it leaves out are off. world.json's
    /// "effects" lists every knob.
    #[arg(long, value_name = "JSON")]
    effects: Option<PathBuf>,
    /// Driving speed, metres per second.
    #[arg(long, default_value_t = 1.0)]
    speed_mps: f64,
}

fn parse_style(s: &str) -> Result<Style, String> {
    s.parse::<Style>().map_err(|e| e.to_string())
}

/// `AxB` with two positive integers.
fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (a, b) = s.split_once('x').ok_or_else(|| format!("{s:?} is not of the form AxB, e.g. 480x640"))?;
    let parse = |v: &str| v.trim().parse::<u32>().map_err(|_| format!("{v:?} in {s:?} is not a whole number"));
    let (a, b) = (parse(a)?, parse(b)?);
    if a == 0 || b == 0 {
        return Err(format!("{s:?}: both sizes must be at least 1"));
    }
    Ok((a, b))
}

pub fn run(args: SimArgs) -> Result<()> {
    let mut config = SimConfig {
        style: args.style,
        seed: args.seed,
        trajectories: args.trajectories as usize,
        frames: args.frames as usize,
        image_height: args.image_size.0,
        image_width: args.image_size.1,
        speed_mps: args.speed_mps,
        floorplan: args.floorplan.clone(),
        realism: args.realism,
        ..SimConfig::default()
    };
    if let Some(path) = &args.effects {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let effects: Effects =
            serde_json::from_str(&text).with_context(|| format!("{}: not a set of realism knobs", path.display()))?;
        config.effects = Some(effects);
    }
    if let Some(offset_ms) = args.camera_offset_ms {
        // The flag replaces the level's offset rather than adding to it.
        let mut effects = config.effects();
        effects.calibration.camera_time_offset_ms = 0.0;
        config.effects = Some(effects);
        config.camera_offset_ms = offset_ms;
    }
    config.lidar.rings = args.lidar.0 as usize;
    config.lidar.steps_per_revolution = args.lidar.1 as usize;
    config.lidar.range_noise_std_m = args.range_noise_m;
    config.validate()?;
    let bar = ProgressBar::new((config.trajectories * config.frames) as u64);
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} frames, {per_sec}, eta {eta}")
            .expect("invariant: valid template")
            .progress_chars("=> "),
    );
    bar.set_message(format!("sim {}", config.style));
    let started = std::time::Instant::now();
    let building = match &config.floorplan {
        Some(plan) => format!("{} with {} clutter", plan.display(), config.style),
        None => format!("{} building", config.style),
    };
    let info = planloc_sim::simulate(&config, &args.out, &|done, _| bar.set_position(done as u64))
        .with_context(|| format!("simulating {building} into {}", args.out.display()))?;
    bar.finish_and_clear();
    tracing::info!(
        "{building} (seed {}, realism {}): {} drives x {} frames in {:.1} s; floorplan {} ({}); foreground share {:.3}",
        config.seed,
        config.realism,
        info.trajectories.len(),
        config.frames,
        started.elapsed().as_secs_f64(),
        args.out.join("floorplan.ply").display(),
        info.floorplan_id.short(),
        info.foreground_share
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_and_zero_is_refused() {
        assert_eq!(parse_size("96x128"), Ok((96, 128)));
        assert!(parse_size("0x128").is_err());
        assert!(parse_size("96").is_err());
        assert!(parse_size("ax1").is_err());
    }
}
