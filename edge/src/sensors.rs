//! A robot's sensors read from a ROS 2 bag: LiDAR scans with the camera images nearest in time,
//! the calibration (CameraInfo, and each camera's pose in the LiDAR's frame through the [`tf`]
//! tree of `/tf_static`, any number of hops), odometry from `/tf` interpolated at each scan
//! where the bag has it, and ground truth where the bag has it (a sim's).
//!
//! Topics and frames come from the robot config's `[sensors]` ([`SensorTopics`]); the LiDAR's
//! returns are cropped by range and the robot's body box as they are read.
//!
//! Frames stream in time order; images are matched to each scan by nearest stamp within a
//! tolerance. A live robot's topics ([`live`], over Zenoh) go through the same matching, from
//! the same [`SensorLayout`]. A malformed message spoils one frame (an `Err` item, counted by the
//! caller), never the run.

use nalgebra::{Isometry3, Point3};
use planloc_bag::messages::{CameraInfo, CompressedImage, Image, PointCloud2, PoseStamped, TFMessage};
use planloc_bag::{BagError, BagReader, Messages, RosMessage, decode, same_type};
use planloc_config::{LidarFilterConfig, SensorTopics};
use planloc_protocol::PinholeCamera;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};

pub mod live;
pub mod tf;

/// One camera's model and mounting.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraCalibration {
    pub name: String,
    pub camera: PinholeCamera,
    pub lidar_from_camera: Isometry3<f64>,
}

/// One camera image (RGB, 8 bits a channel) and its ground-truth labels if the bag has them.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraImage {
    pub stamp_ns: u64,
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
    pub gt_labels: Option<Vec<u8>>,
}

/// One LiDAR scan and what went with it.
#[derive(Debug, Clone)]
pub struct SensorFrame {
    /// Index of the scan in the bag, from 0.
    pub index: usize,
    pub stamp_ns: u64,
    pub points_lidar: Vec<Point3<f64>>,
    /// When each point was measured, seconds after `stamp_ns`, where the driver says (a
    /// spinning LiDAR's points are spread over its sweep); one per point.
    pub point_times_s: Option<Vec<f32>>,
    /// One entry per calibrated camera (same order as [`SensorLayout::cameras`]); `None` when no
    /// image lay within the tolerance.
    pub images: Vec<Option<CameraImage>>,
    pub gt_map_from_lidar: Option<Isometry3<f64>>,
    /// The LiDAR's pose in the odometry frame at the scan's stamp (interpolated from `/tf`),
    /// where the bag has odometry.
    pub odom_from_lidar: Option<Isometry3<f64>>,
}

