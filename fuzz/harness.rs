//! A small deterministic mutation fuzzer, shared by the `tests/fuzz*.rs` of each crate through
//! `#[path = "../../fuzz/harness.rs"] mod harness;` (stable Rust, no extra dependencies).
//!
//! Each input is a seed (real bytes: a file the project writes, or a message it encodes) with
//! 1 to 8 mutations stacked on it: bit flips, bytes set to 0/0xff/0x7f/0x80, 2/4/8-byte fields
//! overwritten with huge, negative or off-by-one lengths, ranges inserted, deleted or
//! duplicated, truncation, splices of two seeds, and for text formats numbers and tokens from
//! a dictionary. Input `i` of a run depends only on (`PLANLOC_FUZZ_SEED`, `i`), so a failure
//! is reproduced by its index alone.
//!
//! Every decode runs under `catch_unwind`. A panic is a defect: the input is saved under
//! `$CARGO_TARGET_DIR/fuzz-failures/` (or the temp folder) and the run fails naming the file.
//! Memory is measured by a counting global allocator (the most the decoding thread had
//! allocated at once for one input, above what was live before it; this catches a huge
//! allocation even where the pages are never touched) and by the process's peak RSS (`VmHWM`),
//! and both are checked against the caller's bounds.
//!
//! `PLANLOC_FUZZ_INPUTS` sets the number of inputs of the `#[ignore]`d long runs (default 10^6);
//! the CI slices run a few thousand. `PLANLOC_FUZZ_ONLY=i` runs input `i` alone and saves it.
//! `PLANLOC_FUZZ_SHARD=k/n` runs the inputs `i` with `i % n == k`: n processes side by side
//! cover a long run between them, each input exactly once.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::{Cell, RefCell};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::PathBuf;
use std::sync::Once;
use std::time::{Duration, Instant};

/// Inputs of a long run unless `PLANLOC_FUZZ_INPUTS` says otherwise.
pub const LONG_RUN_INPUTS: u64 = 1_000_000;

/// The number of inputs of a long (`#[ignore]`d) run.
pub fn long_run_inputs() -> u64 {
    std::env::var("PLANLOC_FUZZ_INPUTS").ok().and_then(|v| v.parse().ok()).unwrap_or(LONG_RUN_INPUTS)
}

/// `PLANLOC_FUZZ_ONLY=i`: run input `i` alone (to time it, or to debug it), saving it.
fn only_input() -> Option<u64> {
    std::env::var("PLANLOC_FUZZ_ONLY").ok().and_then(|v| v.parse().ok())
}

/// `PLANLOC_FUZZ_SHARD=k/n`: this process runs the inputs `i % n == k` (k < n). Anything else
/// set there is an error rather than a silently different run.
fn shard() -> (u64, u64) {
    let Ok(value) = std::env::var("PLANLOC_FUZZ_SHARD") else { return (0, 1) };
    let parsed = value.split_once('/').and_then(|(k, n)| Some((k.parse::<u64>().ok()?, n.parse::<u64>().ok()?)));
    match parsed {
        Some((k, n)) if n > 0 && k < n => (k, n),
        _ => panic!("PLANLOC_FUZZ_SHARD={value:?}: expected k/n with k < n, e.g. 0/2"),
    }
}

fn base_seed() -> u64 {
    std::env::var("PLANLOC_FUZZ_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(0x5eed)
}

// ---------------------------------------------------------------------------------------------
// Memory: a counting allocator.

struct Counting;

thread_local! {
    // Per thread, so tests running side by side do not count each other's bytes. Const
    // initialised `Cell`s: reading them never allocates, which an allocator must not.
    static LIVE: Cell<usize> = const { Cell::new(0) };
    static PEAK: Cell<usize> = const { Cell::new(0) };
}

fn grew(bytes: usize) {
    // `try_with`: a thread's last frees come after its thread-locals are gone.
    let _ = LIVE.try_with(|live| {
        live.set(live.get() + bytes);
        let _ = PEAK.try_with(|peak| peak.set(peak.get().max(live.get())));
    });
}

fn shrank(bytes: usize) {
    let _ = LIVE.try_with(|live| live.set(live.get().saturating_sub(bytes)));
}

// SAFETY: forwards to the system allocator unchanged; only counts bytes.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: same contract as the caller's.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            grew(layout.size());
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) };
        shrank(layout.size());
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: same contract as the caller's.
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            grew(layout.size());
        }
        p
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: same contract as the caller's.
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            if new_size >= layout.size() {
                grew(new_size - layout.size());
            } else {
                shrank(layout.size() - new_size);
            }
        }
        p
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// The process's peak resident set (`VmHWM`), in bytes; 0 where /proc is missing.
pub fn peak_rss_bytes() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let kb = status.lines().find_map(|l| l.strip_prefix("VmHWM:")).and_then(|v| v.trim().strip_suffix("kB"));
    kb.and_then(|v| v.trim().parse::<u64>().ok()).map_or(0, |kb| kb * 1024)
}

