//! A robot's sensors live, from its ROS 2 graph over Zenoh (rmw_zenoh): the same topics as a
//! bag's, taken as they come. The calibration is gathered first (each camera's camera_info, the
//! static transforms from the publishers' caches, a first scan for the LiDAR's frame); the
//! messages of that wait are kept and played into the first frames, so no scan is lost to it.

use super::{
    CameraCalibration, GROUND_TRUTH_POSE_TOPIC, Matcher, SensorError, SensorFrame, SensorLayout, camera_topics,
    no_lidar,
};
use planloc_bag::messages::{CameraInfo, PointCloud2, TFMessage};
use planloc_bag::{RosMessage, decode, same_type};
use planloc_config::{Ros2Config, SensorTopics};
use planloc_ros2::{RosLink, TopicMessage};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, sync_channel};
use std::time::{Duration, Instant};

/// Messages waiting between the Zenoh threads and the pipeline: at 5 Hz with three cameras
/// (about 40 messages a second) tens of seconds; beyond it messages are dropped and counted.
const CHANNEL_MESSAGES: usize = 1_024;

/// Messages kept while the calibration is gathered (a few seconds of a robot's topics).
const MAX_CALIBRATION_MESSAGES: usize = 2_000;

/// How long a scan waits, in wall time, for images that have not come.
const LATE_IMAGE_MARGIN: Duration = Duration::from_millis(100);

/// How often the stream looks at the stop flag and the clock while no message comes.
const POLL: Duration = Duration::from_millis(20);

/// A robot's live topics as a sensor source.
pub struct LiveSensors {
    input: String,
    pub layout: SensorLayout,
    receiver: Receiver<TopicMessage>,
    /// What came while the calibration was gathered, played first.
    held: Vec<TopicMessage>,
    /// Messages dropped because the pipeline fell behind.
    pub dropped: Arc<AtomicU64>,
    idle_timeout: Option<Duration>,
    stop: Arc<AtomicBool>,
}