#[derive(Debug, thiserror::Error)]
pub enum SensorError {
    #[error(transparent)]
    Bag(#[from] BagError),
    #[error("{input} has no LiDAR topic {topic} (topics present: {present})")]
    NoLidar { input: String, topic: String, present: String },
    #[error("{input}: camera {camera}: {reason}")]
    BadCalibration { input: String, camera: String, reason: String },
    #[error("{input}: {topic}: {source}")]
    BadTf {
        input: String,
        topic: String,
        #[source]
        source: Box<tf::TfError>,
    },
    #[error("scan {index} at {stamp_ns} ns: {reason}")]
    BadFrame { index: usize, stamp_ns: u64, reason: String },
    #[error("image on {topic} at {stamp_ns} ns: {reason}")]
    BadImage { topic: String, stamp_ns: u64, reason: String },
    #[error(transparent)]
    Live(#[from] planloc_ros2::LinkError),
}

/// Topic names of one camera.
#[derive(Debug, Clone)]
struct CameraTopics {
    image: String,
    info: String,
    gt_labels: String,
}

fn camera_topics(camera: &planloc_config::CameraTopics) -> CameraTopics {
    CameraTopics {
        image: camera.image.clone(),
        info: camera.camera_info.clone(),
        gt_labels: format!("/ground_truth/{}/labels", camera.name),
    }
}

/// Ground-truth pose topic written by `planloc sim`.
pub const GROUND_TRUTH_POSE_TOPIC: &str = "/ground_truth/pose";

/// How frames are put together from a robot's topics: the topics, the calibration found, the
/// LiDAR filter. The same for a bag and for live input.
#[derive(Debug, Clone)]
pub struct SensorLayout {
    lidar_topic: String,
    tolerance_ns: u64,
    cameras: Vec<CameraCalibration>,
    camera_topics: Vec<CameraTopics>,
    /// Cameras named in the config that the input lacks, with the reason.
    pub missing_cameras: Vec<(String, String)>,
    lidar_filter: LidarFilterConfig,
    /// The frame the scans are stamped with (`None` if no scan among the first decodes).
    pub lidar_frame: Option<String>,
    /// How odometry is read from `/tf`, or why there is none.
    pub odometry: Result<Odometry, String>,
    /// The LiDAR's pose on the robot's base (`sensors.base_frame`), through the static tree;
    /// identity where the base is the LiDAR or the tree does not reach it.
    pub base_from_lidar: Isometry3<f64>,
}

/// A bag opened as a sensor source.
pub struct BagSensors {
    path: PathBuf,
    reader: BagReader,
    pub layout: SensorLayout,
    pub has_ground_truth_pose: bool,
}

/// Odometry: `odom_frame -> base_frame` on the dynamic tf topic, and where the
/// LiDAR sits on the base.
#[derive(Debug, Clone)]
pub struct Odometry {
    pub topic: String,
    pub odom_frame: String,
    pub base_frame: String,
    pub base_from_lidar: Isometry3<f64>,
}

/// The LiDAR's frame is that of the first decodable scan among this many.
const MAX_SCANS_FOR_FRAME: usize = 100;

/// Odometry samples held between scans (a minute of 100 Hz odometry).
const MAX_ODOMETRY_SAMPLES: usize = 6_000;

/// A bag's `/tf_static` holds at most this many messages (one per static broadcaster).
const MAX_TF_STATIC_MESSAGES: usize = 10_000;

/// Every transform on `topic` (none if the bag lacks it), at most [`MAX_TF_STATIC_MESSAGES`]
/// messages.
fn all_transforms(reader: &BagReader, topic: &str) -> Result<Vec<planloc_bag::messages::TransformStamped>, BagError> {
    let messages = match reader.read_topic::<TFMessage>(topic) {
        Ok(messages) => messages,
        Err(BagError::UnknownTopic { .. }) => return Ok(Vec::new()),
        Err(e) => return Err(e),
    };
    let mut transforms = Vec::new();
    for message in messages.take(MAX_TF_STATIC_MESSAGES) {
        transforms.extend(message?.message.transforms);
    }
    Ok(transforms)
}

fn first_message<M: RosMessage>(reader: &BagReader, topic: &str) -> Result<Option<M>, BagError> {
    match reader.read_topic::<M>(topic) {
        Ok(mut messages) => messages.next().transpose().map(|m| m.map(|m| m.message)),
        Err(BagError::UnknownTopic { .. }) => Ok(None),
        Err(e) => Err(e),
    }
}

impl BagSensors {
    /// Opens a bag (folder or .mcap) and reads its calibration. Cameras the bag lacks (no image
    /// or camera_info topic, no tf_static transform) are left out and listed in
    /// [`SensorLayout::missing_cameras`].
    pub fn open(path: &Path, topics: &SensorTopics) -> Result<BagSensors, SensorError> {
        let reader = BagReader::open(path)?;
        let present: Vec<(String, String)> =
            reader.topics().iter().map(|t| (t.name.clone(), t.message_type.clone())).collect();
        let input = format!("bag {}", path.display());
        if !present.iter().any(|(name, _)| *name == topics.lidar_points) {
            return Err(no_lidar(&input, topics, &present));
        }
        let static_transforms = all_transforms(&reader, &topics.tf_static)?;
        // Cameras are placed in the frame the scans are stamped with (that of the first scan that
        // decodes: a malformed scan spoils only itself).
        let lidar_frame = reader
            .read_topic::<PointCloud2>(&topics.lidar_points)?
            .take(MAX_SCANS_FOR_FRAME)
            .find_map(|scan| scan.ok().map(|scan| scan.message.header.frame_id));
        let mut infos = Vec::new();
        for camera in &topics.cameras {
            infos.push(first_message::<CameraInfo>(&reader, &camera.camera_info)?);
        }
        let layout = SensorLayout::new(&input, topics, &present, &static_transforms, &infos, lidar_frame)?;
        Ok(BagSensors {
            path: path.into(),
            has_ground_truth_pose: present.iter().any(|(name, _)| name == GROUND_TRUTH_POSE_TOPIC),
            reader,
            layout,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn cameras(&self) -> &[CameraCalibration] {
        &self.layout.cameras
    }

    /// Whether scans are deskewed (`sensors.lidar.deskew`).
    pub fn deskews(&self) -> bool {
        self.layout.lidar_filter.deskew
    }

    /// Number of scans in the bag.
    pub fn scan_count(&self) -> u64 {
        self.reader.topics().iter().find(|t| t.name == self.layout.lidar_topic).map_or(0, |t| t.message_count)
    }

    /// The frames, in time order.
    pub fn frames(&self) -> Frames<'_> {
        Frames { matcher: Matcher::new(&self.layout), messages: self.reader.messages(), finished: false }
    }
}

fn no_lidar(input: &str, topics: &SensorTopics, present: &[(String, String)]) -> SensorError {
    let names: Vec<&str> = present.iter().map(|(name, _)| name.as_str()).collect();
    SensorError::NoLidar { input: input.into(), topic: topics.lidar_points.clone(), present: names.join(", ") }
}

impl SensorLayout {
    /// The layout of an input holding the topics `present` (name, type), the static
    /// transforms, each configured camera's first camera_info (or `None`) and the LiDAR's frame.
    /// Cameras the input lacks (no image or camera_info topic, no transform) are left out and
    /// listed in [`SensorLayout::missing_cameras`].
    pub fn new(
        input: &str,
        topics: &SensorTopics,
        present: &[(String, String)],
        static_transforms: &[planloc_bag::messages::TransformStamped],
        camera_infos: &[Option<CameraInfo>],
        lidar_frame: Option<String>,
    ) -> Result<SensorLayout, SensorError> {
        let tree = tf::StaticTree::new(static_transforms).map_err(|source| SensorError::BadTf {
            input: input.into(),
            topic: topics.tf_static.clone(),
            source: Box::new(source),
        })?;
        let mut cameras = Vec::new();
        let mut camera_topic_list = Vec::new();
        let mut missing_cameras = Vec::new();
        for (camera, info) in topics.cameras.iter().zip(camera_infos) {
            let name = &camera.name;
            let t = camera_topics(camera);
            let Some((_, image_type)) = present.iter().find(|(topic, _)| *topic == t.image) else {
                missing_cameras.push((name.clone(), format!("no topic {}", t.image)));
                continue;
            };
            if ![Image::TYPE, CompressedImage::TYPE].iter().any(|t| same_type(t, image_type)) {
                missing_cameras.push((
                    name.clone(),
                    format!("topic {} holds {image_type}, not {} or {}", t.image, Image::TYPE, CompressedImage::TYPE),
                ));
                continue;
            }
            let Some(info) = info else {
                missing_cameras.push((name.clone(), format!("no topic {} (calibration)", t.info)));
                continue;
            };
            let camera =
                PinholeCamera::from_camera_info(info.width, info.height, &info.k, &info.distortion_model, &info.d)
                    .map_err(|e| SensorError::BadCalibration {
                        input: input.into(),
                        camera: name.clone(),
                        reason: e.to_string(),
                    })?;
            // The camera's frame (as its CameraInfo names it) in the LiDAR's, through the tree.
            let Some(lidar_frame) = &lidar_frame else {
                missing_cameras
                    .push((name.clone(), format!("no scan on {} decodes: its frame is unknown", topics.lidar_points)));
                continue;
            };
            let lidar_from_camera = match tree.transform(lidar_frame, &info.header.frame_id) {
                Ok(lidar_from_camera) => lidar_from_camera,
                Err(e) => {
                    missing_cameras.push((name.clone(), format!("{}: {e}", topics.tf_static)));
                    continue;
                }
            };
            cameras.push(CameraCalibration { name: name.clone(), camera, lidar_from_camera });
            camera_topic_list.push(t);
        }
        let base_from_lidar = match &lidar_frame {
            Some(lidar_frame) if *lidar_frame != topics.base_frame => {
                tree.transform(&topics.base_frame, lidar_frame).unwrap_or_else(|_| Isometry3::identity())
            }
            _ => Isometry3::identity(),
        };
        let odometry = odometry(present, topics, &tree, lidar_frame.as_deref());
        Ok(SensorLayout {
            lidar_topic: topics.lidar_points.clone(),
            tolerance_ns: (topics.image_tolerance_ms * 1e6) as u64,
            cameras,
            camera_topics: camera_topic_list,
            missing_cameras,
            lidar_filter: topics.lidar.clone(),
            lidar_frame,
            odometry,
            base_from_lidar,
        })
    }

    pub fn cameras(&self) -> &[CameraCalibration] {
        &self.cameras
    }

    /// Each camera's image topic, in the order of [`SensorLayout::cameras`].
    pub fn image_topics(&self) -> impl Iterator<Item = &str> {
        self.camera_topics.iter().map(|t| t.image.as_str())
    }
}

/// A decoded image: width, height, RGB bytes.
type Rgb = (u32, u32, Vec<u8>);

/// A scan waiting for the images that may still come after it.
struct PendingScan {
    index: usize,
    stamp_ns: u64,
    /// When it was taken in (live input waits for late images only so long).
    arrived: std::time::Instant,
    points: Result<ScanPoints, String>,
}

/// A scan's kept returns, and when each was measured (seconds after the stamp) where the
/// cloud says.
type ScanPoints = (Vec<Point3<f64>>, Option<Vec<f32>>);

/// Streaming iterator over a bag's [`SensorFrame`]s.
pub struct Frames<'a> {
    matcher: Matcher<'a>,
    messages: Messages<'a>,
    finished: bool,
}

/// Matches scans with the images, ground truth and odometry nearest in time, whatever order
/// they come in, holding only what a later scan may still need.
struct Matcher<'a> {
    layout: &'a SensorLayout,
    pending: VecDeque<PendingScan>,
    images: Vec<VecDeque<(u64, Result<Rgb, String>)>>,
    labels: Vec<VecDeque<(u64, Vec<u8>)>>,
    poses: VecDeque<(u64, Isometry3<f64>)>,
    /// `odom_from_base` samples, by stamp.
    odometry: VecDeque<(u64, Isometry3<f64>)>,
    next_index: usize,
    errors: VecDeque<SensorError>,
    /// The latest stamp of any scan or image taken in: the input's clock.
    latest_stamp_ns: u64,
    /// Whether the input has ever carried ground-truth poses, and each camera ground-truth labels.
    has_poses: bool,
    has_labels: Vec<bool>,
}

impl Matcher<'_> {
    fn new(layout: &SensorLayout) -> Matcher<'_> {
        Matcher {
            layout,
            pending: VecDeque::new(),
            images: vec![VecDeque::new(); layout.cameras.len()],
            labels: vec![VecDeque::new(); layout.cameras.len()],
            poses: VecDeque::new(),
            odometry: VecDeque::new(),
            next_index: 0,
            errors: VecDeque::new(),
            latest_stamp_ns: 0,
            has_poses: false,
            has_labels: vec![false; layout.cameras.len()],
        }
    }

