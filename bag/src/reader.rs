//! `BagReader`: opens a rosbag2 bag (a folder with `metadata.yaml`, a bare `.mcap` or a bare
//! `.db3`), lists its topics and yields its messages in log-time order.
//!
//! A bag is one or more storage files (split bags list several in `metadata.yaml`), each MCAP
//! (`mcap_file.rs`) or rosbag2's sqlite3 (`sqlite_file.rs`). Each file yields its messages in
//! log-time order; [`Messages`] merges them, so a split bag reads as one.

use std::collections::BTreeMap;
use std::fs;
use std::marker::PhantomData;
use std::path::{Path, PathBuf};

use crate::cdr::{RosMessage, decode};
use crate::error::BagError;
use crate::mcap_file::{McapFile, McapMessages};
use crate::sqlite_file::{Db3File, Db3Messages};

/// A bag may be split into at most this many files.
const MAX_BAG_FILES: usize = 10_000;

/// One topic of a bag.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct TopicInfo {
    pub name: String,
    /// e.g. `sensor_msgs/msg/PointCloud2`; empty for a channel without a schema.
    pub message_type: String,
    pub message_count: u64,
}

/// A message as stored: its topic, type, times and CDR bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawMessage<'a> {
    pub topic: &'a str,
    pub message_type: &'a str,
    pub log_time_ns: u64,
    pub publish_time_ns: u64,
    pub data: Vec<u8>,
}

/// A decoded message and the time it was logged.
#[derive(Debug, Clone, PartialEq)]
pub struct Stamped<M> {
    pub log_time_ns: u64,
    pub message: M,
}

/// What a storage file says of one of its channels (MCAP) or topics (sqlite3).
#[derive(Debug, Clone)]
pub(crate) struct ChannelInfo {
    pub(crate) topic: String,
    pub(crate) message_type: String,
    pub(crate) message_encoding: String,
}

/// One storage file of a bag.
enum StorageFile {
    Mcap(McapFile),
    Db3(Db3File),
}

impl StorageFile {
    /// Opens `path` as MCAP or sqlite3, by its first bytes (a file's name can lie).
    fn open(path: &Path) -> Result<StorageFile, BagError> {
        if crate::sqlite_file::is_sqlite(path)? {
            Ok(StorageFile::Db3(Db3File::open(path)?))
        } else {
            Ok(StorageFile::Mcap(McapFile::open(path)?))
        }
    }

    fn channels(&self) -> (&BTreeMap<u16, ChannelInfo>, &BTreeMap<u16, u64>) {
        match self {
            StorageFile::Mcap(f) => (&f.channels, &f.counts),
            StorageFile::Db3(f) => (&f.channels, &f.counts),
        }
    }

    fn messages(&self, topic: Option<&str>) -> FileMessages<'_> {
        match self {
            StorageFile::Mcap(f) => FileMessages::Mcap(f.messages(topic)),
            StorageFile::Db3(f) => FileMessages::Db3(f.messages(topic)),
        }
    }
}

/// An open bag.
pub struct BagReader {
    path: PathBuf,
    files: Vec<(PathBuf, StorageFile)>,
    topics: Vec<TopicInfo>,
}

impl BagReader {
    /// Opens a rosbag2 bag directory (through its `metadata.yaml`, which may list several
    /// files, or the one `.mcap` or `.db3` in it) or a single `.mcap` or `.db3` file.
    pub fn open(path: &Path) -> Result<BagReader, BagError> {
        let paths = if path.is_dir() { files_in_bag_dir(path)? } else { vec![path.to_path_buf()] };
        let files = paths
            .into_iter()
            .map(|file| StorageFile::open(&file).map(|storage| (file, storage)))
            .collect::<Result<Vec<_>, _>>()?;
        let topics = topic_list(files.iter().map(|(_, f)| f.channels()));
        Ok(BagReader { path: path.to_path_buf(), files, topics })
    }

    /// The storage files, in the order the bag lists them.
    pub fn storage_files(&self) -> Vec<&Path> {
        self.files.iter().map(|(path, _)| path.as_path()).collect()
    }

    /// Whether messages come from a linear scan because an MCAP file has no usable summary.
    #[cfg(test)]
    pub(crate) fn reads_by_scan(&self) -> bool {
        self.files.iter().any(|(_, f)| matches!(f, StorageFile::Mcap(m) if m.reads_by_scan()))
    }

    /// Every topic with its type and message count, sorted by name.
    pub fn topics(&self) -> Vec<TopicInfo> {
        self.topics.clone()
    }

