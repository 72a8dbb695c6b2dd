//! MCAP storage: one `.mcap` file memory-mapped, its channels and message counts, and its
//! messages in log-time order (through the chunk indexes, or by a bounded linear scan of a file
//! without a usable summary). Every length the file declares is checked before mcap allocates.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use mcap::sans_io::indexed_reader::{IndexedReadEvent, IndexedReader, IndexedReaderOptions};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use memmap2::Mmap;

use crate::error::BagError;
use crate::reader::{ChannelInfo, RawMessage};

/// One chunk may decompress to at most this; real chunks are about 1 MiB.
const MAX_CHUNK_BYTES: u64 = 1 << 30;
/// zstd's densest blocks (runs of one byte) reach about 32768:1; more means a corrupt index.
const MAX_COMPRESSION_RATIO: u64 = 40_000;
/// Start magic, footer record and end magic: anything shorter cannot be an MCAP file.
const MIN_MCAP_BYTES: u64 = 8 + 29 + 8;

/// An open, memory-mapped `.mcap` file.
pub(crate) struct McapFile {
    mcap_path: PathBuf,
    mmap: Mmap,
    pub(crate) channels: BTreeMap<u16, ChannelInfo>,
    pub(crate) counts: BTreeMap<u16, u64>,
    /// `None` when the file has no usable summary and messages come from a linear scan.
    summary: Option<mcap::Summary>,
}

impl McapFile {
    /// Opens a `.mcap` file and reads its channels (from the summary, or by a scan).
    pub(crate) fn open(mcap_path: &Path) -> Result<McapFile, BagError> {
        let mcap_path = mcap_path.to_path_buf();
        let io = |action, source| BagError::Io { action, path: mcap_path.clone(), source };
        let bag_error = |problem: String| BagError::Bag { path: mcap_path.clone(), problem };
        let file = File::open(&mcap_path).map_err(|e| io("open", e))?;
        let file_len = file.metadata().map_err(|e| io("stat", e))?.len();
        if file_len < MIN_MCAP_BYTES {
            return Err(bag_error(format!("{file_len} bytes is too short for an MCAP file (truncated or empty?)")));
        }
        // SAFETY: the map is read-only. Another process truncating the file while it is mapped
        // would fault, as with any mmap reader; bags are not rewritten in place.
        #[allow(unsafe_code)]
        let mmap = unsafe { Mmap::map(&file) }.map_err(|e| io("memory-map", e))?;
        if !mmap.starts_with(mcap::MAGIC) {
            return Err(bag_error("does not start with the MCAP magic bytes; not an MCAP file".into()));
        }
        let mcap_error = |doing, source| BagError::Mcap { path: mcap_path.clone(), doing, source };
        check_summary_strings(&mmap).map_err(bag_error)?;
        let summary = mcap::Summary::read(&mmap).map_err(|e| {
            mcap_error(
                "reading the summary (a recording cut off before its end has none; \
                 `mcap recover` can rebuild it)",
                e,
            )
        })?;
        let summary = summary.filter(|s| {
            // Without statistics or chunk indexes the summary cannot list or find messages.
            s.stats.as_ref().is_some_and(|st| st.message_count == 0 || !s.chunk_indexes.is_empty())
        });
        let mut channels = BTreeMap::new();
        let mut counts: BTreeMap<u16, u64> = BTreeMap::new();
        match &summary {
            Some(s) => {
                check_chunk_indexes(s, file_len).map_err(bag_error)?;
                for (id, ch) in &s.channels {
                    channels.insert(*id, channel_info(ch));
                }
                if let Some(stats) = &s.stats {
                    counts.clone_from(&stats.channel_message_counts);
                }
            }
            None => {
                check_strings_in(&mmap, scan_options(&mmap)).map_err(bag_error)?;
                scan_messages(&mmap, |message| {
                    channels.entry(message.channel.id).or_insert_with(|| channel_info(&message.channel));
                    *counts.entry(message.channel.id).or_default() += 1;
                })
                .map_err(|e| mcap_error("scanning messages", e))?;
            }
        }
        Ok(McapFile { mcap_path, mmap, channels, counts, summary })
    }

    /// Whether messages come from a linear scan because the file has no usable summary.
    #[cfg(test)]
    pub(crate) fn reads_by_scan(&self) -> bool {
        self.summary.is_none()
    }

