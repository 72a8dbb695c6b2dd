//! Writes a simulated building to disk: the floorplan, world.json and one ROS 2 bag per drive.

use crate::building::{
    AsBuilt, Building, PlanError, ROBOT_HEIGHT_M, ROBOT_RADIUS_M, from_floorplan, generate_as_built,
};
use crate::realism::{Effects, Realism};
use crate::render::{LidarPoint, Scene, Sweep, Walker};
use crate::rig::{CameraMount, LidarConfig, default_cameras};
use crate::style::Style;
use crate::trajectory::{DriveConfig, FreeSpace, drive};
use planloc_bag::messages::{
    CameraInfo, Header, Image, PointCloud2, PointField, PoseStamped, TFMessage, Time, Transform, TransformStamped,
};
use planloc_bag::{BagError, BagWriter};
use planloc_protocol::{FloorplanId, Pose};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Everything that decides what `planloc sim` writes; the same config gives the same bytes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimConfig {
    pub style: Style,
    pub seed: u64,
    pub trajectories: usize,
    /// The first drive's number: drives `first_trajectory..first_trajectory + trajectories`
    /// are recorded (`drive-N`), each exactly as in a run that records all drives up to it
    /// (an evaluation drive without the training drives before it).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub first_trajectory: usize,
    /// Scans per trajectory.
    pub frames: usize,
    pub image_height: u32,
    pub image_width: u32,
    pub lidar: LidarConfig,
    /// Images are stamped this long after their scan, milliseconds (a small sync error).
    pub camera_offset_ms: f64,
    pub speed_mps: f64,
    /// LiDAR height above the floor, metres.
    pub lidar_height_m: f64,
    /// A user's floorplan mesh (PLY, OBJ, STL or OFF; metres, z up) to furnish with the
    /// style's clutter and drive through, instead of generating a building.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub floorplan: Option<PathBuf>,
    /// How far the world departs from the ideal (worlds written before there were levels are
    /// `easy`).
    #[serde(default = "Realism::of_old_worlds")]
    pub realism: Realism,
    /// Knobs to use instead of the level's (see [`Realism::effects`]); world.json records the
    /// knobs used either way.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub effects: Option<Effects>,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            style: Style::Garage,
            seed: 0,
            trajectories: 3,
            first_trajectory: 0,
            frames: 300,
            image_height: 480,
            image_width: 640,
            lidar: LidarConfig::default(),
            camera_offset_ms: 0.0,
            speed_mps: 1.0,
            lidar_height_m: 1.0,
            floorplan: None,
            realism: Realism::Paper,
            effects: None,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("invalid simulation setting: {0}")]
    Invalid(String),
    #[error("writing {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error(transparent)]
    Mesh(#[from] planloc_mesh::MeshError),
    #[error(transparent)]
    Bag(#[from] BagError),
    #[error("no drivable free space found in the {style} building (seed {seed})")]
    NoFreeSpace { style: Style, seed: u64 },
    /// A user's floorplan that cannot be driven through (the message says why, once).
    #[error("floorplan {}: {problem}", path.display())]
    Floorplan { path: PathBuf, problem: PlanError },
}

impl SimConfig {
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |m: &str| Err(SimError::Invalid(m.to_owned()));
        if self.trajectories == 0 {
            return bad("--trajectories must be at least 1");
        }
        if self.first_trajectory > 100_000 {
            return bad("the first drive's number must be at most 100000");
        }
        if self.frames == 0 {
            return bad("--frames must be at least 1");
        }
        if self.image_height == 0 || self.image_width == 0 || self.image_height > 4096 || self.image_width > 4096 {
            return bad("--image-size must be between 1x1 and 4096x4096");
        }
        if self.lidar.rings == 0
            || self.lidar.steps_per_revolution == 0
            || self.lidar.rings > 512
            || self.lidar.steps_per_revolution > 16384
        {
            return bad("--lidar must be between 1x1 and 512x16384 (rings x steps)");
        }
        if !(self.lidar.rotation_hz > 0.0 && self.lidar.rotation_hz <= 100.0) {
            return bad("LiDAR rotation rate must be in (0, 100] Hz");
        }
        if !(self.speed_mps > 0.0 && self.speed_mps < 5.0) {
            return bad("speed must be in (0, 5) m/s");
        }
        if !self.camera_offset_ms.is_finite() || self.camera_offset_ms.abs() >= 1000.0 {
            return bad("camera offset must be under 1 s");
        }
        if !(self.lidar_height_m > 0.0 && self.lidar_height_m < 5.0) {
            return bad("LiDAR height must be in (0, 5) m");
        }
        self.effects().validate().map_err(|e| SimError::Invalid(format!("realism effect {e}")))
    }

    /// The realism knobs in force: the given ones, else the level's.
    pub fn effects(&self) -> Effects {
        self.effects.clone().unwrap_or_else(|| self.realism.effects())
    }

    pub fn cameras(&self) -> Vec<CameraMount> {
        default_cameras(self.image_width, self.image_height)
    }
}

