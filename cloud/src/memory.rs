//! Memory buffers: for each past task a uniform random subset of its frames (the paper's
//! "RandomChoice(10 % out of previous_scene)"), drawn reproducibly while frames stream in.
//!
//! [`MemoryBuffer`] is reservoir sampling with random sort keys: every frame gets a priority
//! from a seeded ChaCha8 generator keyed by the frame's identity, and the buffer is the
//! `round(fraction * seen)` frames of lowest priority. That is a uniform random subset of exactly
//! that size at every moment, whatever order the frames arrive in (robots interleave their frames
//! differently on every run), and the same seed and frames give the same buffer after a restart.
//! The buffer keeps one key and one priority per frame it has seen (tens of bytes; the frames
//! themselves stay in the store), because a growing subset can take in a frame it passed over
//! earlier.
//!
//! [`is_holdout`] splits frames into training and hold-out the same way, frame by frame.

use std::collections::BTreeSet;

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sha2::{Digest, Sha256};

use crate::store::FrameKey;

/// What a buffer can hold: a key with a stable byte form (for its priority) and an order.
pub trait BufferKey: Ord + Clone {
    /// Bytes that identify the key, the same on every platform and build.
    fn identity(&self, out: &mut Vec<u8>);
}

impl BufferKey for FrameKey {
    fn identity(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&(self.robot.len() as u64).to_le_bytes());
        out.extend_from_slice(self.robot.as_bytes());
        // Keys of before incarnations keep their bytes (and so their priorities).
        if self.incarnation != 0 {
            out.extend_from_slice(&self.incarnation.to_le_bytes());
        }
        out.extend_from_slice(&self.seq.to_le_bytes());
    }
}

/// Tasks are keyed by name (a floorplan ID or `source`).
impl BufferKey for String {
    fn identity(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&(self.len() as u64).to_le_bytes());
        out.extend_from_slice(self.as_bytes());
    }
}

/// Frames of a set that is not in the store (the source set) are keyed by their index.
impl BufferKey for usize {
    fn identity(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&(*self as u64).to_le_bytes());
    }
}

/// A uniform 64-bit draw for `key`, from ChaCha8 seeded by (`seed`, `purpose`, key identity).
pub fn priority<K: BufferKey>(seed: u64, purpose: &str, key: &K) -> u64 {
    let mut bytes = Vec::with_capacity(64);
    bytes.extend_from_slice(b"planloc-memory\0");
    bytes.extend_from_slice(&seed.to_le_bytes());
    bytes.extend_from_slice(purpose.as_bytes());
    bytes.push(0);
    key.identity(&mut bytes);
    let digest: [u8; 32] = Sha256::digest(&bytes).into();
    ChaCha8Rng::from_seed(digest).next_u64()
}

/// How many frames a fraction of `seen` is: `round(fraction * seen)`, at least one when the
/// fraction is positive and a frame was seen.
pub fn buffer_size(fraction: f64, seen: usize) -> usize {
    if seen == 0 || fraction <= 0.0 {
        return 0;
    }
    ((fraction.min(1.0) * seen as f64).round() as usize).clamp(1, seen)
}

/// A uniform random subset of `fraction` of the frames offered so far. See the module docs.
#[derive(Debug, Clone)]
pub struct MemoryBuffer<K: BufferKey> {
    fraction: f64,
    seed: u64,
    /// Every key offered, by (priority, key).
    seen: BTreeSet<(u64, K)>,
}

impl<K: BufferKey> MemoryBuffer<K> {
    const PURPOSE: &'static str = "memory-buffer";

    /// An empty buffer keeping `fraction` (0 to 1) of its frames, drawn from `seed`.
    pub fn new(fraction: f64, seed: u64) -> Self {
        MemoryBuffer { fraction: fraction.clamp(0.0, 1.0), seed, seen: BTreeSet::new() }
    }

    /// The buffer of a finished set of frames.
    pub fn from_keys(keys: impl IntoIterator<Item = K>, fraction: f64, seed: u64) -> Self {
        let mut buffer = Self::new(fraction, seed);
        for key in keys {
            buffer.offer(key);
        }
        buffer
    }

    /// Takes one more frame into the draw; offering a key twice changes nothing.
    pub fn offer(&mut self, key: K) {
        let p = priority(self.seed, Self::PURPOSE, &key);
        self.seen.insert((p, key));
    }

    /// Frames offered.
    pub fn seen(&self) -> usize {
        self.seen.len()
    }