impl LiveSensors {
    /// Subscribes to the sensor topics and waits up to `ros.calibration_timeout_s` for the
    /// calibration. Cameras still uncalibrated then are left out (listed in
    /// `layout.missing_cameras`); no scan at all is an error.
    pub fn connect(
        link: &RosLink,
        topics: &SensorTopics,
        ros: &Ros2Config,
        stop: Arc<AtomicBool>,
    ) -> Result<LiveSensors, SensorError> {
        let input = format!("live ROS 2 (domain {} via {})", ros.domain_id, ros.connect.join(", "));
        let (sender, receiver) = sync_channel(CHANNEL_MESSAGES);
        let dropped = Arc::new(AtomicU64::new(0));
        let mut wanted = vec![topics.lidar_points.clone(), topics.tf_static.clone(), topics.tf.clone()];
        for camera in &topics.cameras {
            let t = camera_topics(camera);
            wanted.extend([t.image, t.info, t.gt_labels]);
        }
        // A simulated robot's ground truth, for scoring; a real robot has none.
        wanted.push(GROUND_TRUTH_POSE_TOPIC.into());
        for topic in &wanted {
            link.subscribe(topic, sender.clone(), dropped.clone())?;
        }
        // Static transforms are published once, transient local: ask the publishers' caches.
        let mut held: Vec<TopicMessage> = link.fetch_history(&topics.tf_static, Duration::from_secs(2));
        let deadline = Instant::now() + Duration::from_secs_f64(ros.calibration_timeout_s);
        let mut calibration = Calibration::default();
        for message in &held {
            calibration.see(topics, message);
        }
        let mut layout = None;
        while Instant::now() < deadline && !stop.load(Ordering::Relaxed) {
            if calibration.changed {
                calibration.changed = false;
                let candidate = calibration.layout(&input, topics)?;
                let complete = candidate.as_ref().is_some_and(|l| l.missing_cameras.is_empty());
                layout = candidate;
                if complete {
                    break;
                }
            }
            match receiver.recv_timeout(POLL) {
                Ok(message) => {
                    calibration.see(topics, &message);
                    if held.len() < MAX_CALIBRATION_MESSAGES {
                        held.push(message);
                    } else {
                        dropped.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
        let layout = match layout.or(calibration.layout(&input, topics)?) {
            Some(layout) => layout,
            None => return Err(no_lidar(&input, topics, &calibration.present)),
        };
        let idle_timeout = (ros.idle_timeout_s > 0.0).then(|| Duration::from_secs_f64(ros.idle_timeout_s));
        Ok(LiveSensors { input, layout, receiver, held, dropped, idle_timeout, stop })
    }

    pub fn cameras(&self) -> &[CameraCalibration] {
        self.layout.cameras()
    }

    /// Where the input comes from, for messages.
    pub fn input(&self) -> &str {
        &self.input
    }

    /// The frames as they come, until the stop flag is set, the link closes or no scan has
    /// come for the idle timeout.
    pub fn frames(&mut self) -> LiveFrames<'_> {
        let held = std::mem::take(&mut self.held);
        LiveFrames {
            matcher: Matcher::new(&self.layout),
            receiver: &self.receiver,
            held: held.into_iter(),
            idle_timeout: self.idle_timeout,
            stop: &self.stop,
            last_scan: Instant::now(),
            finished: false,
        }
    }
}

/// What the calibration wait has seen so far.
#[derive(Default)]
struct Calibration {
    /// Topics seen, with their types.
    present: Vec<(String, String)>,
    static_transforms: Vec<planloc_bag::messages::TransformStamped>,
    /// Each camera_info topic's first message.
    infos: Vec<(String, CameraInfo)>,
    lidar_frame: Option<String>,
    changed: bool,
}

impl Calibration {
    fn see(&mut self, topics: &SensorTopics, message: &TopicMessage) {
        if !self.present.iter().any(|(name, _)| *name == message.topic) {
            self.present.push((message.topic.clone(), message.ros_type.clone()));
            self.changed = true;
        }
        if message.topic == topics.tf_static && same_type(&message.ros_type, TFMessage::TYPE) {
            if let Ok(tf) = decode::<TFMessage>(&message.payload) {
                // A broadcaster that repeats itself adds nothing.
                for t in tf.transforms {
                    if !self.static_transforms.contains(&t) && self.static_transforms.len() < 10_000 {
                        self.static_transforms.push(t);
                        self.changed = true;
                    }
                }
            }
        } else if message.topic == topics.lidar_points && self.lidar_frame.is_none() {
            if let Ok(cloud) = decode::<PointCloud2>(&message.payload) {
                self.lidar_frame = Some(cloud.header.frame_id);
                self.changed = true;
            }
        } else if topics.cameras.iter().any(|c| c.camera_info == message.topic)
            && !self.infos.iter().any(|(topic, _)| *topic == message.topic)
            && let Ok(info) = decode::<CameraInfo>(&message.payload)
        {
            self.infos.push((message.topic.clone(), info));
            self.changed = true;
        }
    }

    /// The layout from what was seen; `None` before a first scan.
    fn layout(&self, input: &str, topics: &SensorTopics) -> Result<Option<SensorLayout>, SensorError> {
        if self.lidar_frame.is_none() {
            return Ok(None);
        }
        let infos: Vec<Option<CameraInfo>> = topics
            .cameras
            .iter()
            .map(|c| self.infos.iter().find(|(topic, _)| *topic == c.camera_info).map(|(_, info)| info.clone()))
            .collect();
        SensorLayout::new(input, topics, &self.present, &self.static_transforms, &infos, self.lidar_frame.clone())
            .map(Some)
    }
}

/// Streaming iterator over live [`SensorFrame`]s.
pub struct LiveFrames<'a> {
    matcher: Matcher<'a>,
    receiver: &'a Receiver<TopicMessage>,
    held: std::vec::IntoIter<TopicMessage>,
    idle_timeout: Option<Duration>,
    stop: &'a AtomicBool,
    last_scan: Instant,
    finished: bool,
}

impl Iterator for LiveFrames<'_> {
    type Item = Result<SensorFrame, SensorError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(error) = self.matcher.errors.pop_front() {
                return Some(Err(error));
            }
            if self.finished {
                return self.matcher.ready(None);
            }
            if self.stop.load(Ordering::Relaxed) {
                self.finished = true;
                continue;
            }
            let message = match self.held.next() {
                Some(message) => Ok(message),
                None => self.receiver.recv_timeout(POLL),
            };
            match message {
                Ok(message) => {
                    if message.topic == self.matcher.layout.lidar_topic {
                        self.last_scan = Instant::now();
                    }
                    self.matcher.take(&message.topic, &message.ros_type, message.received_ns, &message.payload);
                    let now = self.matcher.latest_stamp_ns;
                    let ready = if self.matcher.front_is_complete() { None } else { Some(now) };
                    if let Some(frame) = self.matcher.ready(ready) {
                        return Some(frame);
                    }
                }
                Err(RecvTimeoutError::Timeout) => {
                    // Images that have not come within the tolerance (and a margin for the
                    // transport) will not: the scan goes on without them.
                    let waited = self.matcher.tolerance() + LATE_IMAGE_MARGIN;
                    if self.matcher.pending.front().is_some_and(|scan| scan.arrived.elapsed() > waited) {
                        return self.matcher.ready(None);
                    }
                    if self.idle_timeout.is_some_and(|idle| self.last_scan.elapsed() > idle) {
                        tracing::info!("no scan for {:?}: the mission ends", self.idle_timeout.unwrap_or_default());
                        self.finished = true;
                    }
                }
                Err(RecvTimeoutError::Disconnected) => self.finished = true,
            }
        }
    }
}