/// One drive as recorded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryInfo {
    pub name: String,
    /// The bag directory, relative to the output folder.
    pub bag: String,
    pub frames: usize,
    pub initial_pose: Pose,
    pub length_m: f64,
}

/// The user's plan a `--floorplan` world was built from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SourceFloorplan {
    /// The file as given.
    pub path: PathBuf,
    /// SHA-256 of its bytes. `floorplan.ply` (the same triangles as binary PLY, vertices
    /// rounded to f32, degenerate triangles dropped) has its own ID, `floorplan_id`: that is
    /// the task robots and the cloud use. The two are equal when the source is a binary PLY
    /// written by planloc.
    pub id: FloorplanId,
    pub triangles: usize,
    pub degenerate_dropped: usize,
}

/// What `world.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldInfo {
    pub generator: String,
    pub config: SimConfig,
    /// The plan as written to the output folder, and its ID (SHA-256 of that file).
    pub floorplan: String,
    pub floorplan_id: FloorplanId,
    /// Where the plan came from, for `--floorplan` worlds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source_floorplan: Option<SourceFloorplan>,
    pub building: crate::building::BuildingStats,
    /// The realism knobs the world was made with (all off in `easy` worlds).
    #[serde(default)]
    pub effects: Effects,
    /// People walking through each drive.
    #[serde(default)]
    pub walkers: usize,
    pub cameras: Vec<CameraMount>,
    pub topics: Topics,
    pub trajectories: Vec<TrajectoryInfo>,
    /// Share of labelled camera pixels that are foreground, over all frames.
    pub foreground_share: f64,
    /// Mean RGB of all rendered pixels, 0..255.
    pub mean_rgb: [f64; 3],
}

/// Topic names of the recordings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Topics {
    pub lidar_points: String,
    pub tf_static: String,
    pub ground_truth_pose: String,
    /// `/<camera>/image_raw`, `/<camera>/camera_info`, `/ground_truth/<camera>/labels`.
    pub camera_pattern: String,
    /// Wheel odometry on /tf (odom -> lidar), where the level has it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub odometry: Option<String>,
}

impl Default for Topics {
    fn default() -> Self {
        Topics {
            lidar_points: "/lidar/points".into(),
            tf_static: "/tf_static".into(),
            ground_truth_pose: "/ground_truth/pose".into(),
            camera_pattern: "/<camera>/image_raw, /<camera>/camera_info, /ground_truth/<camera>/labels".into(),
            odometry: None,
        }
    }
}

/// First scan stamp: a fixed date, so bags are reproducible.
const START_NS: u64 = 1_700_000_000_000_000_000;

fn header(stamp_ns: u64, frame_id: &str) -> Header {
    Header { stamp: Time::from_ns(stamp_ns), frame_id: frame_id.to_owned() }
}

/// x, y, z, intensity (float32), ring (uint16) and the ground-truth label (uint8) per point:
/// an extra field real bags lack, which readers that do not know it skip. A moving sweep adds
/// each point's `time` (float32 seconds after the stamp), as the Velodyne driver does.
fn point_cloud(stamp_ns: u64, points: &[LidarPoint], with_time: bool) -> PointCloud2 {
    let step: u32 = if with_time { 24 } else { 20 };
    let mut data = Vec::with_capacity(points.len() * step as usize);
    for p in points {
        for v in p.p_lidar {
            data.extend_from_slice(&v.to_le_bytes());
        }
        data.extend_from_slice(&p.intensity.to_le_bytes());
        data.extend_from_slice(&p.ring.to_le_bytes());
        data.push(p.label);
        data.push(0);
        if with_time {
            data.extend_from_slice(&p.time_s.to_le_bytes());
        }
    }
    let field = |name: &str, offset, datatype| PointField { name: name.into(), offset, datatype, count: 1 };
    let mut fields = vec![
        field("x", 0, PointField::FLOAT32),
        field("y", 4, PointField::FLOAT32),
        field("z", 8, PointField::FLOAT32),
        field("intensity", 12, PointField::FLOAT32),
        field("ring", 16, PointField::UINT16),
        field("gt_label", 18, PointField::UINT8),
    ];
    if with_time {
        fields.push(field("time", 20, PointField::FLOAT32));
    }
    PointCloud2 {
        header: header(stamp_ns, "lidar"),
        height: 1,
        width: points.len() as u32,
        fields,
        is_bigendian: false,
        point_step: step,
        row_step: step * points.len() as u32,
        data,
        is_dense: true,
    }
}

