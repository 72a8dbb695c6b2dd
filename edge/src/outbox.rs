//! The robot's durable outbox: every pseudolabel frame stays on disk until the cloud answers
//! for it, naming it as stored or refusing it.
//!
//! One file per frame (`<seq>.cbor`, the encoded wire message) in one folder, each written to a
//! temporary name, synced, renamed and the folder synced, so a crash or power loss leaves
//! either the whole frame or none of it. The next sequence number is kept in `next_seq` the same
//! way, so numbers are never reused after the queue drains. `incarnation` holds a random number
//! drawn when the outbox is created: a robot whose data folder is wiped starts again from seq 1
//! under a new incarnation, and the cloud, which keys frames by (robot, incarnation, seq), takes
//! none of them for a duplicate.
//!
//! Acks name frames, not a prefix, so a hole in the numbers (a frame refused, a crash between
//! the two writes of [`Outbox::push`]) holds nothing up. A frame that cannot be delivered (the
//! cloud refused it, or it is too large to send) goes to `dead-letter/` with a `.reason` file:
//! nothing is dropped without a trace. When `max_bytes` is reached new frames are refused and
//! counted, never frames already queued: the oldest data is what the cloud is waiting for.

use planloc_protocol::Ack;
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
    #[error("outbox {path}: holds {content:?}, not a number")]
    BadCounter { path: PathBuf, content: String },
}

/// What [`Outbox::push`] did with a frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Pushed {
    Queued {
        seq: u64,
    },
    /// The outbox is full; the frame was dropped (and counted).
    Dropped,
    /// The frame could not be encoded (too large for the wire): only its reason is kept, in
    /// the dead letters.
    DeadLetter {
        seq: u64,
        reason: String,
    },
}

/// What [`Outbox::apply`] did with an ack.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Applied {
    /// Queued frames the ack named as stored, now forgotten.
    pub stored: usize,
    /// Queued frames it refused, now in the dead letters.
    pub refused: usize,
}

#[derive(Debug)]
pub struct Outbox {
    dir: PathBuf,
    max_bytes: u64,
    incarnation: u64,
    /// seq -> size in bytes of the queued frames.
    queued: BTreeMap<u64, u64>,
    queued_bytes: u64,
    next_seq: u64,
    dropped: u64,
    dead_letters: u64,
}

fn io(path: &Path, action: &'static str) -> impl FnOnce(std::io::Error) -> OutboxError {
    let path = path.to_path_buf();
    move |source| OutboxError::Io { path, action, source }
}

/// Syncs a folder, so the names created or renamed in it survive a power loss.
pub(crate) fn sync_dir(dir: &Path) -> Result<(), OutboxError> {
    fs::File::open(dir).and_then(|d| d.sync_all()).map_err(io(dir, "sync folder"))
}

/// Writes `bytes` to `path` so that a crash or power loss leaves the old file or the new one,
/// whole (also used for the robot's other small state files).
pub(crate) fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), OutboxError> {
    let tmp = path.with_extension("tmp");
    let mut file = fs::File::create(&tmp).map_err(io(&tmp, "create"))?;
    file.write_all(bytes).map_err(io(&tmp, "write"))?;
    file.sync_all().map_err(io(&tmp, "sync"))?;
    fs::rename(&tmp, path).map_err(io(path, "rename"))?;
    sync_dir(path.parent().unwrap_or(Path::new(".")))
}

