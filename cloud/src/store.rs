//! The dataset store: every pseudolabelled frame the cloud has acknowledged, one append-only log
//! per floorplan (= per continual-learning task), on disk.
//!
//! Guarantees:
//! - **Durable before acked.** [`DatasetStore::append`] returns only after the record is written
//!   and fsynced; the cloud acks a frame only after that.
//! - **Crash-safe.** A crash (SIGKILL, power loss) mid-append loses at most the frame being
//!   written; on open, a torn tail is found by its checksum and cut off, and everything before it
//!   is read back intact.
//! - **Deduplicated** by (robot, incarnation, seq) across all floorplans: a resent frame is
//!   reported as [`Appended::Duplicate`] and acked again, never stored twice; a frame under a
//!   stored key whose content differs is refused ([`StoreError::Conflict`]), never taken for
//!   the one stored.
//! - **Bounded.** The logs never grow past `store.max_bytes`: a frame that does not fit is
//!   refused with [`StoreError::Full`] and not acked (the robot keeps it in its outbox), the
//!   policy `planloc_config::StoreConfig` documents. Space is freed by [`DatasetStore::retain`]
//!   (e.g. keeping only a closed task's memory buffer and hold-out), never silently.
//! - **One writer.** A lock file keeps a second process off the same folder.
//!
//! Layout of `<dir>/<floorplan-id>.log` (integers little-endian):
//!
//! ```text
//! file header, 32 bytes:  magic "PLNSTOR1" | task index u64 | salt 16 bytes
//! record, repeated:       magic "PLRF" | payload length u32 | CRC-32 u32 | payload
//!                         payload = CBOR of the planloc_protocol::PseudolabelFrame (its wire form)
//!                         CRC-32 over salt | length | payload
//! ```
//!
//! The task index orders the floorplans by their first frame. The per-file random salt in the
//! checksum means bytes inside a frame (a robot controls its PNGs) can never pass for a record of
//! the log they are stored in, so re-synchronising after a corrupt region cannot be fooled. On
//! open a record that fails its checks is either a torn tail (no valid record follows: the file
//! is cut there) or a corrupt region in the middle (a valid record follows: the region is skipped
//! and reported in [`OpenReport`]).
//!
//! Opening reads and checks every record once (CRC and decode), so it takes about as long as
//! reading the logs; the index it builds holds a key and an offset per frame, not the frames.
//!
//! `<dir>/sequences.json` keeps, per robot, which sequence numbers were ever stored, written
//! before [`DatasetStore::retain`] drops frames, so acknowledgements never go backwards.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fs::{File, OpenOptions};
use std::io;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

use planloc_protocol::{FloorplanId, Message, PseudolabelFrame};
use serde::{Deserialize, Serialize};

use crate::fsutil::{lock_dir, partial_path, sync_dir, write_atomically};

const FILE_MAGIC: &[u8; 8] = b"PLNSTOR1";
const FILE_HEADER_LEN: u64 = 32;
const RECORD_MAGIC: &[u8; 4] = b"PLRF";
const RECORD_HEADER_LEN: u64 = 12;
/// No record is larger than the largest frame the wire accepts.
const MAX_PAYLOAD_BYTES: u64 = PseudolabelFrame::MAX_BYTES as u64;
const SEQUENCES_FILE: &str = "sequences.json";
const LOG_EXTENSION: &str = "log";

/// Which frame: the robot that sent it, the robot's incarnation (see
/// [`PseudolabelFrame::incarnation`]) and its sequence number (from 1, per incarnation).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct FrameKey {
    pub robot: String,
    #[serde(default)]
    pub incarnation: u64,
    pub seq: u64,
}

impl FrameKey {
    pub fn new(robot: impl Into<String>, incarnation: u64, seq: u64) -> Self {
        FrameKey { robot: robot.into(), incarnation, seq }
    }

    pub fn of(frame: &PseudolabelFrame) -> Self {
        FrameKey { robot: frame.robot.clone(), incarnation: frame.incarnation, seq: frame.seq }
    }

    /// The sequence numbering the frame belongs to: the robot, and its incarnation if it has
    /// one (robots of before incarnations had one numbering under their name).
    fn numbering(&self) -> String {
        if self.incarnation == 0 { self.robot.clone() } else { format!("{}@{:016x}", self.robot, self.incarnation) }
    }
}