    /// All messages, in log-time order across topics and files (file order among equal times).
    pub fn messages(&self) -> Messages<'_> {
        Messages::new(self, None)
    }

    /// The messages of `topic` decoded as `M`, in log-time order. Fails at once if the topic
    /// is missing, holds another type or is not CDR.
    pub fn read_topic<M: RosMessage>(&self, topic: &str) -> Result<TopicMessages<'_, M>, BagError> {
        let on_topic: Vec<&ChannelInfo> =
            self.files.iter().flat_map(|(_, f)| f.channels().0.values()).filter(|c| c.topic == topic).collect();
        if on_topic.is_empty() {
            let names: Vec<&str> = self.topics.iter().map(|t| t.name.as_str()).collect();
            return Err(BagError::UnknownTopic {
                path: self.path.clone(),
                topic: topic.to_string(),
                available: names.join(", "),
            });
        }
        for c in on_topic {
            if !same_type(&c.message_type, M::TYPE) {
                return Err(BagError::WrongType {
                    path: self.path.clone(),
                    topic: topic.to_string(),
                    bag_type: c.message_type.clone(),
                    requested: M::TYPE,
                });
            }
            if c.message_encoding != "cdr" {
                return Err(BagError::NotCdr {
                    path: self.path.clone(),
                    topic: topic.to_string(),
                    encoding: c.message_encoding.clone(),
                });
            }
        }
        Ok(TopicMessages { messages: Messages::new(self, Some(topic)), message_type: PhantomData })
    }
}

/// `pkg/msg/Type` and the older `pkg/Type` name the same type.
pub fn same_type(a: &str, b: &str) -> bool {
    a.replacen("/msg/", "/", 1) == b.replacen("/msg/", "/", 1)
}

/// One entry per topic and type: a bag may hold a topic on several channels (e.g. QoS) and in
/// several files.
fn topic_list<'a>(
    files: impl Iterator<Item = (&'a BTreeMap<u16, ChannelInfo>, &'a BTreeMap<u16, u64>)>,
) -> Vec<TopicInfo> {
    let mut by_topic: BTreeMap<(&str, &str), u64> = BTreeMap::new();
    for (channels, counts) in files {
        for (id, c) in channels {
            *by_topic.entry((&c.topic, &c.message_type)).or_default() += counts.get(id).copied().unwrap_or(0);
        }
    }
    by_topic
        .into_iter()
        .map(|((name, message_type), message_count)| TopicInfo {
            name: name.to_string(),
            message_type: message_type.to_string(),
            message_count,
        })
        .collect()
}

/// The storage files of a bag directory: those its `metadata.yaml` lists, or without one its
/// single `.mcap` or `.db3`.
fn files_in_bag_dir(dir: &Path) -> Result<Vec<PathBuf>, BagError> {
    let bag_error = |problem: String| BagError::Bag { path: dir.to_path_buf(), problem };
    let yaml_path = dir.join("metadata.yaml");
    match fs::read_to_string(&yaml_path) {
        Ok(text) => {
            let meta = parse_metadata(&text);
            if let Some(storage) = meta.storage_identifier.as_deref().filter(|s| !matches!(*s, "mcap" | "sqlite3")) {
                return Err(bag_error(format!(
                    "metadata.yaml says storage {storage:?}; planloc-bag reads mcap and sqlite3 bags \
                     (convert with `ros2 bag convert`)"
                )));
            }
            if let Some(format) = meta.compression_format.as_deref().filter(|f| !f.is_empty()) {
                return Err(bag_error(format!(
                    "metadata.yaml says the bag is compressed ({format}, mode {}); planloc-bag reads \
                     uncompressed bags (`ros2 bag decompress`; MCAP's own chunk compression is fine)",
                    meta.compression_mode.as_deref().unwrap_or("?")
                )));
            }
            if meta.relative_file_paths.is_empty() || meta.relative_file_paths.len() > MAX_BAG_FILES {
                return Err(bag_error(format!(
                    "metadata.yaml lists {} files in relative_file_paths; a bag has 1 to {MAX_BAG_FILES}",
                    meta.relative_file_paths.len()
                )));
            }
            let mut files = Vec::with_capacity(meta.relative_file_paths.len());
            for file in &meta.relative_file_paths {
                // Old bags list "bagname/file"; the file always sits in the bag directory.
                let name = Path::new(file).file_name().unwrap_or_default();
                let path = dir.join(name);
                if !path.is_file() {
                    return Err(bag_error(format!(
                        "metadata.yaml lists {file:?}, which is not a file in the bag directory"
                    )));
                }
                files.push(path);
            }
            Ok(files)
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            let entries =
                fs::read_dir(dir).map_err(|source| BagError::Io { action: "list", path: dir.to_path_buf(), source })?;
            let mut stored: Vec<PathBuf> = entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "mcap" || x == "db3") && p.is_file())
                .collect();
            stored.sort();
            match stored.len() {
                1 => Ok(stored),
                n => Err(bag_error(format!(
                    "has no metadata.yaml and {n} .mcap or .db3 files; pass the file itself, or a \
                     bag folder with the metadata.yaml that lists its files"
                ))),
            }
        }
        Err(source) => Err(BagError::Io { action: "read", path: yaml_path, source }),
    }
}

#[derive(Debug, Default, PartialEq)]
struct BagMetadata {
    storage_identifier: Option<String>,
    relative_file_paths: Vec<String>,
    compression_format: Option<String>,
    compression_mode: Option<String>,
}