/// A number kept in a file of its own (`None`: no such file).
fn read_number(path: &Path, radix: u32) -> Result<Option<u64>, OutboxError> {
    match fs::read_to_string(path) {
        Ok(text) => u64::from_str_radix(text.trim(), radix)
            .map(Some)
            .map_err(|_| OutboxError::BadCounter { path: path.into(), content: text.chars().take(40).collect() }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(io(path, "read")(e)),
    }
}

const DEAD_LETTERS: &str = "dead-letter";

impl Outbox {
    /// Opens (or creates) the outbox in `dir`, finding the frames a previous run left.
    pub fn open(dir: &Path, max_bytes: u64) -> Result<Outbox, OutboxError> {
        fs::create_dir_all(dir.join(DEAD_LETTERS)).map_err(io(dir, "create folder"))?;
        let incarnation_path = dir.join("incarnation");
        let incarnation = match read_number(&incarnation_path, 16)? {
            Some(incarnation) if incarnation != 0 => incarnation,
            Some(_) => return Err(OutboxError::BadCounter { path: incarnation_path, content: "0".into() }),
            None => {
                let incarnation = rand::random::<u64>().max(1);
                write_atomically(&incarnation_path, format!("{incarnation:016x}").as_bytes())?;
                incarnation
            }
        };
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
        let dead_dir = dir.join(DEAD_LETTERS);
        let dead_letters = fs::read_dir(&dead_dir)
            .map_err(io(&dead_dir, "list"))?
            .filter_map(Result::ok)
            .filter(|e| e.file_name().to_string_lossy().ends_with(".reason"))
            .count() as u64;
        // Sequence numbers start at 1.
        let stored = read_number(&dir.join("next_seq"), 10)?.unwrap_or(1);
        let after_queued = queued.last_key_value().map_or(1, |(seq, _)| seq + 1);
        Ok(Outbox {
            dir: dir.into(),
            max_bytes,
            incarnation,
            queued,
            queued_bytes,
            next_seq: stored.max(after_queued),
            dropped: 0,
            dead_letters,
        })
    }

    /// This outbox's incarnation (never 0).
    pub fn incarnation(&self) -> u64 {
        self.incarnation
    }

    /// The sequence number the next frame gets.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// Queues a frame made by `encode(seq)`; returns once it is on disk. A frame that does not
    /// encode (`Err(reason)`) leaves its reason in the dead letters.
    pub fn push(&mut self, encode: impl FnOnce(u64) -> Result<Vec<u8>, String>) -> Result<Pushed, OutboxError> {
        let seq = self.next_seq;
        let bytes = match encode(seq) {
            Ok(bytes) => bytes,
            Err(reason) => {
                write_atomically(&self.dir.join("next_seq"), (seq + 1).to_string().as_bytes())?;
                self.next_seq = seq + 1;
                self.write_reason(seq, &reason)?;
                return Ok(Pushed::DeadLetter { seq, reason });
            }
        };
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

    /// Applies the cloud's answer: frames it stored are forgotten, frames it refused go to the
    /// dead letters with its reason. An ack for another incarnation is ignored (0: the cloud
    /// could not read the frame's incarnation, and the seq is this incarnation's).
    pub fn apply(&mut self, ack: &Ack) -> Result<Applied, OutboxError> {
        let mut applied = Applied::default();
        if ack.incarnation != self.incarnation && ack.incarnation != 0 {
            return Ok(applied);
        }
        if ack.incarnation == self.incarnation {
            for [first, last] in &ack.stored {
                let seqs: Vec<u64> = self.queued.range(*first..=*last).map(|(seq, _)| *seq).collect();
                for seq in seqs {
                    self.remove(seq)?;
                    applied.stored += 1;
                }
            }
        }
        for refusal in &ack.refused {
            if self.queued.contains_key(&refusal.seq) {
                self.dead_letter(refusal.seq, &refusal.reason)?;
                applied.refused += 1;
            }
        }
        Ok(applied)
    }

    fn remove(&mut self, seq: u64) -> Result<(), OutboxError> {
        let path = self.frame_path(seq);
        match fs::remove_file(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(io(&path, "remove")(e)),
        }
        self.queued_bytes -= self.queued.remove(&seq).unwrap_or(0);
        Ok(())
    }

    /// Moves a queued frame to the dead letters, with why.
    fn dead_letter(&mut self, seq: u64, reason: &str) -> Result<(), OutboxError> {
        let from = self.frame_path(seq);
        let to = self.dir.join(DEAD_LETTERS).join(format!("{seq:020}.cbor"));
        self.write_reason(seq, reason)?;
        fs::rename(&from, &to).map_err(io(&from, "move to the dead letters"))?;
        // Both folders' entries changed.
        sync_dir(&self.dir)?;
        sync_dir(&self.dir.join(DEAD_LETTERS))?;
        self.queued_bytes -= self.queued.remove(&seq).unwrap_or(0);
        tracing::warn!("frame {seq} set aside in {}: {reason}", to.display());
        Ok(())
    }

    fn write_reason(&mut self, seq: u64, reason: &str) -> Result<(), OutboxError> {
        let path = self.dir.join(DEAD_LETTERS).join(format!("{seq:020}.reason"));
        write_atomically(&path, reason.as_bytes())?;
        self.dead_letters += 1;
        Ok(())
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

    /// Frames set aside as undeliverable, since the outbox was created.
    pub fn dead_letters(&self) -> u64 {
        self.dead_letters
    }

    fn frame_path(&self, seq: u64) -> PathBuf {
        self.dir.join(format!("{seq:020}.cbor"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use planloc_protocol::Refusal;

    fn frame(seq: u64) -> Result<Vec<u8>, String> {
        Ok(format!("frame {seq}").into_bytes())
    }

    fn stored(outbox: &Outbox, ranges: &[[u64; 2]]) -> Ack {
        Ack { stored: ranges.to_vec(), ..Ack::stored("r", outbox.incarnation(), 1) }
    }

    #[test]
    fn frames_survive_a_restart_until_acked_and_numbers_are_never_reused() {
        let dir = tempfile::tempdir().unwrap();
        let mut outbox = Outbox::open(dir.path(), 1 << 20).unwrap();
        let incarnation = outbox.incarnation();
        for _ in 0..5 {
            outbox.push(frame).unwrap();
        }
        assert_eq!(outbox.apply(&stored(&outbox, &[[1, 2]])).unwrap().stored, 2);
        drop(outbox);
        let mut outbox = Outbox::open(dir.path(), 1 << 20).unwrap();
        assert_eq!(outbox.incarnation(), incarnation, "the incarnation is kept across restarts");
        assert_eq!(outbox.pending().collect::<Vec<_>>(), [3, 4, 5]);
        assert_eq!(outbox.read(4).unwrap(), b"frame 4");
        assert_eq!(outbox.apply(&stored(&outbox, &[[3, 5]])).unwrap().stored, 3);
        assert_eq!(outbox.depth(), 0);
        drop(outbox);
        // Drained: the next frame still gets a new number.
        let mut outbox = Outbox::open(dir.path(), 1 << 20).unwrap();
        assert_eq!(outbox.push(|_| Ok(vec![1])).unwrap(), Pushed::Queued { seq: 6 });
    }

    #[test]
    fn a_hole_in_the_numbers_holds_nothing_up() {
        let dir = tempfile::tempdir().unwrap();
        let mut outbox = Outbox::open(dir.path(), 1 << 20).unwrap();
        for _ in 0..6 {
            outbox.push(frame).unwrap();
        }
        // Frame 2 was never stored (refused, lost on the way): the others are acked by name.
        assert_eq!(outbox.apply(&stored(&outbox, &[[1, 1], [3, 6]])).unwrap().stored, 5);
        assert_eq!(outbox.pending().collect::<Vec<_>>(), [2]);
    }

    #[test]
    fn a_refused_frame_goes_to_the_dead_letters_with_its_reason() {
        let dir = tempfile::tempdir().unwrap();
        let mut outbox = Outbox::open(dir.path(), 1 << 20).unwrap();
        outbox.push(frame).unwrap();
        outbox.push(frame).unwrap();
        let refusal = Ack::refused("r", outbox.incarnation(), 1, "camera name too long");
        assert_eq!(outbox.apply(&refusal).unwrap(), Applied { stored: 0, refused: 1 });
        assert_eq!(outbox.pending().collect::<Vec<_>>(), [2]);
        let dead = dir.path().join(DEAD_LETTERS);
        assert_eq!(fs::read(dead.join("00000000000000000001.cbor")).unwrap(), b"frame 1");
        assert_eq!(fs::read_to_string(dead.join("00000000000000000001.reason")).unwrap(), "camera name too long");
        // A frame too large to encode keeps only its reason, and takes a number.
        assert_eq!(
            outbox.push(|_| Err("17 MB, over the wire's limit".into())).unwrap(),
            Pushed::DeadLetter { seq: 3, reason: "17 MB, over the wire's limit".into() }
        );
        assert_eq!(outbox.push(frame).unwrap(), Pushed::Queued { seq: 4 });
        drop(outbox);
        let outbox = Outbox::open(dir.path(), 1 << 20).unwrap();
        assert_eq!(outbox.dead_letters(), 2);
    }

    #[test]
    fn acks_of_another_incarnation_are_ignored_and_a_wiped_folder_starts_a_new_one() {
        let dir = tempfile::tempdir().unwrap();
        let mut outbox = Outbox::open(dir.path(), 1 << 20).unwrap();
        outbox.push(frame).unwrap();
        let other = Ack { incarnation: outbox.incarnation() ^ 1, ..stored(&outbox, &[[1, 1]]) };
        assert_eq!(outbox.apply(&other).unwrap(), Applied::default());
        let old = Ack { refused: vec![Refusal { seq: 1, reason: "x".into() }], ..other };
        assert_eq!(outbox.apply(&old).unwrap(), Applied::default());
        let incarnation = outbox.incarnation();
        drop(outbox);
        fs::remove_dir_all(dir.path()).unwrap();
        let outbox = Outbox::open(dir.path(), 1 << 20).unwrap();
        assert_ne!(outbox.incarnation(), incarnation);
        assert_eq!(outbox.next_seq(), 1);
    }

    #[test]
    fn a_full_outbox_drops_new_frames_and_keeps_old_ones() {
        let dir = tempfile::tempdir().unwrap();
        let mut outbox = Outbox::open(dir.path(), 25).unwrap();
        assert_eq!(outbox.push(|_| Ok(vec![0; 10])).unwrap(), Pushed::Queued { seq: 1 });
        assert_eq!(outbox.push(|_| Ok(vec![0; 10])).unwrap(), Pushed::Queued { seq: 2 });
        assert_eq!(outbox.push(|_| Ok(vec![0; 10])).unwrap(), Pushed::Dropped);
        assert_eq!((outbox.depth(), outbox.dropped()), (2, 1));
        outbox.apply(&stored(&outbox, &[[1, 1]])).unwrap();
        assert_eq!(outbox.push(|_| Ok(vec![0; 10])).unwrap(), Pushed::Queued { seq: 3 });
    }

    #[test]
    fn a_torn_write_is_not_a_frame_and_a_bad_counter_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let mut outbox = Outbox::open(dir.path(), 1 << 20).unwrap();
        outbox.push(|_| Ok(vec![7])).unwrap();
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
