//! rosbag2's sqlite3 storage (`.db3`, the default before ROS 2 Iron): a `topics` table (id,
//! name, type, serialization format, QoS) and a `messages` table (id, topic id, timestamp, CDR
//! blob).
//!
//! Opening reads every message's id, topic, time and size (not its data) and sorts them by
//! time: a few bytes a message, and no reliance on the bag having a time index. Each message's
//! data is then fetched by its id as the iterator reaches it.

use std::collections::{BTreeMap, BTreeSet};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use rusqlite::{Connection, OpenFlags};

use crate::error::BagError;
use crate::reader::{ChannelInfo, RawMessage};

/// A bag holds at most this many messages (an hour of a busy robot is a few hundred thousand).
const MAX_MESSAGES: u64 = 20_000_000;
/// One message's data is at most this (a 4K RGB image is 25 MB).
const MAX_MESSAGE_BYTES: i64 = 512 << 20;
/// Every SQLite 3 database starts with these 16 bytes.
const SQLITE_MAGIC: &[u8; 16] = b"SQLite format 3\0";

/// Whether `path` is an SQLite database (by its first bytes).
pub(crate) fn is_sqlite(path: &Path) -> Result<bool, BagError> {
    let mut file =
        std::fs::File::open(path).map_err(|source| BagError::Io { action: "open", path: path.into(), source })?;
    let mut magic = [0u8; 16];
    match file.read_exact(&mut magic) {
        Ok(()) => Ok(&magic == SQLITE_MAGIC),
        // Too short for either format: the MCAP reader says so.
        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => Ok(false),
        Err(source) => Err(BagError::Io { action: "read", path: path.into(), source }),
    }
}

/// Where a message is, by time.
#[derive(Debug, Clone, Copy)]
struct IndexEntry {
    log_time_ns: u64,
    id: i64,
    channel: u16,
}

/// An open `.db3` file.
pub(crate) struct Db3File {
    path: PathBuf,
    /// Behind a mutex so that a `BagReader` can be shared between threads (a connection can be
    /// sent, not shared).
    connection: Mutex<Connection>,
    pub(crate) channels: BTreeMap<u16, ChannelInfo>,
    pub(crate) counts: BTreeMap<u16, u64>,
    index: Vec<IndexEntry>,
}

