//! A Zenoh session to a robot's router (rmw_zenohd), seen as a ROS 2 node: topics in through one
//! bounded channel, messages out with rmw_zenoh's keys and attachments.

use crate::attachment::Attachment;
use crate::names::{EntityKind, liveliness_token, parse_topic_key, topic_key, type_hash};
use planloc_bag::{RosMessage, encode};
use planloc_config::{Ros2Config, RosDistro};
use sha2::{Digest, Sha256};
use std::marker::PhantomData;
use std::sync::atomic::{AtomicI64, AtomicU32, AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use zenoh::Wait;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::query::ReplyKeyExpr;

/// A message bigger than this is refused by the session (a full-size image is about 1 MiB, a
/// 128-beam scan a few MiB).
pub const MAX_MESSAGE_BYTES: usize = 64 << 20;

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("ros2 zenoh config: {0}")]
    Config(String),
    #[error("cannot reach the robot's Zenoh router at {endpoints:?}: {reason}")]
    Open { endpoints: Vec<String>, reason: String },
    #[error("{topic}: {reason}")]
    Topic { topic: String, reason: String },
}

/// One message as it arrived.
#[derive(Debug, Clone)]
pub struct TopicMessage {
    /// With its leading `/`.
    pub topic: String,
    pub ros_type: String,
    /// Wall-clock nanoseconds since the epoch at arrival.
    pub received_ns: u64,
    /// CDR, encapsulation header included.
    pub payload: Vec<u8>,
}

/// The robot's ROS 2 graph, reached through its router.
pub struct RosLink {
    session: zenoh::Session,
    domain_id: u32,
    distro: RosDistro,
    node_name: String,
    zid: String,
    next_entity: AtomicU32,
    tokens: Mutex<Vec<LivelinessToken>>,
    subscribers: Mutex<Vec<Subscriber<()>>>,
}

pub(crate) fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

impl RosLink {
    /// Connects as a Zenoh client of the router(s) in `config.connect` and announces the node
    /// `node_name`. A client, not a peer: everything goes through the robot's router, so planloc
    /// needs no open port on the robot.
    pub fn open(config: &Ros2Config, node_name: &str) -> Result<RosLink, LinkError> {
        let mut z = zenoh::Config::default();
        let mut set = |key: &str, value: serde_json::Value| {
            z.insert_json5(key, &value.to_string()).map_err(|e| LinkError::Config(format!("{key}: {e}")))
        };
        set("mode", serde_json::json!("client"))?;
        set("connect/endpoints", serde_json::json!(config.connect))?;
        set("scouting/multicast/enabled", serde_json::json!(false))?;
        set("transport/link/rx/max_message_size", serde_json::json!(MAX_MESSAGE_BYTES))?;
        let session = zenoh::open(z)
            .wait()
            .map_err(|e| LinkError::Open { endpoints: config.connect.clone(), reason: e.to_string() })?;
        let link = RosLink {
            zid: session.zid().to_string(),
            session,
            domain_id: config.domain_id,
            distro: config.distro,
            node_name: node_name.into(),
            next_entity: AtomicU32::new(1),
            tokens: Mutex::new(Vec::new()),
            subscribers: Mutex::new(Vec::new()),
        };
        link.announce(0, EntityKind::Node, None);
        Ok(link)
    }

    /// Declares a liveliness token; a token that cannot be declared only hides planloc from
    /// `ros2 node list`, so it is logged, not fatal.
    fn announce(&self, entity_id: u32, kind: EntityKind, topic: Option<(&str, &str, &str)>) {
        let Some(key) = liveliness_token(self.domain_id, &self.zid, 0, entity_id, kind, &self.node_name, topic) else {
            return;
        };
        match self.session.liveliness().declare_token(key.clone()).wait() {
            Ok(token) => lock(&self.tokens).push(token),
            Err(e) => tracing::warn!("liveliness token {key}: {e}"),
        }
    }