impl std::fmt::Display for FrameKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.numbering(), self.seq)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("dataset store {path}: {action} failed: {source}")]
    Io {
        path: PathBuf,
        action: &'static str,
        #[source]
        source: io::Error,
    },
    #[error(
        "dataset store {dir} is used by another process (it holds {dir}/LOCK); stop that process or use another cloud.data_dir"
    )]
    Locked { dir: PathBuf },
    #[error(
        "dataset store full: frame {key} needs {needed} bytes, {used} of store.max_bytes = {max_bytes} are used; \
         the frame is not stored (nor acked); raise store.max_bytes or free space with retain"
    )]
    Full { key: FrameKey, needed: u64, used: u64, max_bytes: u64 },
    #[error("frame {key} is not storable: {reason}")]
    Invalid { key: FrameKey, reason: String },
    #[error(
        "frame {key} differs from the frame stored under that key: the robot reused a sequence number \
         (its outbox was restored from a backup?); not stored"
    )]
    Conflict { key: FrameKey },
    #[error("{path} is not a planloc store log ({what}); move it out of the store folder")]
    BadFile { path: PathBuf, what: String },
    #[error("{path}: record at byte {offset} is corrupt: {what}")]
    Corrupt { path: PathBuf, offset: u64, what: String },
    #[error("{path}: {what}; restore it from a backup or delete it (acknowledgements may then repeat)")]
    BadSequences { path: PathBuf, what: String },
    #[error("the store holds no floorplan {0}")]
    UnknownFloorplan(FloorplanId),
}

fn io_err<'a>(path: &'a Path, action: &'static str) -> impl FnOnce(io::Error) -> StoreError + 'a {
    move |source| StoreError::Io { path: path.to_path_buf(), action, source }
}

/// What [`DatasetStore::append`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Appended {
    /// Written and fsynced; `bytes` on disk.
    Stored { bytes: u64 },
    /// This frame was stored before: nothing written (ack it again).
    Duplicate,
}

/// One stored frame: its key, stamp and where its record lies.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StoredFrame {
    pub key: FrameKey,
    pub stamp_ns: u64,
    /// Offset of the record (its header) in the floorplan's log.
    offset: u64,
    /// Payload length.
    len: u32,
}

impl StoredFrame {
    /// Bytes the record takes on disk.
    pub fn record_bytes(&self) -> u64 {
        RECORD_HEADER_LEN + self.len as u64
    }
}

/// What [`DatasetStore::open`] found and repaired.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct OpenReport {
    pub floorplans: usize,
    pub frames: usize,
    /// Bytes cut off torn tails (a frame being written when the process died).
    pub truncated_bytes: u64,
    /// Corrupt regions skipped in the middle of a log (disk damage), and their bytes.
    pub corrupt_regions: usize,
    pub corrupt_bytes: u64,
    /// Records with a valid checksum that did not decode as a frame (e.g. another schema), skipped.
    pub undecodable_records: usize,
    /// Records whose (robot, seq) an earlier record already had, skipped.
    pub duplicate_records: usize,
}

/// What [`DatasetStore::retain`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Retained {
    pub kept: usize,
    pub dropped: usize,
    pub freed_bytes: u64,
}

/// The sequence numbers of one robot that were ever stored: `1..=contiguous` and `above`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RobotSeqs {
    contiguous: u64,
    above: BTreeSet<u64>,
}

impl RobotSeqs {
    fn contains(&self, seq: u64) -> bool {
        seq <= self.contiguous || self.above.contains(&seq)
    }

    fn insert(&mut self, seq: u64) {
        if seq <= self.contiguous {
            return;
        }
        self.above.insert(seq);
        while self.above.remove(&(self.contiguous + 1)) {
            self.contiguous += 1;
        }
    }

    fn merge(&mut self, other: &RobotSeqs) {
        let contiguous = self.contiguous.max(other.contiguous);
        let above: Vec<u64> = self.above.iter().chain(&other.above).copied().collect();
        self.contiguous = contiguous;
        self.above.clear();
        for seq in above {
            self.insert(seq);
        }
    }
}

#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SequencesFile {
    robots: BTreeMap<String, RobotSeqs>,
}

/// One floorplan's log.
#[derive(Debug)]
struct Log {
    floorplan: FloorplanId,
    path: PathBuf,
    file: File,
    task_index: u64,
    salt: [u8; 16],
    /// Where the next record goes: the end of the last valid record.
    end: u64,
    frames: Vec<StoredFrame>,
}

/// The cloud's durable, deduplicated, size-bounded dataset store. See the module docs.
#[derive(Debug)]
pub struct DatasetStore {
    dir: PathBuf,
    max_bytes: u64,
    used_bytes: u64,
    /// In task order (task index ascending).
    logs: Vec<Log>,
    by_floorplan: HashMap<FloorplanId, usize>,
    /// Where each stored frame is: (log, frame) indices.
    index: HashMap<FrameKey, (usize, usize)>,
    robots: HashMap<String, RobotSeqs>,
    report: OpenReport,
    _lock: File,
}

impl DatasetStore {
    /// Opens (or creates) the store in `dir`, bounded to `max_bytes` of logs. Repairs torn tails
    /// and reports what it found in [`DatasetStore::open_report`].
    pub fn open(dir: impl Into<PathBuf>, max_bytes: u64) -> Result<Self, StoreError> {
        let dir = dir.into();
        std::fs::create_dir_all(&dir).map_err(io_err(&dir, "creating the folder"))?;
        let Some(lock) = lock_dir(&dir).map_err(io_err(&dir, "locking"))? else {
            return Err(StoreError::Locked { dir });
        };
        let mut store = DatasetStore {
            dir,
            max_bytes,
            used_bytes: 0,
            logs: Vec::new(),
            by_floorplan: HashMap::new(),
            index: HashMap::new(),
            robots: HashMap::new(),
            report: OpenReport::default(),
            _lock: lock,
        };
        store.load()?;
        Ok(store)
    }