// ---------------------------------------------------------------------------------------------
// Randomness: SplitMix64, so input `i` is a pure function of (base seed, i).

pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (`n` > 0).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }

    pub fn chance(&mut self, one_in: usize) -> bool {
        self.below(one_in) == 0
    }

    pub fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[self.below(items.len())]
    }

    /// Mostly small: lengths of ranges to insert or delete.
    fn small_len(&mut self, max: usize) -> usize {
        let cap = if self.chance(8) { max } else { max.min(16) };
        1 + self.below(cap.max(1))
    }
}

// ---------------------------------------------------------------------------------------------
// Mutations.

/// Lengths and counts that break decoders: 0, 1, off by one, sign bits, all ones.
const INTERESTING: [u64; 16] = [
    0,
    1,
    2,
    0x7f,
    0x80,
    0xff,
    0x7fff,
    0x8000,
    0xffff,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_ffff,
    0x1_0000_0000,
    0x7fff_ffff_ffff_ffff,
    0x8000_0000_0000_0000,
    u64::MAX,
];

/// Numbers for text formats: huge, negative, fractional, non-finite.
const TEXT_NUMBERS: [&str; 16] = [
    "0",
    "-1",
    "1",
    "3",
    "65535",
    "2147483647",
    "4294967295",
    "4294967296",
    "9223372036854775807",
    "18446744073709551616",
    "-9223372036854775808",
    "1e308",
    "1e-320",
    "nan",
    "inf",
    "0.5",
];

/// Makes inputs from seeds.
pub struct Mutator<'a> {
    seeds: &'a [Vec<u8>],
    dictionary: &'a [&'a [u8]],
    max_len: usize,
}