fn camera_info(stamp_ns: u64, mount: &CameraMount) -> CameraInfo {
    let (model, d, k) = mount.camera.to_camera_info();
    let p = [k[0], 0.0, k[2], 0.0, 0.0, k[4], k[5], 0.0, 0.0, 0.0, 1.0, 0.0];
    CameraInfo {
        header: header(stamp_ns, &format!("{}_optical", mount.name)),
        height: mount.camera.height,
        width: mount.camera.width,
        distortion_model: model.into(),
        d,
        k,
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p,
        binning_x: 0,
        binning_y: 0,
        roi: Default::default(),
    }
}

/// Where the bag has wheel odometry (levels with `odometry.rate_hz` above 0): odom -> lidar.
pub const ODOMETRY_TOPIC: &str = "/tf";

fn odometry_message(stamp_ns: u64, odom_from_lidar: &nalgebra::Isometry3<f64>) -> TFMessage {
    TFMessage {
        transforms: vec![TransformStamped {
            header: header(stamp_ns, "odom"),
            child_frame_id: "lidar".into(),
            transform: Transform::from_isometry(odom_from_lidar),
        }],
    }
}

fn tf_static(stamp_ns: u64, cameras: &[CameraMount]) -> TFMessage {
    TFMessage {
        transforms: cameras
            .iter()
            .map(|mount| TransformStamped {
                header: header(stamp_ns, "lidar"),
                child_frame_id: format!("{}_optical", mount.name),
                transform: Transform::from_isometry(&mount.lidar_from_camera()),
            })
            .collect(),
    }
}

