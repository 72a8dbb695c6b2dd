//! Fuzzing weight files: `read_manifest` (magic, header length, JSON manifest, architecture,
//! record length and hash) and `from_bytes` (all of that, then the network is built and the
//! burn record loaded into it). See `fuzz/harness.rs` for the mutations.
//!
//! A real weight file (`to_bytes` of a 64 x 96 network) holds a 7 MB record, and every input
//! whose header parses is hashed whole, so:
//! - `read_manifest` is fuzzed on that file's header in front of the record's first 4 KiB (the
//!   header's length and hash rewritten to match): every check it makes, 10^6 inputs.
//! - `from_bytes` is fuzzed on the whole file, mutating the header (and, in a quarter of the
//!   inputs, the record with the header's hash rewritten so the record decoder sees it). Each
//!   such input hashes 7 MB and may build a network: about 110 a second on one core, so the
//!   long run of 10^6 is its own test, meant to run as shards side by side.
//!
//! `PLANLOC_FUZZ_INPUTS=1000000 cargo test --release -p planloc-model --test fuzz_weights weights_long -- --ignored`
//!
//! `PLANLOC_FUZZ_SHARD=0/2 cargo test --release -p planloc-model --test fuzz_weights weights_full_long -- --ignored`
//! (and `1/2` beside it)

#[path = "../../fuzz/harness.rs"]
mod harness;

use harness::{Bounds, DEFAULT_BOUNDS, Mutator, Rng, long_run_inputs, run};
use planloc_model::{FastScnnConfig, WeightsManifest, cpu_device, from_bytes, read_manifest, to_bytes};
use sha2::{Digest, Sha256};

const CI_MANIFEST_INPUTS: u64 = 10_000;
const CI_FULL_INPUTS: u64 = 20;
/// Record bytes kept after the header in the `read_manifest` seeds.
const RECORD_PREFIX: usize = 4096;

/// The bytes of a real weight file, split into its header (magic, length, JSON) and record.
fn weight_file() -> (WeightsManifest, Vec<u8>) {
    let model = FastScnnConfig::new().with_seed(11).with_input_height(64).with_input_width(96).init(&cpu_device());
    let bytes = to_bytes(&model).unwrap();
    let manifest = read_manifest(&bytes).unwrap();
    let header_len = u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize;
    (manifest, bytes[12 + header_len..].to_vec())
}

/// A weight file of `manifest` and `record`, the manifest's record length and hash made to match.
fn assemble(manifest: &WeightsManifest, record: &[u8]) -> Vec<u8> {
    let mut manifest = manifest.clone();
    manifest.record_bytes = record.len() as u64;
    manifest.record_sha256 = hex::encode(Sha256::digest(record));
    let json = serde_json::to_vec(&manifest).unwrap();
    let mut out = b"PLNWGHT1".to_vec();
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(&json);
    out.extend_from_slice(record);
    out
}

/// JSON syntax and the manifest's keys.
const TOKENS: [&[u8]; 14] = [
    b"{",
    b"}",
    b"[",
    b"]",
    b",",
    b":",
    b"\"",
    b"null",
    b"\"architecture\":",
    b"\"config\":",
    b"\"record_bytes\":",
    b"\"num_classes\":",
    b"\"max_groups\":",
    b"\\u0000",
];

/// Header bytes (magic, length, JSON) mutated; in half of them the length is set to the JSON's
/// again, so that insertions and deletions reach the JSON parser and the checks after it.
fn mutated_header(mutator: &Mutator, rng: &mut Rng) -> Vec<u8> {
    let mut header = mutator.input(rng);
    if header.len() >= 12 && rng.chance(2) {
        let json_len = (header.len() - 12) as u32;
        header[8..12].copy_from_slice(&json_len.to_le_bytes());
    }
    header
}

fn fuzz_manifest(inputs: u64) {
    let (manifest, record) = weight_file();
    let record = &record[..RECORD_PREFIX];
    let file = assemble(&manifest, record);
    read_manifest(&file).unwrap();
    let header = vec![file[..file.len() - record.len()].to_vec()];
    let header_mutator = Mutator::new(&header, &TOKENS);
    let files = vec![file];
    let file_mutator = Mutator::new(&files, &TOKENS);
    let generate = |rng: &mut Rng| {
        if rng.chance(8) {
            // Anywhere in the file: the record's length and hash checks.
            file_mutator.input(rng)
        } else {
            let mut bytes = mutated_header(&header_mutator, rng);
            bytes.extend_from_slice(record);
            bytes
        }
    };
    run("weights-manifest", inputs, DEFAULT_BOUNDS, generate, |bytes| read_manifest(bytes).is_ok());
}

fn fuzz_full(inputs: u64) {
    let (manifest, record) = weight_file();
    let file = assemble(&manifest, &record);
    from_bytes(&file, &cpu_device()).unwrap();
    let header_len = file.len() - record.len();
    let header = vec![file[..header_len].to_vec()];
    let header_mutator = Mutator::new(&header, &TOKENS);
    let generate = |rng: &mut Rng| {
        if rng.chance(4) {
            // The record mutated, its hash rewritten: the burn record decoder gets the bytes.
            let mut changed = record.clone();
            for _ in 0..1 + rng.below(4) {
                let at = rng.below(changed.len());
                changed[at] = rng.next_u64() as u8;
            }
            if rng.chance(4) {
                changed.truncate(rng.below(changed.len()));
            }
            assemble(&manifest, &changed)
        } else {
            // The header mutated in front of the real record.
            let mut bytes = mutated_header(&header_mutator, rng);
            bytes.extend_from_slice(&record);
            bytes
        }
    };
    // A network of the header's config is allocated for real: the most a valid header can ask
    // for (an input of 4096 x 4096, 64-fold expansion) is refused by the config check, but a
    // real one is tens of MiB.
    let bounds = Bounds { per_input_bytes: 512 << 20, ..DEFAULT_BOUNDS };
    run("weights-full", inputs, bounds, generate, |bytes| from_bytes(bytes, &cpu_device()).is_ok());
}

#[test]
fn weights_ci_slice() {
    fuzz_manifest(CI_MANIFEST_INPUTS);
    fuzz_full(CI_FULL_INPUTS);
}

#[test]
#[ignore = "10^6 manifests: run by hand, see the module doc"]
fn weights_long() {
    fuzz_manifest(long_run_inputs());
}

#[test]
#[ignore = "10^6 full loads, hours on one core: run by hand in shards, see the module doc"]
fn weights_full_long() {
    fuzz_full(long_run_inputs());
}