    fn tolerance(&self) -> std::time::Duration {
        std::time::Duration::from_nanos(self.layout.tolerance_ns)
    }

    /// Whether nothing still to come can change the oldest scan's frame: every camera, the
    /// ground truth (where the input has it) and the odometry have a message stamped at or
    /// after it, and later ones would only be further away. Live input hands a scan on at once
    /// then, instead of waiting for the next scan's stamp.
    fn front_is_complete(&self) -> bool {
        let Some(scan) = self.pending.front() else { return false };
        let t = scan.stamp_ns;
        let images_in = (0..self.layout.cameras.len()).all(|c| {
            let image = self.images[c].iter().filter(|(s, _)| *s >= t).map(|(s, _)| *s).min();
            // Ground-truth labels come with their image's stamp, after it.
            image.is_some_and(|stamp| !self.has_labels[c] || self.labels[c].iter().any(|(s, _)| *s >= stamp))
        });
        let poses_in = !self.has_poses || self.poses.iter().any(|(s, _)| *s >= t);
        let odometry_in = self.layout.odometry.is_err() || self.odometry.iter().any(|(s, _)| *s >= t);
        images_in && poses_in && odometry_in
    }
}

/// The returns a scan keeps, and their times where the cloud has them.
#[allow(clippy::type_complexity)]
fn read_points(
    cloud: &PointCloud2,
    filter: &LidarFilterConfig,
) -> Result<(Vec<Point3<f64>>, Option<Vec<f32>>), String> {
    let (xyz, times) = cloud.read_xyz_times().map_err(|e| e.to_string())?;
    let points = xyz.into_iter().map(|[x, y, z]| Point3::new(f64::from(x), f64::from(y), f64::from(z)));
    let Some(times) = times else { return Ok((points.filter(|p| keep_return(p, filter)).collect(), None)) };
    let (kept, kept_times) = points.zip(times).filter(|(p, _)| keep_return(p, filter)).unzip();
    Ok((kept, Some(kept_times)))
}