/// Generates the building of `config` (or furnishes the user's `config.floorplan`) and writes
/// it to `out_dir`: `floorplan.ply`, `world.json` and one bag directory per trajectory
/// (`drive-N/`). `progress(done, total)` is called after every frame.
pub fn simulate(
    config: &SimConfig,
    out_dir: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<WorldInfo, SimError> {
    config.validate()?;
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| SimError::Io { path, source }
    };
    let (building, source_floorplan) = load_building(config)?;
    std::fs::create_dir_all(out_dir).map_err(io(out_dir))?;
    let plan_ply = planloc_mesh::ply_binary_bytes(&building.plan);
    let floorplan_path = out_dir.join("floorplan.ply");
    std::fs::write(&floorplan_path, &plan_ply).map_err(io(&floorplan_path))?;
    let scene = Scene::new(&building)?;
    let effects = config.effects();
    // The rig as calibrated (written to /tf_static) and as mounted (what the images show).
    let cameras = config.cameras();
    let mounted = crate::sensor_effects::mounted_cameras(&cameras, &effects.calibration, config.seed);
    let rays: Vec<Vec<nalgebra::Vector3<f64>>> =
        mounted.iter().map(|m| crate::render::camera_rays(&m.camera)).collect();
    let no_free_space = || match &config.floorplan {
        Some(path) => SimError::Floorplan {
            path: path.clone(),
            problem: PlanError::NoFreeSpace { floor_m: building.floor_m, radius_m: ROBOT_RADIUS_M },
        },
        None => SimError::NoFreeSpace { style: config.style, seed: config.seed },
    };
    let space: FreeSpace = building.free_space(ROBOT_RADIUS_M);
    if space.free_cells() < crate::building::MIN_FREE_CELLS {
        return Err(no_free_space());
    }
    let scan_period_secs = 1.0 / config.lidar.rotation_hz;
    let drive_config = DriveConfig {
        frames: config.frames,
        scan_period_secs,
        speed_mps: config.speed_mps,
        lidar_height_m: building.floor_m + config.lidar_height_m.min(ROBOT_HEIGHT_M),
        min_goal_distance_m: 4.0,
        smooth_speed: effects.smooth_driving,
    };
    let total = config.trajectories * config.frames;
    let mut done = 0;
    let mut walker_count = 0;
    let mut trajectories = Vec::new();
    let (mut foreground, mut labelled) = (0u64, 0u64);
    let mut rgb_sum = [0f64; 3];
    let mut pixels = 0u64;
    for t in config.first_trajectory..config.first_trajectory + config.trajectories {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed.wrapping_mul(1000).wrapping_add(t as u64 + 1));
        let poses = drive(&space, &drive_config, &mut rng).ok_or_else(no_free_space)?;
        let walkers = crate::sensor_effects::walkers_for_drive(
            &space,
            &effects.people,
            &building,
            &drive_config,
            crate::realism::stream_seed(config.seed ^ t as u64, "walkers"),
        );
        walker_count = walker_count.max(walkers.len());
        let mut camera_effects =
            crate::sensor_effects::CameraDrift::new(&effects.camera, cameras.len(), config.seed, t as u64);
        let name = format!("drive-{t}");
        let bag_dir = out_dir.join(&name);
        remove_previous_bag(&bag_dir)?;
        let mut bag = BagWriter::create(&bag_dir)?;
        bag.write("/tf_static", START_NS, &tf_static(START_NS, &cameras))?;
        let odometry =
            crate::sensor_effects::wheel_odometry(&poses, scan_period_secs, &effects.odometry, config.seed ^ t as u64);
        let mut odometry_written = 0;
        let offset_ms = config.camera_offset_ms + effects.calibration.camera_time_offset_ms;
        for (k, map_from_lidar) in poses.iter().enumerate() {
            let stamp_ns = START_NS + (k as f64 * scan_period_secs * 1e9) as u64;
            let image_stamp_ns = (stamp_ns as i64 + (offset_ms * 1e6) as i64) as u64;
            let frame_seed = crate::texture::hash64(config.seed ^ ((t as u64) << 32) ^ k as u64);
            bag.write("/ground_truth/pose", stamp_ns, &PoseStamped::new(stamp_ns, "map", map_from_lidar))?;
            // The odometry up to the next scan, ahead of this scan's cloud: a reader has the
            // sample at the scan's stamp when the cloud arrives.
            let next_scan_s = (k + 1) as f64 * scan_period_secs;
            for (t_s, odom_from_lidar) in odometry[odometry_written..].iter().take_while(|(t_s, _)| *t_s < next_scan_s)
            {
                let odom_ns = START_NS + (t_s * 1e9).round() as u64;
                bag.write(ODOMETRY_TOPIC, odom_ns, &odometry_message(odom_ns, odom_from_lidar))?;
                odometry_written += 1;
            }
            let people: Vec<Walker> = walkers.iter().filter_map(|w| w.at(k)).collect();
            // Where the LiDAR is when the sweep ends: at the next scan's pose.
            let sweep_end = effects.lidar.sweep_distortion.then(|| match poses.get(k + 1) {
                Some(next) => *next,
                None if k > 0 => map_from_lidar * (poses[k - 1].inverse() * map_from_lidar),
                None => *map_from_lidar,
            });
            let sweep = Sweep {
                map_from_lidar_start: *map_from_lidar,
                map_from_lidar_end: sweep_end,
                effects: &effects.lidar,
                glass: &effects.glass,
                walkers: &people,
            };
            let points = scene.sweep(&config.lidar, &sweep, frame_seed);
            let cloud = point_cloud(stamp_ns, &points, effects.lidar.sweep_distortion);
            bag.write("/lidar/points", stamp_ns, &cloud)?;
            let turn_rad_per_s = poses
                .get(k + 1)
                .map_or(0.0, |next| (map_from_lidar.rotation.inverse() * next.rotation).angle() / scan_period_secs);
            for (c, mount) in mounted.iter().enumerate() {
                let map_from_camera = planloc_protocol::compose(map_from_lidar, &mount.lidar_from_camera());
                let frame = camera_effects.frame(c, turn_rad_per_s * mount.camera.fx, &people);
                let image = scene.render_rays(
                    &mount.camera,
                    &rays[c],
                    &map_from_camera,
                    frame_seed.wrapping_add(c as u64 + 1),
                    &frame,
                );
                for label in image.labels.labels() {
                    if *label != planloc_protocol::LabelMask::IGNORE {
                        labelled += 1;
                        foreground += u64::from(*label == planloc_protocol::LabelMask::FOREGROUND);
                    }
                }
                for px in image.rgb.chunks_exact(3) {
                    for i in 0..3 {
                        rgb_sum[i] += px[i] as f64;
                    }
                }
                pixels += (image.width * image.height) as u64;
                let frame = format!("{}_optical", mount.name);
                let rgb = Image::rgb8(header(image_stamp_ns, &frame), image.width, image.height, image.rgb)?;
                bag.write(&format!("/{}/image_raw", mount.name), image_stamp_ns, &rgb)?;
                bag.write(
                    &format!("/{}/camera_info", mount.name),
                    image_stamp_ns,
                    &camera_info(image_stamp_ns, mount),
                )?;
                let labels = Image::mono8(
                    header(image_stamp_ns, &frame),
                    image.width,
                    image.height,
                    image.labels.labels().to_vec(),
                )?;
                bag.write(&format!("/ground_truth/{}/labels", mount.name), image_stamp_ns, &labels)?;
            }
            done += 1;
            progress(done, total);
        }
        bag.finish()?;
        let length_m = poses.windows(2).map(|w| (w[1].translation.vector - w[0].translation.vector).norm()).sum();
        trajectories.push(TrajectoryInfo {
            bag: name.clone(),
            name,
            frames: poses.len(),
            initial_pose: Pose::from_isometry(&poses[0]),
            length_m,
        });
    }
    let topics =
        Topics { odometry: (effects.odometry.rate_hz > 0.0).then(|| ODOMETRY_TOPIC.to_owned()), ..Topics::default() };
    let info = WorldInfo {
        generator: format!("planloc-sim {}", env!("CARGO_PKG_VERSION")),
        config: config.clone(),
        floorplan: "floorplan.ply".into(),
        floorplan_id: FloorplanId::from_mesh_bytes(&plan_ply),
        source_floorplan,
        building: building.stats.clone(),
        effects,
        walkers: walker_count,
        cameras,
        topics,
        trajectories,
        foreground_share: foreground as f64 / labelled.max(1) as f64,
        mean_rgb: rgb_sum.map(|s| s / pixels.max(1) as f64),
    };
    let json_path = out_dir.join("world.json");
    let json = serde_json::to_string_pretty(&info).expect("invariant: world info is plain data");
    std::fs::write(&json_path, json).map_err(io(&json_path))?;
    Ok(info)
}

