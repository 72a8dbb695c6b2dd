//! Fuzzing the TOML config loader: robot (`EdgeConfig`) and cloud (`CloudConfig`) files, parsed,
//! resolved and validated as `planloc edge` and `planloc cloud` load them. Seeded with the
//! files in `ops/config/`, and the same with TLS and access rules switched on. See
//! `fuzz/harness.rs` for the mutations. CI runs a slice of each; the `#[ignore]`d test runs 10^6
//! inputs each:
//!
//! `PLANLOC_FUZZ_INPUTS=1000000 cargo test --release -p planloc-config --test fuzz -- --ignored --test-threads 1`

#[path = "../../fuzz/harness.rs"]
mod harness;

use std::path::Path;

use harness::{Mutator, fuzz, long_run_inputs};
use planloc_config::{CloudConfig, EdgeConfig, ResolvePaths, Validate, parse};
use serde::de::DeserializeOwned;

const CI_INPUTS: u64 = 5000;

fn example(name: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../ops/config").join(name);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The example file with its commented-out TLS and access-control lines switched on.
fn with_tls(text: &str) -> String {
    text.lines()
        .map(|line| {
            let uncommented = line.strip_prefix("# ").unwrap_or(line);
            let tls = ["access_control", "[fleet.zenoh.tls]", "root_ca_certificate", "certificate", "private_key"];
            if tls.iter().any(|key| uncommented.starts_with(key)) { uncommented } else { line }
        })
        .map(|line| line.replace("\"tcp/", "\"tls/"))
        .collect::<Vec<_>>()
        .join("\n")
}

/// TOML syntax and the config's own words.
const TOKENS: [&[u8]; 20] = [
    b"[",
    b"]",
    b"[[",
    b"=",
    b"\"",
    b"'''",
    b"{ }",
    b"[fleet]\n",
    b"[fleet.zenoh.tls]\n",
    b"[robot]\n",
    b"[icp]\n",
    b"mutual = false\n",
    b"listen = [\"tls/[::1]:7447#iface=lo\"]\n",
    b"mode = \"client\"\n",
    b"dof = \"three\"\n",
    b"true",
    b"1979-05-27T07:32:00Z",
    b"0x7fffffffffffffff",
    b"-inf",
    b"1e400",
];

fn fuzz_config<T: DeserializeOwned + Validate + ResolvePaths>(name: &str, files: &[&str], inputs: u64) {
    // The folder paths resolve against, with the certificates and rules the TLS seeds name.
    let base = tempfile::tempdir().unwrap();
    std::fs::create_dir(base.path().join("certs")).unwrap();
    for file in ["ca.pem", "cloud.pem", "cloud.key", "robot-1.pem", "robot-1.key", "robot-2.pem", "robot-2.key"] {
        std::fs::write(base.path().join("certs").join(file), "not read at load").unwrap();
    }
    for file in ["acl-cloud.json5", "acl-robot.json5"] {
        std::fs::write(base.path().join(file), example(file)).unwrap();
    }
    let load = |text: &str| parse::<T>(text, Path::new("fuzz.toml"), base.path());
    let mut seeds = Vec::new();
    for file in files {
        let text = example(file);
        seeds.push(text.clone().into_bytes());
        seeds.push(with_tls(&text).into_bytes());
    }
    for seed in &seeds {
        if let Err(e) = load(std::str::from_utf8(seed).unwrap()) {
            panic!("the seed must load: {e}\n{}", String::from_utf8_lossy(seed));
        }
    }
    let mutator = Mutator::new(&seeds, &TOKENS);
    // The loader reads text: bytes that are not UTF-8 are made so, as a lossy reader would.
    fuzz(&format!("toml-{name}"), inputs, &mutator, |bytes| load(&String::from_utf8_lossy(bytes)).is_ok());
}

fn fuzz_configs(inputs: u64) {
    fuzz_config::<EdgeConfig>("robot", &["robot-1.toml", "robot-2.toml"], inputs);
    fuzz_config::<CloudConfig>("cloud", &["cloud.toml"], inputs);
}

#[test]
fn configs_ci_slice() {
    fuzz_configs(CI_INPUTS);
}

#[test]
#[ignore = "10^6 inputs a config type: run by hand, see the module doc"]
fn configs_long() {
    fuzz_configs(long_run_inputs());
}