    /// The store of a cloud configuration: `<cloud.data_dir>/store`, bounded by `store.max_bytes`.
    pub fn open_for(config: &planloc_config::CloudConfig) -> Result<Self, StoreError> {
        Self::open(config.cloud.data_dir.join("store"), config.store.max_bytes)
    }

    fn load(&mut self) -> Result<(), StoreError> {
        let entries = std::fs::read_dir(&self.dir).map_err(io_err(&self.dir, "listing"))?;
        let mut paths = Vec::new();
        for entry in entries {
            let path = entry.map_err(io_err(&self.dir, "listing"))?.path();
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
            if name.ends_with(".partial") {
                // A log being created or rewritten when the process died: the old file (if any)
                // is intact under its real name.
                std::fs::remove_file(&path).map_err(io_err(&path, "removing a leftover partial file"))?;
                continue;
            }
            if path.extension().and_then(|e| e.to_str()) != Some(LOG_EXTENSION) {
                continue;
            }
            let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
            let floorplan = FloorplanId::parse(stem).map_err(|e| StoreError::BadFile {
                path: path.clone(),
                what: format!("the file name is not <floorplan id>.log: {e}"),
            })?;
            paths.push((floorplan, path));
        }
        let mut logs = Vec::new();
        for (floorplan, path) in paths {
            logs.push(self.scan(floorplan, path)?);
        }
        logs.sort_by(|a, b| (a.task_index, &a.floorplan).cmp(&(b.task_index, &b.floorplan)));

        let sequences = self.read_sequences()?;
        for (i, log) in logs.iter_mut().enumerate() {
            let mut kept = Vec::with_capacity(log.frames.len());
            for frame in log.frames.drain(..) {
                if self.index.contains_key(&frame.key) {
                    self.report.duplicate_records += 1;
                    continue;
                }
                self.index.insert(frame.key.clone(), (i, kept.len()));
                self.robots.entry(frame.key.numbering()).or_default().insert(frame.key.seq);
                kept.push(frame);
            }
            log.frames = kept;
            self.used_bytes += log.end;
            self.by_floorplan.insert(log.floorplan.clone(), i);
        }
        for (robot, seqs) in &sequences.robots {
            self.robots.entry(robot.clone()).or_default().merge(seqs);
        }
        self.report.floorplans = logs.len();
        self.report.frames = self.index.len();
        self.logs = logs;
        if self.report.truncated_bytes > 0 || self.report.corrupt_regions > 0 {
            tracing::warn!(dir = %self.dir.display(), report = ?self.report, "dataset store repaired on open");
        }
        Ok(())
    }

    fn read_sequences(&self) -> Result<SequencesFile, StoreError> {
        let path = self.dir.join(SEQUENCES_FILE);
        match std::fs::read(&path) {
            Ok(bytes) => serde_json::from_slice(&bytes)
                .map_err(|e| StoreError::BadSequences { path, what: format!("not a sequences file: {e}") }),
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(SequencesFile::default()),
            Err(source) => Err(StoreError::Io { path, action: "reading", source }),
        }
    }

    /// Reads one log, cutting a torn tail and skipping corrupt regions.
    fn scan(&mut self, floorplan: FloorplanId, path: PathBuf) -> Result<Log, StoreError> {
        let file = OpenOptions::new().read(true).write(true).open(&path).map_err(io_err(&path, "opening"))?;
        let file_len = file.metadata().map_err(io_err(&path, "reading metadata"))?.len();
        let mut header = [0u8; FILE_HEADER_LEN as usize];
        if file_len < FILE_HEADER_LEN {
            return Err(StoreError::BadFile { path, what: format!("{file_len} bytes, shorter than the header") });
        }
        file.read_exact_at(&mut header, 0).map_err(io_err(&path, "reading the header"))?;
        if &header[..8] != FILE_MAGIC {
            return Err(StoreError::BadFile { path, what: "wrong magic".into() });
        }
        let task_index = u64::from_le_bytes(header[8..16].try_into().expect("8 bytes"));
        let salt: [u8; 16] = header[16..32].try_into().expect("16 bytes");

        let mut frames = Vec::new();
        let mut pos = FILE_HEADER_LEN;
        while pos < file_len {
            match parse_record(&file, &salt, pos, file_len).map_err(io_err(&path, "reading a record"))? {
                Parsed::Record(payload) => {
                    let len = payload.len() as u32;
                    match planloc_protocol::decode::<PseudolabelFrame>(&payload) {
                        Ok(frame) => frames.push(StoredFrame {
                            key: FrameKey::of(&frame),
                            stamp_ns: frame.stamp_ns,
                            offset: pos,
                            len,
                        }),
                        Err(e) => {
                            tracing::warn!(path = %path.display(), offset = pos, error = %e, "skipping an undecodable record");
                            self.report.undecodable_records += 1;
                        }
                    }
                    pos += RECORD_HEADER_LEN + len as u64;
                }
                Parsed::Bad(what) => {
                    match find_next_record(&file, &salt, pos + 1, file_len)
                        .map_err(io_err(&path, "searching for the next record"))?
                    {
                        Some(next) => {
                            tracing::warn!(path = %path.display(), offset = pos, bytes = next - pos, what, "skipping a corrupt region");
                            self.report.corrupt_regions += 1;
                            self.report.corrupt_bytes += next - pos;
                            pos = next;
                        }
                        None => {
                            tracing::warn!(path = %path.display(), offset = pos, bytes = file_len - pos, what, "cutting a torn tail");
                            file.set_len(pos).map_err(io_err(&path, "truncating a torn tail"))?;
                            file.sync_all().map_err(io_err(&path, "syncing"))?;
                            self.report.truncated_bytes += file_len - pos;
                            break;
                        }
                    }
                }
            }
        }
        Ok(Log { floorplan, path, file, task_index, salt, end: pos, frames })
    }