/// Whether a return is within range and outside the robot's body.
fn keep_return(p: &Point3<f64>, filter: &LidarFilterConfig) -> bool {
    let range = p.coords.norm();
    let on_body =
        filter.body_box.is_some_and(|body| (0..3).all(|axis| p[axis] >= body.min[axis] && p[axis] <= body.max[axis]));
    range >= filter.min_range_m && range <= filter.max_range_m && !on_body
}

/// Where the bag's odometry is, or why it has none.
fn odometry(
    present: &[(String, String)],
    topics: &SensorTopics,
    tree: &tf::StaticTree,
    lidar_frame: Option<&str>,
) -> Result<Odometry, String> {
    if !present.iter().any(|(name, _)| *name == topics.tf) {
        return Err(format!("no topic {}", topics.tf));
    }
    let lidar_frame = lidar_frame.ok_or("the LiDAR's frame is unknown")?;
    let base_from_lidar = if topics.base_frame == lidar_frame {
        Isometry3::identity()
    } else {
        tree.transform(&topics.base_frame, lidar_frame).map_err(|e| format!("{}: {e}", topics.tf_static))?
    };
    Ok(Odometry {
        topic: topics.tf.clone(),
        odom_frame: topics.odom_frame.clone(),
        base_frame: topics.base_frame.clone(),
        base_from_lidar,
    })
}