    /// The messages (of `topic` only, if given), in log-time order.
    pub(crate) fn messages(&self, topic: Option<&str>) -> McapMessages<'_> {
        McapMessages::new(self, topic)
    }
}

/// Reads every message of a file without a usable summary, in file order. mcap's
/// `MessageStream` trusts record lengths, so a corrupt length inside a chunk would make it
/// allocate exabytes; this bounds every record by what the file could plausibly hold.
fn scan_messages(file: &[u8], mut on_message: impl FnMut(mcap::Message<'static>)) -> Result<(), mcap::McapError> {
    let mut messages = LinearMessages::new(file);
    while let Some(message) = messages.next(file) {
        on_message(message?);
    }
    Ok(())
}

/// A file's messages in file order, read by mcap's sans-io reader from the mapped bytes.
struct LinearMessages {
    reader: mcap::sans_io::MessageReader,
    offset: usize,
}

impl LinearMessages {
    fn new(file: &[u8]) -> LinearMessages {
        LinearMessages { reader: mcap::sans_io::MessageReader::new_with_options(scan_options(file)), offset: 0 }
    }

    fn next(&mut self, file: &[u8]) -> Option<Result<mcap::Message<'static>, mcap::McapError>> {
        use mcap::sans_io::MessageReadEvent;
        loop {
            match self.reader.next_event()? {
                Err(e) => return Some(Err(e)),
                Ok(MessageReadEvent::ReadRequest(need)) => {
                    let n = need.min(file.len() - self.offset);
                    self.reader.insert(n).copy_from_slice(&file[self.offset..self.offset + n]);
                    self.reader.notify_read(n);
                    self.offset += n;
                }
                Ok(MessageReadEvent::Message(message)) => return Some(Ok(message)),
            }
        }
    }
}

/// How a file without a usable summary is read: every record bounded by what the file could
/// plausibly hold.
fn scan_options(file: &[u8]) -> LinearReaderOptions {
    let plausible = (file.len() as u64).saturating_mul(64).clamp(64 << 20, MAX_CHUNK_BYTES);
    LinearReaderOptions::default().with_record_length_limit(plausible as usize)
}

/// mcap (through binrw) reserves a string's declared length before reading its bytes, so a
/// record of a few bytes that declares a 4 GiB topic name allocates 4 GiB (an abort wherever
/// that much cannot be had). This checks, before mcap parses the summary, that every string in
/// it fits in its record. Chunks read through the summary hold only messages, which mcap reads
/// without strings.
fn check_summary_strings(file: &[u8]) -> Result<(), String> {
    // The footer's body (summary_start, summary_offset_start, crc) ends 8 bytes (the magic)
    // before the end of the file; mcap itself reports a file too short for one.
    let Some(start) = file.len().checked_sub(28).and_then(|at| file.get(at..at + 8)) else {
        return Ok(());
    };
    let summary_start = u64::from_le_bytes(start.try_into().unwrap_or_default());
    match usize::try_from(summary_start).ok().and_then(|at| file.get(at..)) {
        Some(summary) if summary_start != 0 => check_strings_in(
            summary,
            LinearReaderOptions::default().with_skip_start_magic(true).with_record_length_limit(summary.len()),
        ),
        // No summary, or one past the end: mcap reports it without allocating.
        _ => Ok(()),
    }
}

/// Checks the strings of every record `bytes` holds, chunks decompressed, read with `options`
/// as mcap will read them. A record mcap cannot read is left for mcap to report.
fn check_strings_in(bytes: &[u8], options: LinearReaderOptions) -> Result<(), String> {
    let mut reader = LinearReader::new_with_options(options);
    let mut offset = 0;
    while let Some(event) = reader.next_event() {
        match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let n = need.min(bytes.len() - offset);
                reader.insert(n).copy_from_slice(&bytes[offset..offset + n]);
                reader.notify_read(n);
                offset += n;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => check_record_strings(opcode, data)?,
            Err(_) => return Ok(()),
        }
    }
    Ok(())
}