impl Db3File {
    /// Opens a `.db3` read-only and indexes its messages by time.
    pub(crate) fn open(path: &Path) -> Result<Db3File, BagError> {
        let sqlite_error = |doing, source| BagError::Sqlite { path: path.into(), doing, source: Box::new(source) };
        let bag_error = |problem: String| BagError::Bag { path: path.into(), problem };
        let connection =
            Connection::open_with_flags(path, OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX)
                .map_err(|e| sqlite_error("opening", e))?;
        let has_table = |name: &str| -> Result<bool, BagError> {
            connection
                .query_row("SELECT count(*) FROM sqlite_master WHERE type = 'table' AND name = ?1", [name], |row| {
                    row.get::<_, i64>(0)
                })
                .map(|n| n > 0)
                .map_err(|e| sqlite_error("listing its tables", e))
        };
        if !has_table("topics")? || !has_table("messages")? {
            return Err(bag_error(
                "is an SQLite database without the tables `topics` and `messages`: not a rosbag2 bag".into(),
            ));
        }
        let mut channels = BTreeMap::new();
        {
            let mut statement = connection
                .prepare("SELECT id, name, type, serialization_format FROM topics")
                .map_err(|e| sqlite_error("reading its topics", e))?;
            let rows = statement
                .query_map([], |row| {
                    Ok((row.get::<_, i64>(0)?, row.get::<_, String>(1)?, row.get::<_, String>(2)?, row.get(3)?))
                })
                .map_err(|e| sqlite_error("reading its topics", e))?;
            for row in rows {
                let (id, topic, message_type, message_encoding) =
                    row.map_err(|e| sqlite_error("reading its topics", e))?;
                let id = u16::try_from(id)
                    .map_err(|_| bag_error(format!("topic {topic} has id {id}; planloc-bag reads ids 0 to 65535")))?;
                channels.insert(id, ChannelInfo { topic, message_type, message_encoding });
            }
        }
        let message_count: i64 = connection
            .query_row("SELECT count(*) FROM messages", [], |row| row.get(0))
            .map_err(|e| sqlite_error("counting its messages", e))?;
        if message_count as u64 > MAX_MESSAGES {
            return Err(bag_error(format!(
                "holds {message_count} messages; planloc-bag reads at most {MAX_MESSAGES} a file (split the bag)"
            )));
        }
        let mut index = Vec::with_capacity(message_count.max(0) as usize);
        let mut counts: BTreeMap<u16, u64> = BTreeMap::new();
        {
            let mut statement = connection
                .prepare("SELECT id, topic_id, timestamp, length(data) FROM messages")
                .map_err(|e| sqlite_error("indexing its messages", e))?;
            let mut rows = statement.query([]).map_err(|e| sqlite_error("indexing its messages", e))?;
            while let Some(row) = rows.next().map_err(|e| sqlite_error("indexing its messages", e))? {
                let read = |row: &rusqlite::Row<'_>| -> rusqlite::Result<(i64, i64, i64, Option<i64>)> {
                    Ok((row.get(0)?, row.get(1)?, row.get(2)?, row.get(3)?))
                };
                let (id, topic_id, timestamp, bytes) =
                    read(row).map_err(|e| sqlite_error("indexing its messages", e))?;
                let channel = u16::try_from(topic_id).ok().filter(|c| channels.contains_key(c)).ok_or_else(|| {
                    bag_error(format!("message {id} is on topic id {topic_id}, which the topics table lacks"))
                })?;
                let log_time_ns = u64::try_from(timestamp)
                    .map_err(|_| bag_error(format!("message {id} has the negative timestamp {timestamp}")))?;
                if bytes.is_none_or(|b| b > MAX_MESSAGE_BYTES) {
                    return Err(bag_error(format!(
                        "message {id} holds {} bytes of data; planloc-bag reads at most {MAX_MESSAGE_BYTES}",
                        bytes.map_or("no".to_string(), |b| b.to_string())
                    )));
                }
                if index.len() as u64 >= MAX_MESSAGES {
                    return Err(bag_error(format!("holds over {MAX_MESSAGES} messages (split the bag)")));
                }
                index.push(IndexEntry { log_time_ns, id, channel });
                *counts.entry(channel).or_default() += 1;
            }
        }
        // Time order; rows of one time in the order they were written.
        index.sort_by_key(|e| (e.log_time_ns, e.id));
        Ok(Db3File { path: path.into(), connection: Mutex::new(connection), channels, counts, index })
    }

    /// The messages (of `topic` only, if given), in log-time order.
    pub(crate) fn messages(&self, topic: Option<&str>) -> Db3Messages<'_> {
        let channels = topic.map(|topic| {
            self.channels.iter().filter(|(_, c)| c.topic == topic).map(|(id, _)| *id).collect::<BTreeSet<u16>>()
        });
        Db3Messages { file: self, channels, next: 0, failed: false }
    }

    fn data(&self, id: i64) -> Result<Vec<u8>, BagError> {
        // A poisoned lock means a thread panicked mid-query; the connection itself is still sound.
        let connection = self.connection.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let error =
            |source| BagError::Sqlite { path: self.path.clone(), doing: "reading a message", source: Box::new(source) };
        let mut statement = connection.prepare_cached("SELECT data FROM messages WHERE id = ?1").map_err(error)?;
        statement.query_row([id], |row| row.get::<_, Vec<u8>>(0)).map_err(error)
    }
}

/// Iterator over a `.db3`'s messages in log-time order; ends after the first error.
pub(crate) struct Db3Messages<'a> {
    file: &'a Db3File,
    /// The topic's channels, or `None` for every topic.
    channels: Option<BTreeSet<u16>>,
    next: usize,
    failed: bool,
}