/// `samples` (sorted by stamp) at `stamp_ns`: interpolated between the two around it (position
/// linearly, rotation by slerp), `None` outside them.
fn interpolate(samples: &VecDeque<(u64, Isometry3<f64>)>, stamp_ns: u64) -> Option<Isometry3<f64>> {
    let after = samples.iter().position(|(t, _)| *t >= stamp_ns)?;
    let (t1, p1) = samples[after];
    if t1 == stamp_ns {
        return Some(p1);
    }
    let (t0, p0) = samples[after.checked_sub(1)?];
    let s = (stamp_ns - t0) as f64 / (t1 - t0) as f64;
    let translation = p0.translation.vector.lerp(&p1.translation.vector, s);
    // Opposite quaternions are one rotation: slerp the short way.
    let rotation = p0.rotation.try_slerp(&p1.rotation, s, 1e-9).unwrap_or(p0.rotation);
    Some(Isometry3::from_parts(translation.into(), rotation))
}

fn decode_image(message_type: &str, data: &[u8]) -> Result<(u64, Rgb), String> {
    if same_type(message_type, CompressedImage::TYPE) {
        let image: CompressedImage = decode(data).map_err(|e| e.to_string())?;
        // Bounded like wire PNGs: a few hundred bytes of JPEG can claim gigabytes of pixels.
        let rgb =
            planloc_protocol::load_image(&image.data).map_err(|e| format!("{} image: {e}", image.format))?.into_rgb8();
        let (w, h) = rgb.dimensions();
        return Ok((image.header.stamp.to_ns(), (w, h, rgb.into_raw())));
    }
    let image: Image = decode(data).map_err(|e| e.to_string())?;
    let rgb = image.to_rgb8().map_err(|e| e.to_string())?;
    Ok((image.header.stamp.to_ns(), rgb))
}