    /// Stores `frame` durably (fsynced before this returns) unless its (robot, seq) is stored
    /// already. Refuses invalid frames and frames that would take the store past its bound.
    pub fn append(&mut self, frame: &PseudolabelFrame) -> Result<Appended, StoreError> {
        let key = FrameKey::of(frame);
        if self.has_seen(&key) {
            // A resend is the same frame; anything else under its key is a reused number. A
            // frame that `retain` dropped can no longer be compared and counts as the same.
            return match self.read(&key)? {
                Some(stored) if stored != *frame => Err(StoreError::Conflict { key }),
                _ => Ok(Appended::Duplicate),
            };
        }
        frame.validate().map_err(|e| StoreError::Invalid { key: key.clone(), reason: e.0 })?;
        let payload = planloc_protocol::encode(frame)
            .map_err(|e| StoreError::Invalid { key: key.clone(), reason: e.to_string() })?;
        let existing = self.by_floorplan.get(&frame.floorplan).copied();
        let needed = RECORD_HEADER_LEN + payload.len() as u64 + if existing.is_some() { 0 } else { FILE_HEADER_LEN };
        if self.used_bytes + needed > self.max_bytes {
            return Err(StoreError::Full { key, needed, used: self.used_bytes, max_bytes: self.max_bytes });
        }
        let log_index = match existing {
            Some(i) => i,
            None => self.create_log(&frame.floorplan)?,
        };
        let log = &mut self.logs[log_index];
        let record = encode_record(&log.salt, &payload);
        let offset = log.end;
        let written = log.file.write_all_at(&record, offset).and_then(|()| log.file.sync_data());
        if let Err(source) = written {
            // Leave the log as it was; a later append overwrites whatever part was written.
            let _ = log.file.set_len(offset);
            return Err(StoreError::Io { path: log.path.clone(), action: "appending a frame", source });
        }
        log.end += record.len() as u64;
        self.used_bytes += record.len() as u64;
        let frame_index = log.frames.len();
        log.frames.push(StoredFrame { key: key.clone(), stamp_ns: frame.stamp_ns, offset, len: payload.len() as u32 });
        self.robots.entry(key.numbering()).or_default().insert(key.seq);
        self.index.insert(key, (log_index, frame_index));
        Ok(Appended::Stored { bytes: record.len() as u64 })
    }

    fn create_log(&mut self, floorplan: &FloorplanId) -> Result<usize, StoreError> {
        let path = self.dir.join(format!("{floorplan}.{LOG_EXTENSION}"));
        let task_index = self.logs.iter().map(|l| l.task_index + 1).max().unwrap_or(0);
        let salt = random_salt().map_err(io_err(&path, "drawing a salt"))?;
        let header = file_header(task_index, &salt);
        write_atomically(&path, &header, 0o644).map_err(io_err(&path, "creating"))?;
        let file = OpenOptions::new().read(true).write(true).open(&path).map_err(io_err(&path, "opening"))?;
        self.logs.push(Log {
            floorplan: floorplan.clone(),
            path,
            file,
            task_index,
            salt,
            end: FILE_HEADER_LEN,
            frames: Vec::new(),
        });
        self.used_bytes += FILE_HEADER_LEN;
        let i = self.logs.len() - 1;
        self.by_floorplan.insert(floorplan.clone(), i);
        Ok(i)
    }

    /// The highest `n` such that frames `1..=n` of one robot incarnation are all stored (0:
    /// none).
    pub fn highest_contiguous_seq(&self, robot: &str, incarnation: u64) -> u64 {
        self.robots.get(&FrameKey::new(robot, incarnation, 0).numbering()).map_or(0, |s| s.contiguous)
    }

    /// Whether the frame was ever stored (also after [`DatasetStore::retain`] dropped it).
    pub fn has_seen(&self, key: &FrameKey) -> bool {
        self.robots.get(&key.numbering()).is_some_and(|s| s.contains(key.seq))
    }

    /// The floorplans in the order their first frame arrived (task order).
    pub fn floorplans(&self) -> impl Iterator<Item = &FloorplanId> {
        self.logs.iter().map(|l| &l.floorplan)
    }