/// The fields of a record up to its last string.
#[derive(Clone, Copy)]
enum Field {
    /// Fixed-size fields, this many bytes.
    Fixed(usize),
    /// A u32 length and that many bytes of UTF-8.
    Str,
    /// A u32 byte length and that many bytes of fixed-size entries.
    IntMap,
    /// A u32 byte length, then key and value strings.
    StrMap,
}

/// Fails if a string of the record claims more bytes than the record has left. A record cut
/// short before a string's length is left for mcap, which reports it without allocating.
fn check_record_strings(opcode: u8, body: &[u8]) -> Result<(), String> {
    use Field::{Fixed, IntMap, Str, StrMap};
    use mcap::records::op;
    let layout: &[Field] = match opcode {
        op::HEADER => &[Str, Str],
        op::SCHEMA => &[Fixed(2), Str, Str],
        op::CHANNEL => &[Fixed(4), Str, Str, StrMap],
        op::CHUNK => &[Fixed(28), Str],
        op::CHUNK_INDEX => &[Fixed(32), IntMap, Fixed(8), Str],
        op::ATTACHMENT => &[Fixed(16), Str, Str],
        op::ATTACHMENT_INDEX => &[Fixed(40), Str, Str],
        op::METADATA => &[Str, StrMap],
        op::METADATA_INDEX => &[Fixed(16), Str],
        _ => &[],
    };
    let mut rest = body;
    for field in layout {
        let taken = match field {
            Fixed(n) => rest.get(*n..).map(|r| rest = r),
            Str => take_string(&mut rest, opcode)?,
            IntMap => take_u32(&mut rest).and_then(|len| rest.get(len as usize..)).map(|r| rest = r),
            StrMap => match take_u32(&mut rest) {
                Some(len) => {
                    let end = rest.len().saturating_sub(len as usize);
                    while rest.len() > end {
                        if take_string(&mut rest, opcode)?.is_none() || take_string(&mut rest, opcode)?.is_none() {
                            return Ok(());
                        }
                    }
                    Some(())
                }
                None => None,
            },
        };
        if taken.is_none() {
            return Ok(());
        }
    }
    Ok(())
}

fn take_u32(rest: &mut &[u8]) -> Option<u32> {
    let (len, after) = rest.split_first_chunk::<4>()?;
    *rest = after;
    Some(u32::from_le_bytes(*len))
}

/// Takes one string off `rest`; `None` if not even its length is there.
fn take_string(rest: &mut &[u8], opcode: u8) -> Result<Option<()>, String> {
    let Some(len) = take_u32(rest) else { return Ok(None) };
    let Some(after) = rest.get(len as usize..) else {
        return Err(format!(
            "a record (opcode {opcode:#04x}) declares a {len}-byte string with {} bytes left in it \
             (corrupt file)",
            rest.len()
        ));
    };
    *rest = after;
    Ok(Some(()))
}

fn channel_info(ch: &mcap::Channel<'_>) -> ChannelInfo {
    ChannelInfo {
        topic: ch.topic.clone(),
        message_type: ch.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default(),
        message_encoding: ch.message_encoding.clone(),
    }
}

/// Rejects chunk indexes that point outside the file or would make the MCAP library allocate
/// an absurd buffer, so a corrupt summary becomes an error rather than an abort.
fn check_chunk_indexes(summary: &mcap::Summary, file_len: u64) -> Result<(), String> {
    for (i, ci) in summary.chunk_indexes.iter().enumerate() {
        let end = ci.chunk_start_offset.checked_add(ci.chunk_length);
        if end.is_none_or(|end| end > file_len) {
            return Err(format!(
                "chunk {i} at byte {} with length {} runs past the end of the {file_len}-byte \
                 file (truncated or corrupt index)",
                ci.chunk_start_offset, ci.chunk_length
            ));
        }
        if ci.compressed_size > ci.chunk_length {
            return Err(format!(
                "chunk {i} claims {} compressed bytes in a {}-byte record (corrupt index)",
                ci.compressed_size, ci.chunk_length
            ));
        }
        let plausible = ci.compressed_size.saturating_mul(MAX_COMPRESSION_RATIO).max(4096);
        if ci.uncompressed_size > plausible.min(MAX_CHUNK_BYTES) {
            return Err(format!(
                "chunk {i} claims to decompress {} bytes into {}; corrupt index, or a chunk \
                 over the {MAX_CHUNK_BYTES} bytes this reader accepts",
                ci.compressed_size, ci.uncompressed_size
            ));
        }
    }
    Ok(())
}