/// Reads the keys the reader needs from rosbag2's `metadata.yaml`, written by rosbag2
/// (yaml-cpp), `rosbags` (ruamel) or this crate: block lists, flow lists, quoted or plain.
fn parse_metadata(text: &str) -> BagMetadata {
    let mut meta = BagMetadata::default();
    let mut lines = text.lines().peekable();
    while let Some(line) = lines.next() {
        let line = line.trim();
        if let Some(value) = line.strip_prefix("storage_identifier:") {
            meta.storage_identifier = Some(yaml_scalar(value));
        } else if let Some(value) = line.strip_prefix("compression_format:") {
            meta.compression_format = Some(yaml_scalar(value));
        } else if let Some(value) = line.strip_prefix("compression_mode:") {
            meta.compression_mode = Some(yaml_scalar(value));
        } else if let Some(value) = line.strip_prefix("relative_file_paths:") {
            let value = value.trim();
            if let Some(inner) = value.strip_prefix('[').and_then(|v| v.strip_suffix(']')) {
                meta.relative_file_paths = inner.split(',').map(yaml_scalar).filter(|s| !s.is_empty()).collect();
                continue;
            }
            while let Some(next) = lines.peek().map(|l| l.trim()) {
                if let Some(item) = next.strip_prefix('-') {
                    meta.relative_file_paths.push(yaml_scalar(item));
                } else if !next.is_empty() {
                    break;
                }
                lines.next();
            }
        }
    }
    meta
}

/// A plain, 'single' or "double" quoted YAML scalar.
fn yaml_scalar(raw: &str) -> String {
    let raw = raw.trim();
    if let Some(inner) = raw.strip_prefix('"').and_then(|r| r.strip_suffix('"')) {
        let mut out = String::new();
        let mut chars = inner.chars();
        while let Some(c) = chars.next() {
            match (c, c == '\\') {
                (_, true) => match chars.next() {
                    Some('n') => out.push('\n'),
                    Some('t') => out.push('\t'),
                    Some(other) => out.push(other),
                    None => {}
                },
                (c, false) => out.push(c),
            }
        }
        out
    } else if let Some(inner) = raw.strip_prefix('\'').and_then(|r| r.strip_suffix('\'')) {
        inner.replace("''", "'")
    } else {
        raw.to_string()
    }
}

/// One file's messages.
enum FileMessages<'a> {
    Mcap(McapMessages<'a>),
    Db3(Db3Messages<'a>),
}

impl<'a> Iterator for FileMessages<'a> {
    type Item = Result<RawMessage<'a>, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        match self {
            FileMessages::Mcap(m) => m.next(),
            FileMessages::Db3(m) => m.next(),
        }
    }
}

/// Iterator over a bag's messages in log-time order, merged across its files; ends after the
/// first error.
pub struct Messages<'a> {
    files: Vec<FileMessages<'a>>,
    /// The next message of each file not yet taken (`None`: not read yet, or the file ended).
    heads: Vec<Option<RawMessage<'a>>>,
    ended: Vec<bool>,
    failed: bool,
}

impl<'a> Messages<'a> {
    fn new(bag: &'a BagReader, topic: Option<&str>) -> Messages<'a> {
        let files: Vec<FileMessages<'a>> = bag.files.iter().map(|(_, f)| f.messages(topic)).collect();
        let n = files.len();
        Messages { files, heads: (0..n).map(|_| None).collect(), ended: vec![false; n], failed: false }
    }
}

impl<'a> Iterator for Messages<'a> {
    type Item = Result<RawMessage<'a>, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        for (i, file) in self.files.iter_mut().enumerate() {
            if self.heads[i].is_none() && !self.ended[i] {
                match file.next() {
                    Some(Ok(message)) => self.heads[i] = Some(message),
                    Some(Err(e)) => {
                        // One error ends the iteration: a reader past a corrupt chunk cannot resync.
                        self.failed = true;
                        return Some(Err(e));
                    }
                    None => self.ended[i] = true,
                }
            }
        }
        // The earliest head; among equal times, the earlier file.
        let earliest =
            self.heads.iter().enumerate().filter_map(|(i, head)| head.as_ref().map(|m| (m.log_time_ns, i))).min()?.1;
        self.heads[earliest].take().map(Ok)
    }
}

/// Iterator over one topic's messages decoded as `M`; see [`BagReader::read_topic`]. A message
/// that fails to decode is an error item and the next one is still read; a file error ends it.
pub struct TopicMessages<'a, M> {
    messages: Messages<'a>,
    message_type: PhantomData<fn() -> M>,
}

impl<M: RosMessage> Iterator for TopicMessages<'_, M> {
    type Item = Result<Stamped<M>, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        let raw = match self.messages.next()? {
            Ok(raw) => raw,
            Err(e) => return Some(Err(e)),
        };
        Some(
            decode::<M>(&raw.data)
                .map(|message| Stamped { log_time_ns: raw.log_time_ns, message })
                .map_err(|e| e.at(raw.topic, raw.log_time_ns)),
        )
    }
}