    /// The frames stored for `floorplan`, in the order they were appended (empty if none).
    pub fn frames(&self, floorplan: &FloorplanId) -> &[StoredFrame] {
        self.by_floorplan.get(floorplan).map_or(&[], |&i| &self.logs[i].frames)
    }

    /// Where a stored frame is.
    pub fn locate(&self, key: &FrameKey) -> Option<(&FloorplanId, &StoredFrame)> {
        self.index.get(key).map(|&(l, f)| (&self.logs[l].floorplan, &self.logs[l].frames[f]))
    }

    /// Reads one frame back, re-checking its checksum.
    pub fn read(&self, key: &FrameKey) -> Result<Option<PseudolabelFrame>, StoreError> {
        let Some(&(l, f)) = self.index.get(key) else {
            return Ok(None);
        };
        let log = &self.logs[l];
        let payload = read_payload(log, &log.frames[f])?;
        planloc_protocol::decode(&payload).map(Some).map_err(|e| StoreError::Corrupt {
            path: log.path.clone(),
            offset: log.frames[f].offset,
            what: e.to_string(),
        })
    }

    /// Frames stored, over all floorplans.
    pub fn len(&self) -> usize {
        self.index.len()
    }

    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// Bytes the logs take (headers and records); never above [`DatasetStore::max_bytes`].
    pub fn used_bytes(&self) -> u64 {
        self.used_bytes
    }

