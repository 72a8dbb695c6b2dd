//! `BagWriter`: a rosbag2 bag directory holding one chunked, zstd-compressed MCAP file and,
//! once finished, the `metadata.yaml` that ROS 2 tools and Python `rosbags` open it by.

use std::collections::BTreeMap;
use std::collections::btree_map::Entry;
use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::cdr::{RosMessage, encode};
use crate::error::BagError;
use crate::reader::TopicInfo;

/// rosbag2 metadata version 5 is what ROS 2 Humble writes; Jazzy and `rosbags` read it too.
const METADATA_VERSION: u32 = 5;

/// What a finished bag holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BagSummary {
    pub bag_dir: PathBuf,
    pub mcap_path: PathBuf,
    /// Sorted by topic name.
    pub topics: Vec<TopicInfo>,
    pub message_count: u64,
    /// First and last log time, `None` for a bag without messages.
    pub log_time_range_ns: Option<(u64, u64)>,
}

struct WriterTopic {
    message_type: &'static str,
    channel_id: u16,
    message_count: u64,
}

/// Writes one rosbag2 bag. Call [`BagWriter::finish`]: a writer that is only dropped leaves a
/// complete `.mcap` but no `metadata.yaml`.
pub struct BagWriter {
    bag_dir: PathBuf,
    mcap_name: String,
    mcap_path: PathBuf,
    mcap: mcap::Writer<BufWriter<File>>,
    topics: BTreeMap<String, WriterTopic>,
    message_count: u64,
    log_time_range_ns: Option<(u64, u64)>,
}

impl BagWriter {
    /// Creates `bag_dir` (it may exist if empty) and `bag_dir/<dirname>.mcap` inside it.
    pub fn create(bag_dir: &Path) -> Result<BagWriter, BagError> {
        let bag_error = |problem: String| BagError::Bag { path: bag_dir.to_path_buf(), problem };
        let Some(dir_name) = bag_dir.file_name().and_then(|n| n.to_str()) else {
            return Err(bag_error("a bag directory needs a UTF-8 final name (it names the .mcap inside)".into()));
        };
        let io =
            |action: &'static str, source: std::io::Error| BagError::Io { action, path: bag_dir.to_path_buf(), source };
        match fs::create_dir(bag_dir) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                let mut entries = fs::read_dir(bag_dir).map_err(|e| io("list", e))?;
                if entries.next().is_some() {
                    return Err(bag_error(
                        "already exists and is not empty; pick a new bag directory or remove it".into(),
                    ));
                }
            }
            Err(e) => return Err(io("create bag directory", e)),
        }
        let mcap_name = format!("{dir_name}.mcap");
        let mcap_path = bag_dir.join(&mcap_name);
        let file = File::create(&mcap_path).map_err(|source| BagError::Io {
            action: "create",
            path: mcap_path.clone(),
            source,
        })?;
        let options = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("planloc-bag/", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            // Single-threaded zstd: the bytes then do not depend on the machine's core count.
            .compression_threads(0);
        let mcap = options.create(BufWriter::new(file)).map_err(|source| BagError::Mcap {
            path: mcap_path.clone(),
            doing: "starting the MCAP file",
            source,
        })?;
        Ok(BagWriter {
            bag_dir: bag_dir.to_path_buf(),
            mcap_name,
            mcap_path,
            mcap,
            topics: BTreeMap::new(),
            message_count: 0,
            log_time_range_ns: None,
        })
    }

    /// Appends `message` to `topic`; the first message on a topic fixes its type.
    /// Log times need not be in order; readers sort by them.
    pub fn write<M: RosMessage>(&mut self, topic: &str, log_time_ns: u64, message: &M) -> Result<(), BagError> {
        let t = topic_for::<M>(&mut self.topics, &mut self.mcap, &self.mcap_path, topic)?;
        let header = mcap::records::MessageHeader {
            channel_id: t.channel_id,
            // Per-topic sequence numbers, as rosbag2 counts them; wraps like theirs would.
            sequence: t.message_count as u32,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.mcap.write_to_known_channel(&header, &encode(message)).map_err(|source| BagError::Mcap {
            path: self.mcap_path.clone(),
            doing: "writing a message",
            source,
        })?;
        t.message_count += 1;
        self.message_count += 1;
        self.log_time_range_ns = Some(match self.log_time_range_ns {
            None => (log_time_ns, log_time_ns),
            Some((first, last)) => (first.min(log_time_ns), last.max(log_time_ns)),
        });
        Ok(())
    }

    /// Closes the MCAP file (summary, indexes) and writes `metadata.yaml`.
    pub fn finish(self) -> Result<BagSummary, BagError> {
        let BagWriter { bag_dir, mcap_name, mcap_path, mut mcap, topics, message_count, log_time_range_ns } = self;
        mcap.finish().map_err(|source| BagError::Mcap {
            path: mcap_path.clone(),
            doing: "finishing the MCAP file",
            source,
        })?;
        mcap.into_inner()
            .into_inner()
            .map_err(|e| e.into_error())
            .and_then(|mut f| f.flush())
            .map_err(|source| BagError::Io { action: "flush", path: mcap_path.clone(), source })?;
        let topics: Vec<TopicInfo> = topics
            .into_iter()
            .map(|(name, t)| TopicInfo {
                name,
                message_type: t.message_type.to_string(),
                message_count: t.message_count,
            })
            .collect();
        let yaml = metadata_yaml(&mcap_name, &topics, message_count, log_time_range_ns);
        let yaml_path = bag_dir.join("metadata.yaml");
        fs::write(&yaml_path, yaml).map_err(|source| BagError::Io { action: "write", path: yaml_path, source })?;
        Ok(BagSummary { bag_dir, mcap_path, topics, message_count, log_time_range_ns })
    }
}