impl<'a> Iterator for Db3Messages<'a> {
    type Item = Result<RawMessage<'a>, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let entry = loop {
            let entry = *self.file.index.get(self.next)?;
            self.next += 1;
            if self.channels.as_ref().is_none_or(|c| c.contains(&entry.channel)) {
                break entry;
            }
        };
        let channel = &self.file.channels[&entry.channel];
        match self.file.data(entry.id) {
            Ok(data) => Some(Ok(RawMessage {
                topic: &channel.topic,
                message_type: &channel.message_type,
                log_time_ns: entry.log_time_ns,
                // rosbag2's sqlite3 storage keeps only the time a message was received.
                publish_time_ns: entry.log_time_ns,
                data,
            })),
            Err(e) => {
                self.failed = true;
                Some(Err(e))
            }
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::messages::{Header, PointCloud2, TFMessage, Time};
    use crate::{BagReader, encode};

    /// Writes a `.db3` with rosbag2's schema (as rosbag2 Humble creates it): `messages` is
    /// (topic name, type, log time, CDR bytes), in the order given.
    pub(crate) fn write_db3(path: &Path, messages: &[(&str, &str, i64, Vec<u8>)]) {
        let db = Connection::open(path).unwrap();
        db.execute_batch(
            "CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL);
             CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
                 serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);
             CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL,
                 timestamp INTEGER NOT NULL, data BLOB NOT NULL);
             CREATE INDEX timestamp_idx ON messages (timestamp ASC);",
        )
        .unwrap();
        let mut topics: Vec<&str> = Vec::new();
        for (topic, message_type, timestamp, data) in messages {
            let id = match topics.iter().position(|t| t == topic) {
                Some(i) => i + 1,
                None => {
                    topics.push(topic);
                    db.execute(
                        "INSERT INTO topics VALUES (?1, ?2, ?3, 'cdr', '')",
                        (topics.len() as i64, topic, message_type),
                    )
                    .unwrap();
                    topics.len()
                }
            };
            db.execute(
                "INSERT INTO messages (topic_id, timestamp, data) VALUES (?1, ?2, ?3)",
                (id as i64, timestamp, data),
            )
            .unwrap();
        }
    }

    fn cloud_at(sec: i32) -> PointCloud2 {
        PointCloud2::from_xyz(Header { stamp: Time { sec, nanosec: 0 }, frame_id: "lidar".into() }, &[[1.0, 2.0, 3.0]])
    }

    #[test]
    fn a_db3_bag_reads_in_time_order_by_topic_and_whole() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("bag_0.db3");
        let cloud_type = "sensor_msgs/msg/PointCloud2";
        let tf_type = "tf2_msgs/msg/TFMessage";
        // Written out of time order, as a recorder with several writer threads may.
        write_db3(
            &path,
            &[
                ("/points", cloud_type, 300, encode(&cloud_at(3))),
                ("/tf", tf_type, 150, encode(&TFMessage { transforms: vec![] })),
                ("/points", cloud_type, 100, encode(&cloud_at(1))),
                ("/points", cloud_type, 200, encode(&cloud_at(2))),
            ],
        );
        let bag = BagReader::open(&path).unwrap();
        let topics: Vec<(String, u64)> = bag.topics().into_iter().map(|t| (t.name, t.message_count)).collect();
        assert_eq!(topics, [("/points".to_string(), 3), ("/tf".to_string(), 1)]);
        let all: Vec<(String, u64)> =
            bag.messages().map(|m| m.unwrap()).map(|m| (m.topic.to_string(), m.log_time_ns)).collect();
        let expected = [("/points", 100), ("/tf", 150), ("/points", 200), ("/points", 300)];
        assert_eq!(all, expected.map(|(t, n)| (t.to_string(), n)));
        let stamps: Vec<i32> =
            bag.read_topic::<PointCloud2>("/points").unwrap().map(|m| m.unwrap().message.header.stamp.sec).collect();
        assert_eq!(stamps, [1, 2, 3]);
        let err = bag.read_topic::<TFMessage>("/points").err().unwrap();
        assert!(err.to_string().contains("holds sensor_msgs/msg/PointCloud2"), "{err}");
        // A bag folder without metadata.yaml finds its one .db3.
        assert_eq!(BagReader::open(tmp.path()).unwrap().messages().count(), 4);
    }

    #[test]
    fn a_db3_that_is_not_a_bag_is_a_clear_error() {
        let tmp = tempfile::tempdir().unwrap();
        let other = tmp.path().join("other.db3");
        Connection::open(&other).unwrap().execute_batch("CREATE TABLE people(name TEXT);").unwrap();
        let err = BagReader::open(&other).err().unwrap();
        assert!(err.to_string().contains("without the tables `topics` and `messages`: not a rosbag2 bag"), "{err}");
        // SQLite's magic, then garbage.
        let garbage = tmp.path().join("garbage.db3");
        let mut bytes = SQLITE_MAGIC.to_vec();
        bytes.extend(std::iter::repeat_n(0xa5u8, 4096));
        std::fs::write(&garbage, bytes).unwrap();
        let err = BagReader::open(&garbage).err().unwrap();
        assert!(err.to_string().contains("garbage.db3"), "{err}");
        // A message on a topic the topics table lacks, and a negative timestamp.
        let orphan = tmp.path().join("orphan.db3");
        write_db3(&orphan, &[("/points", "sensor_msgs/msg/PointCloud2", 1, encode(&cloud_at(1)))]);
        Connection::open(&orphan)
            .unwrap()
            .execute_batch("INSERT INTO messages (topic_id, timestamp, data) VALUES (9, 5, x'00');")
            .unwrap();
        let err = BagReader::open(&orphan).err().unwrap();
        assert!(err.to_string().contains("topic id 9, which the topics table lacks"), "{err}");
        let negative = tmp.path().join("negative.db3");
        write_db3(&negative, &[("/points", "sensor_msgs/msg/PointCloud2", -7, encode(&cloud_at(1)))]);
        let err = BagReader::open(&negative).err().unwrap();
        assert!(err.to_string().contains("negative timestamp -7"), "{err}");
    }

    #[test]
    fn a_split_bag_reads_as_one_across_its_files() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("split");
        std::fs::create_dir(&dir).unwrap();
        let cloud_type = "sensor_msgs/msg/PointCloud2";
        // Two files of one recording; the second starts before the first ends (a split lands
        // between writer threads' messages).
        write_db3(
            &dir.join("split_0.db3"),
            &[("/points", cloud_type, 100, encode(&cloud_at(1))), ("/points", cloud_type, 300, encode(&cloud_at(3)))],
        );
        write_db3(
            &dir.join("split_1.db3"),
            &[("/points", cloud_type, 200, encode(&cloud_at(2))), ("/points", cloud_type, 400, encode(&cloud_at(4)))],
        );
        let yaml = "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: sqlite3\n  \
                    relative_file_paths:\n    - split_0.db3\n    - split_1.db3\n  compression_format: \"\"\n";
        std::fs::write(dir.join("metadata.yaml"), yaml).unwrap();
        let bag = BagReader::open(&dir).unwrap();
        assert_eq!(bag.storage_files().len(), 2);
        assert_eq!(bag.topics()[0].message_count, 4);
        let stamps: Vec<i32> =
            bag.read_topic::<PointCloud2>("/points").unwrap().map(|m| m.unwrap().message.header.stamp.sec).collect();
        assert_eq!(stamps, [1, 2, 3, 4]);
        // Without the metadata, two files are ambiguous.
        std::fs::remove_file(dir.join("metadata.yaml")).unwrap();
        let err = BagReader::open(&dir).err().unwrap();
        assert!(err.to_string().contains("no metadata.yaml and 2 .mcap or .db3 files"), "{err}");
    }
}