    pub fn max_bytes(&self) -> u64 {
        self.max_bytes
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// What opening the store found and repaired.
    pub fn open_report(&self) -> &OpenReport {
        &self.report
    }

    /// Keeps only the frames of `floorplan` for which `keep` is true and frees the rest (the log
    /// is rewritten beside the old one and renamed over it, so a crash leaves either). Dropped
    /// frames still count as seen: a resent copy is a duplicate and acknowledgements never go
    /// back. Use it to cut a closed task down to its memory buffer and hold-out.
    pub fn retain(
        &mut self,
        floorplan: &FloorplanId,
        mut keep: impl FnMut(&FrameKey) -> bool,
    ) -> Result<Retained, StoreError> {
        let Some(&l) = self.by_floorplan.get(floorplan) else {
            return Err(StoreError::UnknownFloorplan(floorplan.clone()));
        };
        // First make "seen" durable on its own: the logs will no longer show the dropped frames.
        let sequences = SequencesFile { robots: self.robots.iter().map(|(r, s)| (r.clone(), s.clone())).collect() };
        let sequences_path = self.dir.join(SEQUENCES_FILE);
        let json = serde_json::to_vec_pretty(&sequences).expect("invariant: plain data serialises");
        write_atomically(&sequences_path, &json, 0o644).map_err(io_err(&sequences_path, "writing"))?;

        let log = &self.logs[l];
        let salt = random_salt().map_err(io_err(&log.path, "drawing a salt"))?;
        let tmp = partial_path(&log.path);
        let out = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(&tmp)
            .map_err(io_err(&tmp, "creating"))?;
        let header = file_header(log.task_index, &salt);
        out.write_all_at(&header, 0).map_err(io_err(&tmp, "writing"))?;
        let mut end = FILE_HEADER_LEN;
        let mut frames = Vec::new();
        let mut dropped = 0;
        for frame in &log.frames {
            if !keep(&frame.key) {
                dropped += 1;
                continue;
            }
            let payload = read_payload(log, frame)?;
            let record = encode_record(&salt, &payload);
            out.write_all_at(&record, end).map_err(io_err(&tmp, "writing"))?;
            frames.push(StoredFrame { offset: end, ..frame.clone() });
            end += record.len() as u64;
        }
        out.sync_all().map_err(io_err(&tmp, "syncing"))?;
        std::fs::rename(&tmp, &log.path).map_err(io_err(&log.path, "renaming the rewritten log into place"))?;
        sync_dir(&self.dir).map_err(io_err(&self.dir, "syncing"))?;

        let log = &mut self.logs[l];
        let freed_bytes = log.end - end;
        for frame in &log.frames {
            self.index.remove(&frame.key);
        }
        for (i, frame) in frames.iter().enumerate() {
            self.index.insert(frame.key.clone(), (l, i));
        }
        let kept = frames.len();
        log.file = out;
        log.salt = salt;
        log.end = end;
        log.frames = frames;
        self.used_bytes -= freed_bytes;
        Ok(Retained { kept, dropped, freed_bytes })
    }
}

fn file_header(task_index: u64, salt: &[u8; 16]) -> [u8; FILE_HEADER_LEN as usize] {
    let mut header = [0u8; FILE_HEADER_LEN as usize];
    header[..8].copy_from_slice(FILE_MAGIC);
    header[8..16].copy_from_slice(&task_index.to_le_bytes());
    header[16..].copy_from_slice(salt);
    header
}

fn random_salt() -> io::Result<[u8; 16]> {
    use rand::TryRngCore;
    let mut salt = [0u8; 16];
    rand::rngs::OsRng.try_fill_bytes(&mut salt).map_err(io::Error::other)?;
    Ok(salt)
}

fn checksum(salt: &[u8; 16], len: u32, payload: &[u8]) -> u32 {
    let mut hasher = crc32fast::Hasher::new();
    hasher.update(salt);
    hasher.update(&len.to_le_bytes());
    hasher.update(payload);
    hasher.finalize()
}

fn encode_record(salt: &[u8; 16], payload: &[u8]) -> Vec<u8> {
    let len = payload.len() as u32;
    let mut record = Vec::with_capacity(RECORD_HEADER_LEN as usize + payload.len());
    record.extend_from_slice(RECORD_MAGIC);
    record.extend_from_slice(&len.to_le_bytes());
    record.extend_from_slice(&checksum(salt, len, payload).to_le_bytes());
    record.extend_from_slice(payload);
    record
}

enum Parsed {
    Record(Vec<u8>),
    Bad(&'static str),
}

/// Reads and checks the record at `pos`; `Bad` says why it is not one.
fn parse_record(file: &File, salt: &[u8; 16], pos: u64, file_len: u64) -> io::Result<Parsed> {
    if file_len - pos < RECORD_HEADER_LEN {
        return Ok(Parsed::Bad("the file ends inside a record header"));
    }
    let mut header = [0u8; RECORD_HEADER_LEN as usize];
    file.read_exact_at(&mut header, pos)?;
    if &header[..4] != RECORD_MAGIC {
        return Ok(Parsed::Bad("no record magic"));
    }
    let len = u32::from_le_bytes(header[4..8].try_into().expect("4 bytes"));
    let crc = u32::from_le_bytes(header[8..12].try_into().expect("4 bytes"));
    if len as u64 > MAX_PAYLOAD_BYTES {
        return Ok(Parsed::Bad("record length over the largest frame"));
    }
    if pos + RECORD_HEADER_LEN + len as u64 > file_len {
        return Ok(Parsed::Bad("the file ends inside a record payload"));
    }
    let mut payload = vec![0u8; len as usize];
    file.read_exact_at(&mut payload, pos + RECORD_HEADER_LEN)?;
    if checksum(salt, len, &payload) != crc {
        return Ok(Parsed::Bad("checksum mismatch"));
    }
    Ok(Parsed::Record(payload))
}

/// The first offset at or after `from` where a valid record starts.
fn find_next_record(file: &File, salt: &[u8; 16], from: u64, file_len: u64) -> io::Result<Option<u64>> {
    const CHUNK: u64 = 1 << 20;
    let mut base = from;
    let mut buf = Vec::new();
    while base + RECORD_HEADER_LEN <= file_len {
        let n = CHUNK.min(file_len - base);
        buf.resize(n as usize, 0);
        file.read_exact_at(&mut buf, base)?;
        for i in 0..buf.len().saturating_sub(RECORD_MAGIC.len() - 1) {
            if &buf[i..i + RECORD_MAGIC.len()] == RECORD_MAGIC {
                let candidate = base + i as u64;
                if let Parsed::Record(_) = parse_record(file, salt, candidate, file_len)? {
                    return Ok(Some(candidate));
                }
            }
        }
        // Overlap by the magic's length so a magic across the chunk border is seen.
        base += (n - (RECORD_MAGIC.len() as u64 - 1)).max(1);
    }
    Ok(None)
}

fn read_payload(log: &Log, frame: &StoredFrame) -> Result<Vec<u8>, StoreError> {
    let corrupt = |what: &str| StoreError::Corrupt { path: log.path.clone(), offset: frame.offset, what: what.into() };
    match parse_record(&log.file, &log.salt, frame.offset, log.end).map_err(io_err(&log.path, "reading a frame"))? {
        Parsed::Record(payload) if payload.len() == frame.len as usize => Ok(payload),
        Parsed::Record(_) => Err(corrupt("length changed since the store was opened")),
        Parsed::Bad(what) => Err(corrupt(what)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::frame;

    fn fp(name: &str) -> FloorplanId {
        FloorplanId::from_mesh_bytes(name.as_bytes())
    }

    #[test]
    fn appended_frames_survive_a_reopen_in_task_order() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (fp("a"), fp("b"));
        {
            let mut store = DatasetStore::open(dir.path(), 1 << 30).unwrap();
            for seq in 1..=3 {
                assert!(matches!(store.append(&frame("r1", seq, &b, 100)).unwrap(), Appended::Stored { .. }));
            }
            store.append(&frame("r2", 1, &a, 100)).unwrap();
            assert_eq!(store.len(), 4);
        }
        let store = DatasetStore::open(dir.path(), 1 << 30).unwrap();
        assert_eq!(store.floorplans().cloned().collect::<Vec<_>>(), vec![b.clone(), a.clone()]);
        assert_eq!(store.frames(&b).len(), 3);
        assert_eq!(store.read(&FrameKey::new("r1", 1, 2)).unwrap().unwrap(), frame("r1", 2, &b, 100));
        assert_eq!(store.highest_contiguous_seq("r1", 1), 3);
        assert_eq!(store.highest_contiguous_seq("r2", 1), 1);
        assert_eq!(store.highest_contiguous_seq("nobody", 1), 0);
        assert_eq!(store.open_report(), &OpenReport { floorplans: 2, frames: 4, ..OpenReport::default() });
    }

    #[test]
    fn a_resent_frame_is_a_duplicate_and_is_stored_once() {
        let dir = tempfile::tempdir().unwrap();
        let a = fp("a");
        let mut store = DatasetStore::open(dir.path(), 1 << 30).unwrap();
        store.append(&frame("r1", 1, &a, 50)).unwrap();
        let used = store.used_bytes();
        assert_eq!(store.append(&frame("r1", 1, &a, 50)).unwrap(), Appended::Duplicate);
        assert_eq!((store.len(), store.used_bytes()), (1, used));
        drop(store);
        let mut store = DatasetStore::open(dir.path(), 1 << 30).unwrap();
        assert_eq!(store.append(&frame("r1", 1, &a, 50)).unwrap(), Appended::Duplicate);
        assert_eq!(store.len(), 1);
    }

    #[test]
    fn a_reused_number_is_refused_and_a_new_incarnation_is_not_a_duplicate() {
        let dir = tempfile::tempdir().unwrap();
        let a = fp("a");
        let mut store = DatasetStore::open(dir.path(), 1 << 30).unwrap();
        store.append(&frame("r1", 1, &a, 50)).unwrap();
        // Same key, other content (another building, other pixels): not taken for the stored one.
        for other in [frame("r1", 1, &fp("b"), 50), frame("r1", 1, &a, 51)] {
            assert!(matches!(store.append(&other), Err(StoreError::Conflict { .. })));
        }
        // The robot's data folder was wiped: it numbers from 1 again under a new incarnation.
        let reborn = PseudolabelFrame { incarnation: 2, ..frame("r1", 1, &a, 51) };
        assert!(matches!(store.append(&reborn).unwrap(), Appended::Stored { .. }));
        assert_eq!(store.len(), 2);
        drop(store);
        let mut store = DatasetStore::open(dir.path(), 1 << 30).unwrap();
        assert_eq!(store.append(&reborn).unwrap(), Appended::Duplicate);
        assert_eq!(store.read(&FrameKey::of(&reborn)).unwrap().unwrap(), reborn);
    }

    #[test]
    fn the_ack_is_the_highest_contiguous_seq_and_fills_in_when_the_gap_arrives() {
        let dir = tempfile::tempdir().unwrap();
        let a = fp("a");
        let mut store = DatasetStore::open(dir.path(), 1 << 30).unwrap();
        for seq in [1, 2, 4, 5] {
            store.append(&frame("r1", seq, &a, 10)).unwrap();
        }
        assert_eq!(store.highest_contiguous_seq("r1", 1), 2);
        store.append(&frame("r1", 3, &a, 10)).unwrap();
        assert_eq!(store.highest_contiguous_seq("r1", 1), 5);
    }

    #[test]
    fn a_torn_last_record_is_cut_at_every_byte_and_all_earlier_frames_reopen() {
        let dir = tempfile::tempdir().unwrap();
        let a = fp("a");
        let path = dir.path().join(format!("{a}.log"));
        let (full_len, last_start) = {
            let mut store = DatasetStore::open(dir.path(), 1 << 30).unwrap();
            for seq in 1..=3 {
                store.append(&frame("r1", seq, &a, 64)).unwrap();
            }
            (store.used_bytes(), store.frames(&a)[2].offset)
        };
        let original = std::fs::read(&path).unwrap();
        assert_eq!(original.len() as u64, full_len);
        for cut in last_start..full_len {
            std::fs::write(&path, &original[..cut as usize]).unwrap();
            let mut store = DatasetStore::open(dir.path(), 1 << 30).unwrap();
            assert_eq!(store.len(), 2, "cut at {cut}");
            assert_eq!(store.highest_contiguous_seq("r1", 1), 2);
            assert_eq!(store.open_report().truncated_bytes, cut - last_start, "cut at {cut}");
            assert_eq!(std::fs::metadata(&path).unwrap().len(), last_start);
            // The log takes appends again where the torn record was.
            store.append(&frame("r1", 3, &a, 64)).unwrap();
            assert_eq!(store.read(&FrameKey::new("r1", 1, 3)).unwrap().unwrap(), frame("r1", 3, &a, 64));
        }
    }

    #[test]
    fn a_zero_filled_tail_is_cut_like_a_torn_record() {
        let dir = tempfile::tempdir().unwrap();
        let a = fp("a");
        {
            let mut store = DatasetStore::open(dir.path(), 1 << 30).unwrap();
            store.append(&frame("r1", 1, &a, 64)).unwrap();
        }
        let path = dir.path().join(format!("{a}.log"));
        let mut bytes = std::fs::read(&path).unwrap();
        bytes.extend_from_slice(&[0u8; 4096]);
        std::fs::write(&path, &bytes).unwrap();
        let store = DatasetStore::open(dir.path(), 1 << 30).unwrap();
        assert_eq!((store.len(), store.open_report().truncated_bytes), (1, 4096));
    }

    #[test]
    fn a_corrupt_record_in_the_middle_is_skipped_and_the_frames_after_it_are_kept() {
        let dir = tempfile::tempdir().unwrap();
        let a = fp("a");
        let middle = {
            let mut store = DatasetStore::open(dir.path(), 1 << 30).unwrap();
            for seq in 1..=3 {
                store.append(&frame("r1", seq, &a, 64)).unwrap();
            }
            store.frames(&a)[1].clone()
        };
        let path = dir.path().join(format!("{a}.log"));
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[(middle.offset + RECORD_HEADER_LEN + 5) as usize] ^= 0x40;
        std::fs::write(&path, &bytes).unwrap();
        let store = DatasetStore::open(dir.path(), 1 << 30).unwrap();
        let keys: Vec<u64> = store.frames(&a).iter().map(|f| f.key.seq).collect();
        assert_eq!(keys, vec![1, 3]);
        assert_eq!(store.open_report().corrupt_regions, 1);
        assert_eq!(store.open_report().corrupt_bytes, middle.record_bytes());
        assert_eq!(store.open_report().truncated_bytes, 0);
    }

    #[test]
    fn a_frame_that_would_pass_the_bound_is_refused_and_the_store_stays_under_it() {
        let dir = tempfile::tempdir().unwrap();
        let a = fp("a");
        let max_bytes = 3_000;
        let mut store = DatasetStore::open(dir.path(), max_bytes).unwrap();
        let mut stored = 0;
        let mut refused = None;
        for seq in 1..=100 {
            match store.append(&frame("r1", seq, &a, 400)) {
                Ok(_) => stored += 1,
                Err(e) => {
                    refused = Some(e);
                    break;
                }
            }
            assert!(store.used_bytes() <= max_bytes);
        }
        let Some(StoreError::Full { key, needed, used, max_bytes: m }) = refused else {
            panic!("expected Full, got {refused:?}");
        };
        assert_eq!((key.seq, m), (stored + 1, max_bytes));
        assert!(used + needed > max_bytes && used <= max_bytes);
        assert!(stored >= 3, "only {stored} frames fit in {max_bytes} bytes");
        assert_eq!(store.highest_contiguous_seq("r1", 1), stored, "a refused frame is not acked");
        let on_disk: u64 = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e == "log"))
            .map(|p| std::fs::metadata(p).unwrap().len())
            .sum();
        assert_eq!(on_disk, store.used_bytes());
        // A duplicate of a stored frame is still acknowledged when full.
        assert_eq!(store.append(&frame("r1", 1, &a, 400)).unwrap(), Appended::Duplicate);
    }