/// The topic's bookkeeping, registering its schema and channel on first use.
fn topic_for<'t, M: RosMessage>(
    topics: &'t mut BTreeMap<String, WriterTopic>,
    mcap: &mut mcap::Writer<BufWriter<File>>,
    mcap_path: &Path,
    topic: &str,
) -> Result<&'t mut WriterTopic, BagError> {
    let mcap_error = |doing, source| BagError::Mcap { path: mcap_path.to_path_buf(), doing, source };
    match topics.entry(topic.to_string()) {
        Entry::Occupied(entry) => {
            let t = entry.into_mut();
            if t.message_type != M::TYPE {
                return Err(BagError::TopicTypeConflict {
                    path: mcap_path.to_path_buf(),
                    topic: topic.to_string(),
                    existing: t.message_type,
                    requested: M::TYPE,
                });
            }
            Ok(t)
        }
        Entry::Vacant(entry) => {
            let schema_id = mcap
                .add_schema(M::TYPE, "ros2msg", M::DEFINITION.as_bytes())
                .map_err(|e| mcap_error("adding a schema", e))?;
            // rosbag2 keeps each topic's QoS here; empty means "use the defaults".
            let metadata = BTreeMap::from([("offered_qos_profiles".into(), offered_qos_profiles(topic))]);
            let channel_id =
                mcap.add_channel(schema_id, topic, "cdr", &metadata).map_err(|e| mcap_error("adding a channel", e))?;
            Ok(entry.insert(WriterTopic { message_type: M::TYPE, channel_id, message_count: 0 }))
        }
    }
}

/// The QoS a topic is recorded with, in rosbag2's YAML. `/tf_static` is latched: its broadcasters
/// offer transient-local durability, and `ros2 bag play` must offer it the same way, or tf2's
/// transient-local subscribers never get the transforms published before they joined. Every other
/// topic: empty, which rosbag2 reads as its defaults (reliable, volatile).
pub(crate) fn offered_qos_profiles(topic: &str) -> String {
    if topic != "/tf_static" && !topic.ends_with("/tf_static") {
        return String::new();
    }
    // Humble's encoding: history 1 keep last, reliability 1 reliable, durability 1 transient
    // local, liveliness 1 automatic; durations of i32::MAX s and u32::MAX ns are infinite.
    let infinite = "\n    sec: 2147483647\n    nsec: 4294967295";
    format!(
        "- history: 1\n  depth: 1\n  reliability: 1\n  durability: 1\n  deadline:{infinite}\n  \
         lifespan:{infinite}\n  liveliness: 1\n  liveliness_lease_duration:{infinite}\n  \
         avoid_ros_namespace_conventions: false"
    )
}

/// A YAML double-quoted scalar.
fn quoted(text: &str) -> String {
    let mut out = String::with_capacity(text.len() + 2);
    out.push('"');
    for c in text.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            c if c.is_control() => out.push_str(&format!("\\u{:04x}", u32::from(c))),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// rosbag2's `metadata.yaml`, written by hand so the bytes depend only on the inputs.
fn metadata_yaml(
    mcap_name: &str,
    topics: &[TopicInfo],
    message_count: u64,
    log_time_range_ns: Option<(u64, u64)>,
) -> String {
    let (start_ns, end_ns) = log_time_range_ns.unwrap_or((0, 0));
    // rosbag2 stores last minus first; readers add the final message's nanosecond back.
    let duration_ns = end_ns - start_ns;
    let file = quoted(mcap_name);
    let mut y = String::new();
    y.push_str("rosbag2_bagfile_information:\n");
    y.push_str(&format!("  version: {METADATA_VERSION}\n"));
    y.push_str("  storage_identifier: mcap\n");
    y.push_str(&format!("  duration:\n    nanoseconds: {duration_ns}\n"));
    y.push_str(&format!("  starting_time:\n    nanoseconds_since_epoch: {start_ns}\n"));
    y.push_str(&format!("  message_count: {message_count}\n"));
    if topics.is_empty() {
        y.push_str("  topics_with_message_count: []\n");
    } else {
        y.push_str("  topics_with_message_count:\n");
    }
    for t in topics {
        y.push_str("    - topic_metadata:\n");
        y.push_str(&format!("        name: {}\n", quoted(&t.name)));
        y.push_str(&format!("        type: {}\n", quoted(&t.message_type)));
        y.push_str("        serialization_format: cdr\n");
        y.push_str(&format!("        offered_qos_profiles: {}\n", quoted(&offered_qos_profiles(&t.name))));
        y.push_str(&format!("      message_count: {}\n", t.message_count));
    }
    y.push_str("  compression_format: \"\"\n");
    y.push_str("  compression_mode: \"\"\n");
    y.push_str(&format!("  relative_file_paths:\n    - {file}\n"));
    y.push_str("  files:\n");
    y.push_str(&format!("    - path: {file}\n"));
    y.push_str(&format!("      starting_time:\n        nanoseconds_since_epoch: {start_ns}\n"));
    y.push_str(&format!("      duration:\n        nanoseconds: {duration_ns}\n"));
    y.push_str(&format!("      message_count: {message_count}\n"));
    y
}