/// A file without a usable summary is read in one pass and sorted by log time within a window
/// of this many bytes of messages: recorders write in near time order, and the window bounds
/// memory however large the file (sorting all of it held every message: 2 MB of compressed
/// file became 6 GB).
const MAX_REORDER_BYTES: usize = 64 << 20;

/// A message of a linear scan, ordered by (log time, place in the file).
type Scanned = std::cmp::Reverse<(u64, u64, u64, u16, Vec<u8>)>;
/// A scanned message: log time, publish time, channel id, data.
type ScannedMessage = (u64, u64, u16, Vec<u8>);

/// The linear scan of a file without a usable summary, sorted within [`MAX_REORDER_BYTES`].
struct Scan {
    messages: LinearMessages,
    topic: Option<String>,
    window: std::collections::BinaryHeap<Scanned>,
    window_bytes: usize,
    max_window_bytes: usize,
    read: u64,
    ended: bool,
}

impl Scan {
    fn new(file: &[u8], topic: Option<&str>, max_window_bytes: usize) -> Scan {
        Scan {
            messages: LinearMessages::new(file),
            topic: topic.map(str::to_owned),
            window: Default::default(),
            window_bytes: 0,
            max_window_bytes,
            read: 0,
            ended: false,
        }
    }

    /// The next message by log time among the window's: (log, publish, channel, data).
    fn next(&mut self, file: &[u8]) -> Option<Result<ScannedMessage, mcap::McapError>> {
        while !self.ended && self.window_bytes < self.max_window_bytes {
            match self.messages.next(file) {
                None => self.ended = true,
                Some(Err(e)) => return Some(Err(e)),
                Some(Ok(m)) if self.topic.as_deref().is_none_or(|t| t == m.channel.topic) => {
                    let data = m.data.into_owned();
                    self.window_bytes += data.len();
                    self.read += 1;
                    self.window.push(std::cmp::Reverse((m.log_time, self.read, m.publish_time, m.channel.id, data)));
                }
                Some(Ok(_)) => {}
            }
        }
        let std::cmp::Reverse((log_time, _, publish_time, channel_id, data)) = self.window.pop()?;
        self.window_bytes -= data.len();
        Some(Ok((log_time, publish_time, channel_id, data)))
    }
}

enum Source {
    Indexed(Box<IndexedReader>),
    /// Messages of a file without a usable summary, read in one pass and sorted in a window.
    Scan(Box<Scan>),
    /// An error to report once, then end.
    Failed(Option<BagError>),
}

/// Iterator over a file's messages in log-time order; ends after the first error.
pub(crate) struct McapMessages<'a> {
    bag: &'a McapFile,
    source: Source,
}

impl<'a> McapMessages<'a> {
    fn new(bag: &'a McapFile, topic: Option<&str>) -> McapMessages<'a> {
        let mcap_error = |doing, source| BagError::Mcap { path: bag.mcap_path.clone(), doing, source };
        let source = match &bag.summary {
            Some(summary) => {
                let mut options = IndexedReaderOptions::new().with_record_length_limit(MAX_CHUNK_BYTES as usize);
                if let Some(topic) = topic {
                    options = options.include_topics([topic]);
                }
                match IndexedReader::new_with_options(summary, options) {
                    Ok(reader) => Source::Indexed(Box::new(reader)),
                    Err(e) => Source::Failed(Some(mcap_error("indexing chunks", e))),
                }
            }
            None => Source::Scan(Box::new(Scan::new(&bag.mmap, topic, MAX_REORDER_BYTES))),
        };
        McapMessages { bag, source }
    }

    fn raw(
        bag: &'a McapFile,
        channel_id: u16,
        log_time_ns: u64,
        publish_time_ns: u64,
        data: Vec<u8>,
    ) -> Result<RawMessage<'a>, BagError> {
        let Some(channel) = bag.channels.get(&channel_id) else {
            return Err(BagError::Bag {
                path: bag.mcap_path.clone(),
                problem: format!(
                    "message at {log_time_ns} ns is on channel {channel_id}, which the file \
                     does not describe (corrupt file)"
                ),
            });
        };
        Ok(RawMessage {
            topic: &channel.topic,
            message_type: &channel.message_type,
            log_time_ns,
            publish_time_ns,
            data,
        })
    }

