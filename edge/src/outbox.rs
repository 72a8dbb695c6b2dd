//! The robot's durable outbox: every pseudolabel frame stays on disk until the cloud acks it.
//!
//! One file per frame (`<seq>.cbor`, the encoded wire message) in one folder, each written to a
//! temporary name, synced and renamed, so a crash leaves either the whole frame or none of it.
//! The next sequence number is kept in `next_seq` the same way, so numbers are never reused
//! after the queue drains (the cloud dedupes by (robot, seq)). When `max_bytes` is reached new
//! frames are refused and counted, never frames already queued: the oldest data is what the
//! cloud is waiting for.

use std::collections::BTreeMap;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum OutboxError {
    #[error("outbox {path}: {action} failed: {source}")]
    Io {
        path: PathBuf,
        action: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("outbox {path}: next_seq holds {content:?}, not a number")]
    BadCounter { path: PathBuf, content: String },
}

/// What [`Outbox::push`] did with a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pushed {
    Queued {
        seq: u64,
    },
    /// The outbox is full; the frame was dropped.
    Dropped,
}

#[derive(Debug)]
pub struct Outbox {
    dir: PathBuf,
    max_bytes: u64,
    /// seq -> size in bytes of the queued frames.
    queued: BTreeMap<u64, u64>,
    queued_bytes: u64,
    next_seq: u64,
    dropped: u64,
}

fn io(path: &Path, action: &'static str) -> impl FnOnce(std::io::Error) -> OutboxError {
    let path = path.to_path_buf();
    move |source| OutboxError::Io { path, action, source }
}

/// Writes `bytes` to `path` so that a crash leaves the old file or the new one, whole.
fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), OutboxError> {
    let tmp = path.with_extension("tmp");
    let mut file = fs::File::create(&tmp).map_err(io(&tmp, "create"))?;
    file.write_all(bytes).map_err(io(&tmp, "write"))?;
    file.sync_all().map_err(io(&tmp, "sync"))?;
    fs::rename(&tmp, path).map_err(io(path, "rename"))?;
    Ok(())
}

impl Outbox {
    /// Opens (or creates) the outbox in `dir`, finding the frames a previous run left.
    pub fn open(dir: &Path, max_bytes: u64) -> Result<Outbox, OutboxError> {
        fs::create_dir_all(dir).map_err(io(dir, "create folder"))?;
        let mut queued = BTreeMap::new();
        let mut queued_bytes = 0;
        for entry in fs::read_dir(dir).map_err(io(dir, "list"))? {
            let entry = entry.map_err(io(dir, "list"))?;
            let name = entry.file_name();
            let name = name.to_string_lossy();
            if let Some(seq) = name.strip_suffix(".cbor").and_then(|s| s.parse::<u64>().ok()) {
                let bytes = entry.metadata().map_err(io(&entry.path(), "stat"))?.len();
                queued.insert(seq, bytes);
                queued_bytes += bytes;
            } else if name.ends_with(".tmp") {
                // A write that a crash cut short: it was never queued.
                let _ = fs::remove_file(entry.path());
            }
        }
        let counter = dir.join("next_seq");
        let stored = match fs::read_to_string(&counter) {
            Ok(text) => text.trim().parse::<u64>().map_err(|_| OutboxError::BadCounter {
                path: counter.clone(),
                content: text.chars().take(40).collect(),
            })?,
            // Sequence numbers start at 1 (the wire contract: an ack of 0 means none yet).
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => 1,
            Err(e) => return Err(io(&counter, "read")(e)),
        };
        let after_queued = queued.last_key_value().map_or(1, |(seq, _)| seq + 1);
        Ok(Outbox { dir: dir.into(), max_bytes, queued, queued_bytes, next_seq: stored.max(after_queued), dropped: 0 })
    }

    /// The sequence number the next frame gets.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// Queues a frame made by `encode(seq)`; returns once it is on disk.
    pub fn push(&mut self, encode: impl FnOnce(u64) -> Vec<u8>) -> Result<Pushed, OutboxError> {
        let seq = self.next_seq;
        let bytes = encode(seq);
        if self.queued_bytes + bytes.len() as u64 > self.max_bytes {
            self.dropped += 1;
            return Ok(Pushed::Dropped);
        }
        // The counter first: a crash between the two writes skips a number, never reuses one.
        write_atomically(&self.dir.join("next_seq"), (seq + 1).to_string().as_bytes())?;
        write_atomically(&self.frame_path(seq), &bytes)?;
        self.next_seq = seq + 1;
        self.queued.insert(seq, bytes.len() as u64);
        self.queued_bytes += bytes.len() as u64;
        Ok(Pushed::Queued { seq })
    }