fn nearest<T>(buffer: &VecDeque<(u64, T)>, stamp_ns: u64, tolerance_ns: u64) -> Option<usize> {
    buffer
        .iter()
        .enumerate()
        .map(|(i, (t, _))| (i, t.abs_diff(stamp_ns)))
        .filter(|(_, d)| *d <= tolerance_ns)
        .min_by_key(|(_, d)| *d)
        .map(|(i, _)| i)
}

impl Matcher<'_> {
    /// Handles one message; malformed ones become errors of the frame they belong to.
    fn take(&mut self, topic: &str, message_type: &str, log_time_ns: u64, data: &[u8]) {
        let s = self.layout;
        if topic == s.lidar_topic {
            let decoded: Result<PointCloud2, _> = decode(data);
            let (stamp_ns, points) = match decoded {
                Ok(cloud) => (cloud.header.stamp.to_ns(), read_points(&cloud, &s.lidar_filter)),
                Err(e) => (log_time_ns, Err(e.to_string())),
            };
            self.latest_stamp_ns = self.latest_stamp_ns.max(stamp_ns);
            let arrived = std::time::Instant::now();
            self.pending.push_back(PendingScan { index: self.next_index, stamp_ns, arrived, points });
            self.next_index += 1;
        } else if let Ok(odometry) = &s.odometry
            && topic == odometry.topic
        {
            // Odometry arrives in time order but each message may be late by up to its
            // transport's delay: insert by stamp.
            if let Ok(message) = decode::<TFMessage>(data) {
                for tf in message.transforms {
                    if tf.header.frame_id == odometry.odom_frame
                        && tf.child_frame_id == odometry.base_frame
                        && let Some(odom_from_base) = tf.transform.to_isometry()
                    {
                        let stamp_ns = tf.header.stamp.to_ns();
                        let at = self.odometry.partition_point(|(t, _)| *t <= stamp_ns);
                        self.odometry.insert(at, (stamp_ns, odom_from_base));
                        // Scans prune the buffer; a stretch of odometry without scans is cut
                        // to its newest samples.
                        if self.odometry.len() > MAX_ODOMETRY_SAMPLES {
                            self.odometry.pop_front();
                        }
                    }
                }
            }
        } else if topic == GROUND_TRUTH_POSE_TOPIC {
            if let Ok(pose) = decode::<PoseStamped>(data)
                && let Some(iso) = pose.pose.to_isometry()
            {
                self.has_poses = true;
                self.poses.push_back((pose.header.stamp.to_ns(), iso));
            }
        } else if let Some(c) = s.camera_topics.iter().position(|t| t.image == topic) {
            match decode_image(message_type, data) {
                Ok((stamp_ns, rgb)) => {
                    self.latest_stamp_ns = self.latest_stamp_ns.max(stamp_ns);
                    self.images[c].push_back((stamp_ns, Ok(rgb)));
                }
                Err(reason) => self.images[c].push_back((log_time_ns, Err(reason))),
            }
        } else if let Some(c) = s.camera_topics.iter().position(|t| t.gt_labels == topic)
            && let Ok(image) = decode::<Image>(data)
            && image.encoding == "mono8"
            && image.step == image.width
            && image.data.len() == (image.width * image.height) as usize
        {
            self.has_labels[c] = true;
            self.labels[c].push_back((image.header.stamp.to_ns(), image.data));
        }
    }

    /// Builds the oldest pending scan's frame if no later image can still match it.
    fn ready(&mut self, now_ns: Option<u64>) -> Option<Result<SensorFrame, SensorError>> {
        let s = self.layout;
        let scan = self.pending.front()?;
        if let Some(now) = now_ns
            && now <= scan.stamp_ns.saturating_add(s.tolerance_ns)
        {
            return None;
        }
        let scan = self.pending.pop_front()?;
        let mut images = Vec::with_capacity(s.cameras.len());
        for c in 0..s.cameras.len() {
            let image = match nearest(&self.images[c], scan.stamp_ns, s.tolerance_ns) {
                Some(i) => match &self.images[c][i] {
                    (stamp_ns, Ok((width, height, _)))
                        if (*width, *height) != (s.cameras[c].camera.width, s.cameras[c].camera.height) =>
                    {
                        // Projected with another size's intrinsics, every label would land wrong.
                        let camera = &s.cameras[c].camera;
                        self.errors.push_back(SensorError::BadImage {
                            topic: s.camera_topics[c].image.clone(),
                            stamp_ns: *stamp_ns,
                            reason: format!(
                                "the image is {width}x{height} but its camera_info says {}x{}",
                                camera.width, camera.height
                            ),
                        });
                        None
                    }
                    (stamp_ns, Ok((width, height, rgb))) => {
                        let gt_labels = nearest(&self.labels[c], *stamp_ns, 1_000_000)
                            .map(|j| self.labels[c][j].1.clone())
                            .filter(|l| l.len() == (*width * *height) as usize);
                        Some(CameraImage {
                            stamp_ns: *stamp_ns,
                            width: *width,
                            height: *height,
                            rgb: rgb.clone(),
                            gt_labels,
                        })
                    }
                    (stamp_ns, Err(reason)) => {
                        self.errors.push_back(SensorError::BadImage {
                            topic: s.camera_topics[c].image.clone(),
                            stamp_ns: *stamp_ns,
                            reason: reason.clone(),
                        });
                        None
                    }
                },
                None => None,
            };
            images.push(image);
        }
        let gt_map_from_lidar = nearest(&self.poses, scan.stamp_ns, 1_000_000).map(|i| self.poses[i].1);
        let odom_from_lidar = match &s.odometry {
            Ok(odometry) => interpolate(&self.odometry, scan.stamp_ns)
                .map(|odom_from_base| odom_from_base * odometry.base_from_lidar),
            Err(_) => None,
        };
        // Forget what no later scan can match.
        let horizon = scan.stamp_ns.saturating_sub(s.tolerance_ns);
        for buffer in &mut self.images {
            while buffer.front().is_some_and(|(t, _)| *t < horizon) {
                buffer.pop_front();
            }
        }
        for buffer in &mut self.labels {
            while buffer.front().is_some_and(|(t, _)| *t < horizon) {
                buffer.pop_front();
            }
        }
        while self.poses.front().is_some_and(|(t, _)| *t < horizon) {
            self.poses.pop_front();
        }
        // Keep the last sample before the horizon: the next scan interpolates from it.
        while self.odometry.get(1).is_some_and(|(t, _)| *t < horizon) {
            self.odometry.pop_front();
        }
        Some(match scan.points {
            Ok((points_lidar, point_times_s)) => Ok(SensorFrame {
                index: scan.index,
                stamp_ns: scan.stamp_ns,
                points_lidar,
                point_times_s,
                images,
                gt_map_from_lidar,
                odom_from_lidar,
            }),
            Err(reason) => Err(SensorError::BadFrame { index: scan.index, stamp_ns: scan.stamp_ns, reason }),
        })
    }
}

impl Iterator for Frames<'_> {
    type Item = Result<SensorFrame, SensorError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(error) = self.matcher.errors.pop_front() {
                return Some(Err(error));
            }
            if self.finished {
                return self.matcher.ready(None);
            }
            match self.messages.next() {
                None => self.finished = true,
                Some(Err(e)) => {
                    // A broken file ends the stream: what came before is still delivered.
                    self.finished = true;
                    self.matcher.errors.push_back(SensorError::Bag(e));
                }
                Some(Ok(message)) => {
                    let now = message.log_time_ns;
                    let (topic, message_type) = (message.topic.to_owned(), message.message_type.to_owned());
                    self.matcher.take(&topic, &message_type, now, &message.data);
                    if let Some(frame) = self.matcher.ready(Some(now)) {
                        return Some(frame);
                    }
                }
            }
        }
    }
}