impl<'a> Mutator<'a> {
    /// `dictionary`: tokens of the format (keywords, delimiters) to insert; may be empty.
    pub fn new(seeds: &'a [Vec<u8>], dictionary: &'a [&'a [u8]]) -> Mutator<'a> {
        assert!(!seeds.is_empty(), "a fuzz target needs at least one seed");
        let longest = seeds.iter().map(Vec::len).max().unwrap_or(0);
        Mutator { seeds, dictionary, max_len: (2 * longest).max(4096) }
    }

    /// A seed with 1 to 8 mutations.
    pub fn input(&self, rng: &mut Rng) -> Vec<u8> {
        let mut bytes = rng.pick(self.seeds).clone();
        let most = if rng.chance(4) { 8 } else { 3 };
        let count = 1 + rng.below(most);
        for _ in 0..count {
            self.mutate(rng, &mut bytes);
        }
        bytes.truncate(self.max_len);
        bytes
    }

    /// One mutation of `bytes`, in place.
    pub fn mutate(&self, rng: &mut Rng, bytes: &mut Vec<u8>) {
        let len = bytes.len();
        let at = |rng: &mut Rng| rng.below(len.max(1));
        match rng.below(13) {
            // Empty input: only growing mutations apply.
            _ if len == 0 => bytes.extend_from_slice(rng.pick::<Vec<u8>>(self.seeds)),
            0 | 1 => {
                let i = at(rng);
                bytes[i] ^= 1 << rng.below(8);
            }
            2 => {
                let i = at(rng);
                let random = rng.next_u64() as u8;
                bytes[i] = *rng.pick(&[0u8, 0xff, 0x7f, 0x80, 1, random]);
            }
            3 | 4 => {
                // A 2, 4 or 8-byte field, either byte order, set to an interesting value, or to
                // the input's own length plus or minus a little.
                let width = *rng.pick(&[2usize, 4, 8]);
                let value = if rng.chance(4) {
                    (len as u64).wrapping_add(rng.below(5) as u64).wrapping_sub(2)
                } else {
                    *rng.pick(&INTERESTING)
                };
                let le = value.to_le_bytes();
                let mut field = le[..width].to_vec();
                if rng.chance(2) {
                    field.reverse();
                }
                let i = rng.below(len.saturating_sub(width) + 1);
                let end = (i + width).min(len);
                bytes[i..end].copy_from_slice(&field[..end - i]);
            }
            5 => {
                let i = at(rng);
                let delta = 1 + rng.below(35) as u8;
                bytes[i] = if rng.chance(2) { bytes[i].wrapping_add(delta) } else { bytes[i].wrapping_sub(delta) };
            }
            6 => {
                // Insert random bytes or a run of one byte.
                let n = rng.small_len(256);
                let fill: Vec<u8> = if rng.chance(2) {
                    (0..n).map(|_| rng.next_u64() as u8).collect()
                } else {
                    vec![rng.next_u64() as u8; n]
                };
                let i = rng.below(len + 1);
                bytes.splice(i..i, fill);
            }
            7 => {
                let i = at(rng);
                let n = rng.small_len(len - i);
                bytes.drain(i..(i + n).min(len));
            }
            8 => {
                // Duplicate a range somewhere else.
                let i = at(rng);
                let n = rng.small_len(len - i).min(len - i);
                let chunk = bytes[i..i + n].to_vec();
                let j = rng.below(len + 1);
                bytes.splice(j..j, chunk);
            }
            9 => bytes.truncate(rng.below(len)),
            10 => {
                // Splice: this input up to a point, another seed from a point.
                let other = rng.pick(self.seeds);
                let i = rng.below(len + 1);
                let j = rng.below(other.len() + 1);
                bytes.truncate(i);
                bytes.extend_from_slice(&other[j..]);
            }
            11 => {
                // Text: replace the number at a random digit with another.
                let i = at(rng);
                let Some(start) = (i..len).find(|&k| bytes[k].is_ascii_digit()) else { return };
                let end = (start..len).find(|&k| !bytes[k].is_ascii_digit() && bytes[k] != b'.').unwrap_or(len);
                let number = rng.pick(&TEXT_NUMBERS).as_bytes().to_vec();
                bytes.splice(start..end, number);
            }
            _ => {
                // A token of the format, or a separator.
                const SEPARATORS: [&[u8]; 5] = [b" ", b"\n", b"\0", b"\"", b"-"];
                let token: &[u8] = if !self.dictionary.is_empty() && rng.chance(2) {
                    rng.pick::<&[u8]>(self.dictionary)
                } else {
                    rng.pick::<&[u8]>(&SEPARATORS)
                };
                let i = rng.below(len + 1);
                bytes.splice(i..i, token.iter().copied());
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Running.

/// What a run did.
#[derive(Debug)]
pub struct Report {
    pub target: String,
    pub inputs: u64,
    pub elapsed: Duration,
    /// Inputs the decoder accepted (not an error).
    pub accepted: u64,
    pub panics: u64,
    /// Panics inside the decoder that it caught and turned into an error itself.
    pub caught_inside: u64,
    pub first_caught_inside: Option<String>,
    /// The most any one input had allocated at once, above what was live before it.
    pub max_input_bytes: usize,
    /// The slowest input and its index.
    pub slowest: (Duration, u64),
    pub peak_rss: u64,
}

impl std::fmt::Display for Report {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let secs = self.elapsed.as_secs_f64();
        write!(
            f,
            "fuzz {}: {} inputs in {secs:.1} s ({:.0}/s), {} accepted, {} panics, peak RSS {} MiB, \
             at most {:.1} MiB allocated by one input, slowest input {:.1} ms (#{})",
            self.target,
            self.inputs,
            self.inputs as f64 / secs.max(1e-9),
            self.accepted,
            self.panics,
            self.peak_rss >> 20,
            self.max_input_bytes as f64 / f64::from(1 << 20),
            self.slowest.0.as_secs_f64() * 1e3,
            self.slowest.1,
        )?;
        if let Some(first) = &self.first_caught_inside {
            write!(f, "; {} panics caught by the decoder itself, first {first}", self.caught_inside)?;
        }
        Ok(())
    }
}

/// The bounds a run must keep.
#[derive(Debug, Clone, Copy)]
pub struct Bounds {
    /// Most bytes one input may have allocated at once.
    pub per_input_bytes: usize,
    /// Most the process may have resident, ever (`VmHWM`).
    pub peak_rss_bytes: u64,
}

/// 256 MiB an input and 1 GiB in all: far above what any real file of these tests needs, far
/// below what an unchecked length asks for.
pub const DEFAULT_BOUNDS: Bounds = Bounds { per_input_bytes: 256 << 20, peak_rss_bytes: 1 << 30 };

thread_local! {
    /// Set while this thread runs a decode: its panics are recorded here, not printed.
    static CAUGHT: RefCell<Option<Vec<String>>> = const { RefCell::new(None) };
}

/// Records panics of fuzzing threads (with their place) instead of printing each one; other
/// threads keep the default hook.
fn install_quiet_panic_hook() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            let recorded = CAUGHT.with(|c| match c.borrow_mut().as_mut() {
                Some(list) => {
                    list.push(info.to_string());
                    true
                }
                None => false,
            });
            if !recorded {
                default(info);
            }
        }));
    });
}