    #[test]
    fn retain_frees_space_keeps_the_chosen_frames_and_acks_never_go_back() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (fp("a"), fp("b"));
        {
            let mut store = DatasetStore::open(dir.path(), 1 << 30).unwrap();
            for seq in 1..=10 {
                store.append(&frame("r1", seq, &a, 100)).unwrap();
            }
            store.append(&frame("r1", 11, &b, 100)).unwrap();
            let before = store.used_bytes();
            let kept = store.retain(&a, |k| k.seq % 4 == 0).unwrap();
            assert_eq!((kept.kept, kept.dropped), (2, 8));
            assert_eq!(store.used_bytes(), before - kept.freed_bytes);
            assert!(store.read(&FrameKey::new("r1", 1, 3)).unwrap().is_none());
            assert_eq!(store.read(&FrameKey::new("r1", 1, 8)).unwrap().unwrap(), frame("r1", 8, &a, 100));
            store.append(&frame("r1", 12, &a, 100)).unwrap();
        }
        let mut store = DatasetStore::open(dir.path(), 1 << 30).unwrap();
        let seqs: Vec<u64> = store.frames(&a).iter().map(|f| f.key.seq).collect();
        assert_eq!(seqs, vec![4, 8, 12]);
        assert_eq!(store.floorplans().cloned().collect::<Vec<_>>(), vec![a.clone(), b]);
        assert_eq!(store.highest_contiguous_seq("r1", 1), 12);
        assert_eq!(store.append(&frame("r1", 3, &a, 100)).unwrap(), Appended::Duplicate);
    }

    #[test]
    fn a_second_process_cannot_open_the_same_store() {
        let dir = tempfile::tempdir().unwrap();
        let _store = DatasetStore::open(dir.path(), 1 << 30).unwrap();
        assert!(matches!(DatasetStore::open(dir.path(), 1 << 30), Err(StoreError::Locked { .. })));
    }

    #[test]
    fn an_invalid_frame_is_refused_with_its_key() {
        let dir = tempfile::tempdir().unwrap();
        let mut store = DatasetStore::open(dir.path(), 1 << 30).unwrap();
        let mut bad = frame("r1", 1, &fp("a"), 10);
        bad.rgb_png.clear();
        assert!(matches!(store.append(&bad), Err(StoreError::Invalid { .. })));
        assert!(store.is_empty());
    }
}
