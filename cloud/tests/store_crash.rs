//! A cloud process killed with SIGKILL in the middle of appending keeps every frame whose append
//! had returned (i.e. every frame it could have acked), stores none twice, and takes appends
//! again after the restart.
//!
//! The test binary runs itself as the child: with `PLANLOC_STORE_CRASH_DIR` set, the `child`
//! test appends frames in a loop (continuing after what the store already holds) and prints
//! `stored <seq>` after each append returns; the parent kills it at a random moment.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use planloc_cloud::{Appended, DatasetStore, FrameKey};
use planloc_protocol::{FloorplanId, Pose, PseudolabelFrame, WIRE_SCHEMA};

const DIR_VAR: &str = "PLANLOC_STORE_CRASH_DIR";
const ROBOT: &str = "rover-1";

fn floorplan() -> FloorplanId {
    FloorplanId::from_mesh_bytes(b"crash-test building")
}

/// A frame big enough (about 4 MiB) that a kill sometimes lands inside its write.
fn frame(seq: u64) -> PseudolabelFrame {
    PseudolabelFrame {
        schema: WIRE_SCHEMA,
        robot: ROBOT.into(),
        incarnation: 1,
        seq,
        floorplan: floorplan(),
        stamp_ns: seq * 200_000_000,
        camera: "cam0".into(),
        map_from_camera: Pose::IDENTITY,
        model_version: None,
        rgb_png: (0..4_000_000u64).map(|i| (i.wrapping_mul(2654435761) >> 7) as u8 ^ seq as u8).collect(),
        label_png: vec![seq as u8; 1000],
        fov_mask_png: Vec::new(),
    }
}

/// The child: append until killed.
#[test]
fn child() {
    let Ok(dir) = std::env::var(DIR_VAR) else {
        return; // not the child: nothing to do
    };
    let mut store = DatasetStore::open(dir, 1 << 40).expect("open the store");
    let mut seq = store.highest_contiguous_seq(ROBOT, 1);
    loop {
        seq += 1;
        assert!(matches!(store.append(&frame(seq)).expect("append"), Appended::Stored { .. }));
        println!("stored {seq}");
    }
}

/// Runs the child until it has reported `at_least` more frames, then kills it (SIGKILL) a few
/// hundred microseconds later; returns the highest seq it reported.
fn run_and_kill(dir: &std::path::Path, at_least: u64, delay: Duration) -> u64 {
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "child", "--nocapture", "--test-threads=1"])
        .env(DIR_VAR, dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn the child");
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let (mut reported, mut count) = (0, 0);
    let deadline = Instant::now() + Duration::from_secs(120);
    while count < at_least {
        let line = lines.next().expect("the child ended early").unwrap();
        if let Some(seq) = line.strip_prefix("stored ") {
            reported = seq.parse().unwrap();
            count += 1;
        }
        assert!(Instant::now() < deadline, "the child is too slow");
    }
    std::thread::sleep(delay);
    child.kill().expect("SIGKILL the child"); // Child::kill is SIGKILL on Unix
    child.wait().unwrap();
    // Lines printed between the last read and the kill are frames whose append returned.
    for line in lines.map_while(Result::ok) {
        if let Some(seq) = line.strip_prefix("stored ") {
            reported = seq.parse().unwrap();
        }
    }
    reported
}

#[test]
fn a_store_killed_mid_append_keeps_every_completed_frame_once() {
    if std::env::var(DIR_VAR).is_ok() {
        return; // in the child
    }
    let dir = tempfile::tempdir().unwrap();
    let mut torn_tails = 0;
    let rounds = 8u64;
    for round in 0..rounds {
        let reported = run_and_kill(dir.path(), 2 + round % 3, Duration::from_micros(400 * round));
        let store = DatasetStore::open(dir.path(), 1 << 40).unwrap();
        torn_tails += u64::from(store.open_report().truncated_bytes > 0);
        let seqs: Vec<u64> = store.frames(&floorplan()).iter().map(|f| f.key.seq).collect();
        let stored = store.highest_contiguous_seq(ROBOT, 1);
        // Every reported frame is there, and at most the one being written when killed beyond.
        assert!(stored >= reported && stored <= reported + 1, "round {round}: reported {reported}, stored {stored}");
        assert_eq!(seqs, (1..=stored).collect::<Vec<_>>(), "round {round}: each frame once, in order");
        for seq in [1, reported, stored] {
            assert_eq!(store.read(&FrameKey::new(ROBOT, 1, seq)).unwrap().unwrap(), frame(seq), "round {round}");
        }
        assert_eq!(store.open_report().corrupt_regions, 0);
    }
    println!("{torn_tails} of {rounds} kills left a torn tail that was cut");
}