/// Panics raised while decoding one input, including any the decoder caught itself.
fn with_panics_recorded<R>(f: impl FnOnce() -> R) -> (R, Vec<String>) {
    CAUGHT.with(|c| *c.borrow_mut() = Some(Vec::new()));
    let result = f();
    let panics = CAUGHT.with(|c| c.borrow_mut().take()).unwrap_or_default();
    (result, panics)
}

fn failure_dir() -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR").map_or_else(std::env::temp_dir, PathBuf::from).join("fuzz-failures")
}

/// Runs `inputs` inputs of `generate` through `decode`, then checks for panics and memory.
/// `decode` says whether the decoder accepted the input (a count of how deep inputs get).
pub fn run(
    target: &str,
    inputs: u64,
    bounds: Bounds,
    mut generate: impl FnMut(&mut Rng) -> Vec<u8>,
    mut decode: impl FnMut(&[u8]) -> bool,
) -> Report {
    install_quiet_panic_hook();
    let seed = base_seed();
    let started = Instant::now();
    let mut report = Report {
        target: target.to_string(),
        inputs,
        elapsed: Duration::ZERO,
        accepted: 0,
        panics: 0,
        caught_inside: 0,
        first_caught_inside: None,
        max_input_bytes: 0,
        slowest: (Duration::ZERO, 0),
        peak_rss: 0,
    };
    let mut first_failure: Option<String> = None;
    let (shard_index, shards) = shard();
    let indices = match only_input() {
        Some(i) => i..i + 1,
        None => 0..inputs,
    };
    let mut ran = 0;
    for i in indices.filter(|i| only_input().is_some() || i % shards == shard_index) {
        ran += 1;
        let mut rng = Rng::new(seed ^ i.wrapping_mul(0xa076_1d64_78bd_642f));
        let input = generate(&mut rng);
        let before = LIVE.with(Cell::get);
        PEAK.with(|peak| peak.set(before));
        let t = Instant::now();
        let (outcome, panics) = with_panics_recorded(|| catch_unwind(AssertUnwindSafe(|| decode(&input))));
        let took = t.elapsed();
        let used = PEAK.with(Cell::get).saturating_sub(before);
        report.max_input_bytes = report.max_input_bytes.max(used);
        if took > report.slowest.0 {
            report.slowest = (took, i);
        }
        report.accepted += u64::from(outcome.as_ref().is_ok_and(|&ok| ok));
        // A panic the decoder caught itself (and turned into an error) is counted apart.
        if outcome.is_ok() && !panics.is_empty() {
            report.caught_inside += 1;
            report.first_caught_inside.get_or_insert_with(|| format!("#{i}: {}", panics.join(" / ")));
        }
        let oversized = used > bounds.per_input_bytes;
        if only_input().is_some() {
            let path = failure_dir().join(format!("{target}-{seed}-{i}.bin"));
            let _ = std::fs::create_dir_all(failure_dir()).and_then(|()| std::fs::write(&path, &input));
            println!(
                "{target} #{i}: {} bytes, {took:?}, {used} bytes allocated, saved to {}",
                input.len(),
                path.display()
            );
        }
        if outcome.is_err() || oversized {
            report.panics += u64::from(outcome.is_err());
            if first_failure.is_none() {
                let dir = failure_dir();
                let path = dir.join(format!("{target}-{seed}-{i}.bin"));
                let saved = std::fs::create_dir_all(&dir).and_then(|()| std::fs::write(&path, &input));
                let what = if outcome.is_err() {
                    format!("panicked: {}", panics.join(" / "))
                } else {
                    format!("allocated {used} bytes at once, over the bound of {}", bounds.per_input_bytes)
                };
                first_failure = Some(format!(
                    "{target}: input #{i} (PLANLOC_FUZZ_SEED={seed}, {} bytes, saved to {} {}) {what}",
                    input.len(),
                    path.display(),
                    if saved.is_ok() { "ok" } else { "FAILED" },
                ));
            }
        }
    }
    report.inputs = ran;
    report.elapsed = started.elapsed();
    report.peak_rss = peak_rss_bytes();
    println!("{report}");
    if let Some(failure) = first_failure {
        panic!("{report}\nfirst failure: {failure}");
    }
    assert!(
        report.peak_rss <= bounds.peak_rss_bytes,
        "{report}: peak RSS over the bound of {} MiB",
        bounds.peak_rss_bytes >> 20
    );
    report
}

/// `run` with the inputs of `mutator`.
#[allow(dead_code, reason = "a target with its own generator calls `run`")]
pub fn fuzz(target: &str, inputs: u64, mutator: &Mutator, decode: impl FnMut(&[u8]) -> bool) -> Report {
    run(target, inputs, DEFAULT_BOUNDS, |rng| mutator.input(rng), decode)
}