    fn next_indexed(&mut self) -> Option<Result<RawMessage<'a>, BagError>> {
        let bag = self.bag;
        let mcap_error = |e| BagError::Mcap { path: bag.mcap_path.clone(), doing: "reading messages", source: e };
        loop {
            let Source::Indexed(reader) = &mut self.source else {
                return None;
            };
            let (offset, length) = match reader.next_event()? {
                Err(e) => return Some(Err(mcap_error(e))),
                Ok(IndexedReadEvent::Message { header, data }) => {
                    let data = data.to_vec();
                    return Some(Self::raw(bag, header.channel_id, header.log_time, header.publish_time, data));
                }
                Ok(IndexedReadEvent::ReadChunkRequest { offset, length }) => (offset, length),
            };
            let chunk = usize::try_from(offset).ok().and_then(|start| bag.mmap.get(start..start.checked_add(length)?));
            let Some(chunk) = chunk else {
                return Some(Err(BagError::Bag {
                    path: bag.mcap_path.clone(),
                    problem: format!(
                        "chunk data at byte {offset} with length {length} runs past the end \
                         of the file (truncated or corrupt index)"
                    ),
                }));
            };
            if let Err(e) = reader.insert_chunk_record_data(offset, chunk) {
                return Some(Err(mcap_error(e)));
            }
        }
    }
}

impl<'a> Iterator for McapMessages<'a> {
    type Item = Result<RawMessage<'a>, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        let item = match &mut self.source {
            Source::Indexed(_) => self.next_indexed(),
            Source::Scan(scan) => match scan.next(&self.bag.mmap)? {
                Ok((log_time_ns, publish_time_ns, channel_id, data)) => {
                    Some(Self::raw(self.bag, channel_id, log_time_ns, publish_time_ns, data))
                }
                Err(e) => Some(Err(BagError::Mcap {
                    path: self.bag.mcap_path.clone(),
                    doing: "scanning messages",
                    source: e,
                })),
            },
            Source::Failed(error) => error.take().map(Err),
        };
        if matches!(item, Some(Err(_))) {
            // One error ends the iteration: a reader past a corrupt chunk cannot resync.
            self.source = Source::Failed(None);
        }
        item
    }
}

#[cfg(test)]
mod scan_tests {
    use super::*;

    #[test]
    fn a_scan_sorts_within_its_window_and_holds_no_more() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("raw.mcap");
        let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
        let mut w = mcap::WriteOptions::new()
            .emit_summary_records(false)
            .emit_summary_offsets(false)
            .chunk_size(Some(4096))
            .create(file)
            .unwrap();
        let channel = w.add_channel(0, "/t", "cdr", &Default::default()).unwrap();
        // 100 messages of 1000 bytes; each pair written in reverse time order, and the last
        // message the earliest of all.
        let times: Vec<u64> = (0..100).map(|i| if i % 2 == 0 { i + 1 } else { i - 1 } + 10).chain([0]).collect();
        for &log_time in &times {
            let header = mcap::records::MessageHeader { channel_id: channel, sequence: 0, log_time, publish_time: 0 };
            w.write_to_known_channel(&header, &[7; 1000]).unwrap();
        }
        w.finish().unwrap();
        drop(w);
        let bytes = std::fs::read(&path).unwrap();
        let mut scan = Scan::new(&bytes, None, 5_000);
        let mut order = Vec::new();
        while let Some(message) = scan.next(&bytes) {
            assert!(scan.window_bytes <= 5_000 + 1000, "the window grew to {} bytes", scan.window_bytes);
            order.push(message.unwrap().0);
            if order.len() == 1 {
                assert!(scan.messages.offset < bytes.len() / 2, "the first message waited for the whole file");
            }
        }
        // Pairs come sorted; the earliest message, written last, comes as soon as it is in the
        // window, after what had already left it.
        let late = order.iter().position(|t| *t == 0).unwrap();
        assert!(late > 90, "{order:?}");
        let mut others = order.clone();
        others.remove(late);
        assert_eq!(others, (10..110).collect::<Vec<u64>>());
    }
}
