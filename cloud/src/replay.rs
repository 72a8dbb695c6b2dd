//! Which frames go into each training batch: the replay half of the strategies.
//!
//! | strategy | batches |
//! |---|---|
//! | `finetune`, distillation, `ewc` | current task only |
//! | `replay` | current frames and the past tasks' memory buffers shuffled together, so batches mix them in proportion to their sizes (the paper's "ShuffleTogether") |
//! | `replay-ratio` | `r : 1` current : past (4:1 at batch 10 is 8 + 2 in every batch): `round(n / r)` past frames per epoch of `n` current ones, spread evenly over its batches, drawn from the full past sets without replacement and reshuffled when used up |
//!
//! An epoch is one pass over the current task's training frames.

use planloc_config::{ContinualConfig, Strategy};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::memory::MemoryBuffer;
use crate::samples::TaskSamples;

/// Where one frame of a batch comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Pick {
    /// The current task's training frame `0..current`.
    Current(usize),
    /// Frame `index` of past task `task` (the order of the memory given).
    Past { task: usize, index: usize },
}

/// How batches are filled.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Composition {
    CurrentOnly,
    /// Current and past frames shuffled together.
    Together,
    /// Current frames per past frame in a batch.
    Ratio(f64),
}

impl Composition {
    pub fn for_strategy(config: &ContinualConfig) -> Self {
        match config.strategy {
            Strategy::Replay => Composition::Together,
            Strategy::ReplayRatio => Composition::Ratio(config.replay_ratio),
            Strategy::Finetune | Strategy::OutputDistillation | Strategy::FeatureDistillation | Strategy::Ewc => {
                Composition::CurrentOnly
            }
        }
    }

    /// Whether the past tasks' frames are trained on.
    pub fn replays(&self) -> bool {
        !matches!(self, Composition::CurrentOnly)
    }
}

/// Plans the batches of each epoch, seeded: the same seed and sizes give the same batches.
#[derive(Debug, Clone)]
pub struct BatchComposer {
    composition: Composition,
    batch_size: usize,
    current: usize,
    past: Vec<(usize, usize)>,
    rng: ChaCha8Rng,
    /// Replay-ratio: the shuffled past frames and how many of them are used.
    past_queue: Vec<(usize, usize)>,
    past_cursor: usize,
}

impl BatchComposer {
    /// `current`: training frames of the current task; `past_sizes`: frames of each past task
    /// in the memory (ignored for [`Composition::CurrentOnly`]).
    pub fn new(composition: Composition, current: usize, past_sizes: &[usize], batch_size: usize, seed: u64) -> Self {
        let past = if composition.replays() {
            past_sizes.iter().enumerate().flat_map(|(task, &n)| (0..n).map(move |index| (task, index))).collect()
        } else {
            Vec::new()
        };
        BatchComposer {
            composition,
            batch_size: batch_size.max(1),
            current,
            past,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x0BA7_C4E5),
            past_queue: Vec::new(),
            past_cursor: 0,
        }
    }

    /// The next epoch's batches.
    pub fn epoch(&mut self) -> Vec<Vec<Pick>> {
        let mut current: Vec<Pick> = (0..self.current).map(Pick::Current).collect();
        current.shuffle(&mut self.rng);
        match self.composition {
            _ if self.past.is_empty() => current.chunks(self.batch_size).map(<[Pick]>::to_vec).collect(),
            Composition::CurrentOnly => current.chunks(self.batch_size).map(<[Pick]>::to_vec).collect(),
            Composition::Together => {
                let mut all = current;
                all.extend(self.past.iter().map(|&(task, index)| Pick::Past { task, index }));
                all.shuffle(&mut self.rng);
                all.chunks(self.batch_size).map(<[Pick]>::to_vec).collect()
            }
            Composition::Ratio(ratio) => self.ratio_epoch(current, ratio),
        }
    }

    /// `round(n / r)` past frames for the epoch's `n` current ones, spread evenly over the
    /// batches, every batch full but the last and holding at least one current frame.
    fn ratio_epoch(&mut self, current: Vec<Pick>, ratio: f64) -> Vec<Vec<Pick>> {
        let b = self.batch_size;
        let n = current.len();
        let past_total = (n as f64 / ratio).round() as usize;
        let slots = n + past_total;
        let count = slots.div_ceil(b);
        let mut batches = Vec::with_capacity(count);
        let (mut used_current, mut used_past) = (0, 0);
        for k in 0..count {
            let size = b.min(slots - k * b);
            let past_target = ((k + 1) as f64 * past_total as f64 / count as f64).round() as usize;
            let mut n_past = past_target.saturating_sub(used_past).min(size.saturating_sub(1));
            let n_current = (size - n_past).min(n - used_current);
            n_past = size - n_current;
            let mut batch: Vec<Pick> = current[used_current..used_current + n_current].to_vec();
            used_current += n_current;
            used_past += n_past;
            for _ in 0..n_past {
                batch.push(self.next_past());
            }
            batches.push(batch);
        }
        batches
    }

    fn next_past(&mut self) -> Pick {
        if self.past_cursor >= self.past_queue.len() {
            self.past_queue = self.past.clone();
            self.past_queue.shuffle(&mut self.rng);
            self.past_cursor = 0;
        }
        let (task, index) = self.past_queue[self.past_cursor];
        self.past_cursor += 1;
        Pick::Past { task, index }
    }
}