    /// Subscribes to `topic` of any type and hash; every message goes into `sender`. When the
    /// channel is full the message is dropped and counted in `dropped` (a robot that cannot keep
    /// up skips scans rather than queueing them without bound).
    pub fn subscribe(
        &self,
        topic: &str,
        sender: SyncSender<TopicMessage>,
        dropped: Arc<AtomicU64>,
    ) -> Result<(), LinkError> {
        let bare = topic.strip_prefix('/').unwrap_or(topic);
        let key = format!("{}/{bare}/*/*", self.domain_id);
        let wanted = topic.to_owned();
        let subscriber = self
            .session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                // `*/*` also matches a topic one chunk longer with a non-type chunk: check.
                let Some((_, topic, ros_type, _)) = parse_topic_key(sample.key_expr().as_str()) else { return };
                if topic != wanted {
                    return;
                }
                let message = TopicMessage {
                    topic,
                    ros_type,
                    received_ns: now_ns(),
                    payload: sample.payload().to_bytes().into_owned(),
                };
                if let Err(TrySendError::Full(_)) = sender.try_send(message) {
                    dropped.fetch_add(1, Ordering::Relaxed);
                }
            })
            .wait()
            .map_err(|e| LinkError::Topic { topic: topic.into(), reason: e.to_string() })?;
        lock(&self.subscribers).push(subscriber);
        let entity = self.next_entity.fetch_add(1, Ordering::Relaxed);
        // Which type the robot publishes is unknown until its first message: the token names
        // the type planloc expects most (a subscription token only helps `ros2 topic info`).
        let expected = expected_type(topic);
        let hash = type_hash(self.distro, &expected).unwrap_or("TypeHashNotSupported");
        self.announce(entity, EntityKind::Subscription, Some((topic, &expected, hash)));
        Ok(())
    }

    /// The messages publication caches hold for `topic` (what rmw_zenoh keeps for a
    /// transient-local publisher such as `/tf_static`'s), fetched once; empty if none answers
    /// within `timeout`.
    pub fn fetch_history(&self, topic: &str, timeout: Duration) -> Vec<TopicMessage> {
        let bare = topic.strip_prefix('/').unwrap_or(topic);
        // The caches answer under `<key>/@adv/pub/<zid>/<eid>/…` with samples on `<key>` itself.
        let selector = format!("{}/{bare}/*/*/@adv/pub/**", self.domain_id);
        let replies = match self.session.get(selector.clone()).accept_replies(ReplyKeyExpr::Any).timeout(timeout).wait()
        {
            Ok(replies) => replies,
            Err(e) => {
                tracing::warn!("{topic}: history query failed: {e}");
                return Vec::new();
            }
        };
        let mut messages = Vec::new();
        // Bounded: a cache keeps a few samples each, and a graph has few publishers of a topic.
        while let Ok(reply) = replies.recv()
            && messages.len() < 10_000
        {
            let Ok(sample) = reply.result() else { continue };
            if let Some((_, found, ros_type, _)) = parse_topic_key(sample.key_expr().as_str())
                && found == topic
            {
                messages.push(TopicMessage {
                    topic: found,
                    ros_type,
                    received_ns: now_ns(),
                    payload: sample.payload().to_bytes().into_owned(),
                });
            }
        }
        messages
    }

    /// A publisher of `M` on `topic`, under the type hash of the configured distro.
    pub fn publisher<M: RosMessage>(&self, topic: &str) -> Result<RosPublisher<M>, LinkError> {
        let hash = type_hash(self.distro, M::TYPE).ok_or_else(|| LinkError::Topic {
            topic: topic.into(),
            reason: format!("no type hash known for {}", M::TYPE),
        })?;
        let key = topic_key(self.domain_id, topic, M::TYPE, hash)
            .ok_or_else(|| LinkError::Topic { topic: topic.into(), reason: "not a topic name".into() })?;
        let publisher = self
            .session
            .declare_publisher(key.clone())
            // Poses and tf are small and each one matters to whoever listens: wait for room
            // rather than drop (zenoh's default) when the link is busy.
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .map_err(|e| LinkError::Topic { topic: topic.into(), reason: e.to_string() })?;
        let entity = self.next_entity.fetch_add(1, Ordering::Relaxed);
        self.announce(entity, EntityKind::Publisher, Some((topic, M::TYPE, hash)));
        let digest = Sha256::digest(format!("{}/{entity}", self.zid));
        let mut gid = [0u8; 16];
        gid.copy_from_slice(&digest[..16]);
        Ok(RosPublisher { publisher, sequence: AtomicI64::new(0), gid, _message: PhantomData })
    }
}

/// The type a subscription is most likely to receive, by the usual topic names.
fn expected_type(topic: &str) -> String {
    use planloc_bag::{CameraInfo, CompressedImage, Image, PointCloud2, TFMessage};
    let ros_type = if topic.ends_with("camera_info") {
        CameraInfo::TYPE
    } else if topic.ends_with("/compressed") {
        CompressedImage::TYPE
    } else if topic.starts_with("/tf") {
        TFMessage::TYPE
    } else if topic.contains("image") {
        Image::TYPE
    } else if topic.contains("pose") {
        planloc_bag::PoseWithCovarianceStamped::TYPE
    } else {
        PointCloud2::TYPE
    };
    ros_type.into()
}

/// Publishes one message type on one topic.
pub struct RosPublisher<M> {
    publisher: zenoh::pubsub::Publisher<'static>,
    sequence: AtomicI64,
    gid: [u8; 16],
    _message: PhantomData<fn(&M)>,
}

impl<M: RosMessage> RosPublisher<M> {
    pub fn publish(&self, message: &M) -> Result<(), LinkError> {
        let sequence_number = self.sequence.fetch_add(1, Ordering::Relaxed) + 1;
        let attachment = Attachment { sequence_number, source_timestamp_ns: now_ns() as i64, gid: self.gid }.to_bytes();
        self.publisher
            .put(encode(message))
            .attachment(attachment)
            .wait()
            .map_err(|e| LinkError::Topic { topic: self.publisher.key_expr().to_string(), reason: e.to_string() })
    }
}

fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // A panic elsewhere while holding the lock leaves plain data behind, still usable.
    mutex.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}