    /// The cloud has stored every frame up to `highest_contiguous_seq`: forget them.
    pub fn ack(&mut self, highest_contiguous_seq: u64) -> Result<usize, OutboxError> {
        let acked: Vec<u64> = self.queued.range(..=highest_contiguous_seq).map(|(seq, _)| *seq).collect();
        for seq in &acked {
            let path = self.frame_path(*seq);
            match fs::remove_file(&path) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(io(&path, "remove")(e)),
            }
            self.queued_bytes -= self.queued.remove(seq).unwrap_or(0);
        }
        Ok(acked.len())
    }

    /// The queued frames, oldest first, for (re)sending.
    pub fn pending(&self) -> impl Iterator<Item = u64> + '_ {
        self.queued.keys().copied()
    }

    /// The bytes of a queued frame.
    pub fn read(&self, seq: u64) -> Result<Vec<u8>, OutboxError> {
        let path = self.frame_path(seq);
        fs::read(&path).map_err(io(&path, "read"))
    }

    /// Frames waiting for an ack.
    pub fn depth(&self) -> u64 {
        self.queued.len() as u64
    }

    pub fn queued_bytes(&self) -> u64 {
        self.queued_bytes
    }

    /// Frames refused because the outbox was full, since it was opened.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    fn frame_path(&self, seq: u64) -> PathBuf {
        self.dir.join(format!("{seq:020}.cbor"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_survive_a_restart_until_acked_and_numbers_are_never_reused() {
        let dir = tempfile::tempdir().unwrap();
        let mut outbox = Outbox::open(dir.path(), 1 << 20).unwrap();
        for _ in 0..5 {
            outbox.push(|seq| format!("frame {seq}").into_bytes()).unwrap();
        }
        // Numbers start at 1, so an ack of 0 (nothing stored yet) forgets nothing.
        assert_eq!(outbox.ack(0).unwrap(), 0);
        assert_eq!(outbox.ack(2).unwrap(), 2);
        drop(outbox);
        let mut outbox = Outbox::open(dir.path(), 1 << 20).unwrap();
        assert_eq!(outbox.pending().collect::<Vec<_>>(), [3, 4, 5]);
        assert_eq!(outbox.read(4).unwrap(), b"frame 4");
        assert_eq!(outbox.ack(5).unwrap(), 3);
        assert_eq!(outbox.depth(), 0);
        drop(outbox);
        // Drained: the next frame still gets a new number.
        let mut outbox = Outbox::open(dir.path(), 1 << 20).unwrap();
        assert_eq!(outbox.push(|_| vec![1]).unwrap(), Pushed::Queued { seq: 6 });
    }

    #[test]
    fn a_full_outbox_drops_new_frames_and_keeps_old_ones() {
        let dir = tempfile::tempdir().unwrap();
        let mut outbox = Outbox::open(dir.path(), 25).unwrap();
        assert_eq!(outbox.push(|_| vec![0; 10]).unwrap(), Pushed::Queued { seq: 1 });
        assert_eq!(outbox.push(|_| vec![0; 10]).unwrap(), Pushed::Queued { seq: 2 });
        assert_eq!(outbox.push(|_| vec![0; 10]).unwrap(), Pushed::Dropped);
        assert_eq!((outbox.depth(), outbox.dropped()), (2, 1));
        outbox.ack(1).unwrap();
        assert_eq!(outbox.push(|_| vec![0; 10]).unwrap(), Pushed::Queued { seq: 3 });
    }

    #[test]
    fn a_torn_write_is_not_a_frame_and_a_bad_counter_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let mut outbox = Outbox::open(dir.path(), 1 << 20).unwrap();
        outbox.push(|_| vec![7]).unwrap();
        drop(outbox);
        fs::write(dir.path().join("00000000000000000002.tmp"), b"half").unwrap();
        let outbox = Outbox::open(dir.path(), 1 << 20).unwrap();
        assert_eq!(outbox.pending().collect::<Vec<_>>(), [1]);
        assert!(!dir.path().join("00000000000000000002.tmp").exists());
        fs::write(dir.path().join("next_seq"), b"lots").unwrap();
        let err = Outbox::open(dir.path(), 1 << 20).unwrap_err();
        assert!(err.to_string().contains("next_seq"), "{err}");
    }
}
