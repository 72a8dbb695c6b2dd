//! Integration tests across planloc nodes, processes and foreign peers (Python), in `tests/`.
//!
//! This library holds the small helpers they share.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The Python scripts that play foreign peers (cbor2, rosbags, eclipse-zenoh).
pub fn python_script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("python").join(name)
}

/// Runs `python3 SCRIPT ARGS...` and returns its stdout; panics with its stderr and a hint on
/// failure (the packages come from `ops/test.sh`, which the README's test command runs).
pub fn run_python(script: &str, args: &[&str]) -> String {
    let output = Command::new("python3")
        .arg(python_script(script))
        .args(args)
        .output()
        .expect("python3 must be installed to run the cross-language tests");
    assert!(
        output.status.success(),
        "python3 {script} failed ({}):\n{}\n(install the test packages with ops/test.sh)",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8(output.stdout).expect("python printed UTF-8")
}