/// Whether a count is 0 (left out of world.json).
fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// A bag folder from an earlier run (only `metadata.yaml` and `.mcap` files) is replaced; any
/// other folder in the way is an error, so nothing the user put there is deleted.
fn remove_previous_bag(bag_dir: &Path) -> Result<(), SimError> {
    let Ok(entries) = std::fs::read_dir(bag_dir) else { return Ok(()) };
    let names: Vec<String> =
        entries.filter_map(|e| e.ok()).map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    let ours = names.iter().all(|n| n == "metadata.yaml" || n.ends_with(".mcap"));
    if !ours {
        return Err(SimError::Invalid(format!(
            "{} holds files that are not a bag; remove it or pick another --out",
            bag_dir.display()
        )));
    }
    std::fs::remove_dir_all(bag_dir).map_err(|source| SimError::Io { path: bag_dir.to_path_buf(), source })
}

/// The building `simulate` would generate (or furnish) for a config, without writing anything.
pub fn building_for(config: &SimConfig) -> Result<Building, SimError> {
    Ok(load_building(config)?.0)
}

/// The building of a config, and for `--floorplan` where its plan came from.
fn load_building(config: &SimConfig) -> Result<(Building, Option<SourceFloorplan>), SimError> {
    let rng = ChaCha8Rng::seed_from_u64(config.seed);
    let Some(path) = &config.floorplan else {
        let effects = config.effects();
        let as_built = (!effects.is_easy()).then(|| {
            let stream = ChaCha8Rng::seed_from_u64(crate::realism::stream_seed(config.seed, "structure"));
            AsBuilt::new(effects.structure.clone(), effects.glass.clone(), effects.camera.detailed_textures, stream)
        });
        return Ok((generate_as_built(config.style, rng, as_built), None));
    };
    let format = planloc_mesh::MeshFormat::from_path(path).ok_or_else(|| planloc_mesh::MeshError::UnknownFormat {
        path: path.clone(),
        extension: path.extension().map(|e| e.to_string_lossy().into_owned()).unwrap_or_default(),
    })?;
    let bytes = std::fs::read(path).map_err(|source| planloc_mesh::MeshError::Io { path: path.clone(), source })?;
    let loaded = planloc_mesh::parse_mesh(&bytes, format, &path.display().to_string())?;
    // The world is built from the plan exactly as floorplan.ply stores it (f32 vertices).
    let mut plan = loaded.mesh;
    for p in &mut plan.vertices_m {
        *p = p.map(|c| f64::from(c as f32));
    }
    let source = SourceFloorplan {
        path: path.clone(),
        id: FloorplanId::from_mesh_bytes(&bytes),
        triangles: plan.triangles.len(),
        degenerate_dropped: loaded.degenerate_dropped,
    };
    let building = from_floorplan(config.style, plan, rng)
        .map_err(|problem| SimError::Floorplan { path: path.clone(), problem })?;
    Ok((building, Some(source)))
}