/// The memory a strategy trains with, from the past tasks' full sets (source set included):
/// `replay` keeps each task's memory buffer ([`MemoryBuffer`], `replay_fraction` of its frames,
/// drawn from `seed` and the task's name), `replay-ratio` and `ewc` keep the full sets (EWC
/// estimates its Fisher information from them), the others need none.
///
/// For tasks in the [`crate::DatasetStore`], draw the buffer over frame keys first and decode
/// only its members; this is for sets already in memory.
pub fn memory_for_strategy(config: &ContinualConfig, past: Vec<TaskSamples>, seed: u64) -> Vec<TaskSamples> {
    match config.strategy {
        Strategy::Replay => past
            .into_iter()
            .map(|task| {
                let task_seed = crate::memory::priority(seed, "task", &task.name);
                let buffer = MemoryBuffer::from_keys(0..task.samples.len(), config.replay_fraction, task_seed);
                let mut keep: Vec<usize> = buffer.members().copied().collect();
                keep.sort_unstable();
                let samples = keep.into_iter().map(|i| task.samples[i].clone()).collect();
                TaskSamples { name: task.name, samples }
            })
            .collect(),
        Strategy::ReplayRatio | Strategy::Ewc => past,
        Strategy::Finetune | Strategy::OutputDistillation | Strategy::FeatureDistillation => Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn count(batch: &[Pick]) -> (usize, usize) {
        let past = batch.iter().filter(|p| matches!(p, Pick::Past { .. })).count();
        (batch.len() - past, past)
    }

    #[test]
    fn replay_by_ratio_four_to_one_puts_eight_current_and_two_past_frames_in_every_batch() {
        let mut composer = BatchComposer::new(Composition::Ratio(4.0), 40, &[7, 5], 10, 1);
        for _ in 0..3 {
            let epoch = composer.epoch();
            assert_eq!(epoch.len(), 5);
            assert!(epoch.iter().all(|b| count(b) == (8, 2)), "{epoch:?}");
            let mut current: Vec<usize> =
                epoch.iter().flatten().filter_map(|p| if let Pick::Current(i) = p { Some(*i) } else { None }).collect();
            current.sort_unstable();
            assert_eq!(current, (0..40).collect::<Vec<_>>(), "each current frame once per epoch");
        }
    }

    #[test]
    fn replay_by_ratio_three_to_one_averages_the_ratio_and_cycles_through_all_past_frames() {
        let mut composer = BatchComposer::new(Composition::Ratio(3.0), 300, &[10, 20], 10, 2);
        let epoch = composer.epoch();
        let (current, past) = epoch.iter().map(|b| count(b)).fold((0, 0), |a, c| (a.0 + c.0, a.1 + c.1));
        assert_eq!(current, 300);
        assert!((past as f64 - 100.0).abs() <= 1.0, "{past} past frames for 300 current");
        // Without replacement: the first 30 past picks are the 30 past frames, each once.
        let mut first: Vec<Pick> =
            epoch.iter().flatten().filter(|p| matches!(p, Pick::Past { .. })).take(30).copied().collect();
        first.sort_unstable();
        first.dedup();
        assert_eq!(first.len(), 30);
    }

    #[test]
    fn replay_by_fraction_trains_on_every_current_and_buffered_frame_once_per_epoch() {
        let mut composer = BatchComposer::new(Composition::Together, 45, &[3, 2], 10, 3);
        let epoch = composer.epoch();
        assert_eq!(epoch.iter().map(Vec::len).sum::<usize>(), 50);
        let mut all: Vec<Pick> = epoch.concat();
        all.sort_unstable();
        all.dedup();
        assert_eq!(all.len(), 50);
        // Shuffled together: the past frames do not all sit in one batch.
        let batches_with_past = epoch.iter().filter(|b| count(b).1 > 0).count();
        assert!(batches_with_past >= 2, "{epoch:?}");
    }

    #[test]
    fn finetuning_and_regularisers_train_on_the_current_task_only() {
        let mut composer = BatchComposer::new(Composition::CurrentOnly, 25, &[10], 10, 4);
        let epoch = composer.epoch();
        assert_eq!(epoch.iter().map(Vec::len).collect::<Vec<_>>(), vec![10, 10, 5]);
        assert!(epoch.iter().all(|b| count(b).1 == 0));
    }

    #[test]
    fn the_same_seed_plans_the_same_batches() {
        let plan = |seed| BatchComposer::new(Composition::Ratio(4.0), 30, &[9], 10, seed).epoch();
        assert_eq!(plan(5), plan(5));
        assert_ne!(plan(5), plan(6));
    }

    #[test]
    fn the_replay_memory_is_the_configured_fraction_of_each_past_task() {
        let past = vec![
            TaskSamples::new("source", crate::testutil::samples(40, 0, 32)),
            TaskSamples::new("a", crate::testutil::samples(20, 100, 32)),
        ];
        let config = ContinualConfig { replay_fraction: 0.1, ..ContinualConfig::default() };
        let memory = memory_for_strategy(&config, past.clone(), 9);
        assert_eq!(memory.iter().map(|t| t.samples.len()).collect::<Vec<_>>(), vec![4, 2]);
        assert!(memory[0].samples.iter().all(|s| past[0].samples.contains(s)));
        assert_eq!(memory, memory_for_strategy(&config, past.clone(), 9));
        let ratio = ContinualConfig { strategy: Strategy::ReplayRatio, ..config.clone() };
        assert_eq!(memory_for_strategy(&ratio, past.clone(), 9), past);
        let finetune = ContinualConfig { strategy: Strategy::Finetune, ..config };
        assert!(memory_for_strategy(&finetune, past, 9).is_empty());
    }
}