    /// Frames in the buffer now: [`buffer_size`] of those seen.
    pub fn len(&self) -> usize {
        buffer_size(self.fraction, self.seen.len())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn fraction(&self) -> f64 {
        self.fraction
    }

    /// The frames in the buffer, lowest priority first.
    pub fn members(&self) -> impl Iterator<Item = &K> {
        self.seen.iter().take(self.len()).map(|(_, k)| k)
    }

    /// Whether `key` is in the buffer now.
    pub fn contains(&self, key: &K) -> bool {
        let p = priority(self.seed, Self::PURPOSE, key);
        self.seen.iter().take(self.len()).any(|(q, k)| *q == p && k == key)
    }
}

/// Whether a frame belongs to its task's hold-out (a share `fraction` of the frames, decided per
/// frame from `seed` and its key, so the split does not change as frames stream in).
pub fn is_holdout<K: BufferKey>(key: &K, fraction: f64, seed: u64) -> bool {
    let threshold = (fraction.clamp(0.0, 1.0) * u64::MAX as f64) as u64;
    fraction > 0.0 && priority(seed, "holdout", key) < threshold
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keys(n: u64) -> Vec<FrameKey> {
        (1..=n).map(|seq| FrameKey::new(if seq % 3 == 0 { "r2" } else { "r1" }, 1, seq)).collect()
    }

    #[test]
    fn the_buffer_holds_the_configured_fraction_at_every_size() {
        let mut buffer = MemoryBuffer::new(0.1, 7);
        for (i, key) in keys(1000).into_iter().enumerate() {
            buffer.offer(key);
            let seen = i + 1;
            assert_eq!(buffer.len(), ((seen as f64 * 0.1).round() as usize).max(1));
            assert_eq!(buffer.members().count(), buffer.len());
        }
        assert_eq!(buffer.len(), 100);
        assert_eq!(MemoryBuffer::<usize>::from_keys(0..10, 0.0, 1).len(), 0);
        assert_eq!(MemoryBuffer::<usize>::from_keys(0..10, 1.0, 1).len(), 10);
    }

    #[test]
    fn the_same_seed_gives_the_same_buffer_in_any_arrival_order_and_another_seed_another() {
        let forward = MemoryBuffer::from_keys(keys(500), 0.1, 42);
        let mut shuffled = keys(500);
        shuffled.reverse();
        shuffled.swap(3, 100);
        let backward = MemoryBuffer::from_keys(shuffled, 0.1, 42);
        let a: BTreeSet<_> = forward.members().cloned().collect();
        let b: BTreeSet<_> = backward.members().cloned().collect();
        assert_eq!(a, b);
        let other: BTreeSet<_> = MemoryBuffer::from_keys(keys(500), 0.1, 43).members().cloned().collect();
        assert_ne!(a, other);
        assert!(a.iter().all(|k| forward.contains(k)));
    }

    #[test]
    fn every_frame_is_equally_likely_to_be_kept() {
        // 20 frames, 5 kept, 4000 seeds: each frame is kept ~1000 times. Chi-square with 19
        // degrees of freedom stays below 43.8 with probability 0.999 for a uniform draw.
        let (n, trials) = (20usize, 4000u64);
        let mut counts = vec![0u64; n];
        for seed in 0..trials {
            for &k in MemoryBuffer::from_keys(0..n, 0.25, seed).members() {
                counts[k] += 1;
            }
        }
        let expected = trials as f64 * 0.25;
        let chi2: f64 = counts.iter().map(|&c| (c as f64 - expected).powi(2) / expected).sum();
        assert!(chi2 < 43.8, "chi-square {chi2:.1} for counts {counts:?}");
    }

    #[test]
    fn a_growing_buffer_stays_uniform_over_the_stream() {
        // The buffer after the whole stream must not favour early or late frames.
        let (n, trials) = (40usize, 2000u64);
        let (mut early, mut late) = (0u64, 0u64);
        for seed in 0..trials {
            let mut buffer = MemoryBuffer::new(0.1, seed);
            for k in 0..n {
                buffer.offer(k);
            }
            for &k in buffer.members() {
                if k < n / 2 { early += 1 } else { late += 1 }
            }
        }
        let share = early as f64 / (early + late) as f64;
        assert!((share - 0.5).abs() < 0.03, "early frames are {share:.3} of the buffers");
    }

    #[test]
    fn the_holdout_takes_about_its_fraction_and_is_stable() {
        let all = keys(5000);
        let held = all.iter().filter(|k| is_holdout(*k, 0.1, 3)).count();
        assert!((400..600).contains(&held), "{held} of 5000 held out");
        assert!(all.iter().all(|k| is_holdout(k, 0.1, 3) == is_holdout(k, 0.1, 3)));
        assert!(!all.iter().any(|k| is_holdout(k, 0.0, 3)));
    }
}
