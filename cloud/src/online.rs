//! Learning while the robots drive: the paper's online mode (appendix, "Online Learning").
//! Instead of a round over a building's frames, every arriving pseudolabelled frame is trained
//! on at once, in one small Adam step together with frames drawn from a buffer of earlier ones
//! (which keeps the step from chasing the last few frames) and from the source set (which keeps
//! it from forgetting). The buffer grows with every frame and is cut at random when full, so it
//! holds a spread of the mission rather than its end.
//!
//! [`OnlineLearner`] is the loop's state and its step, with no Zenoh and no store: the cloud
//! node ([`crate::node`]) feeds it the frames it stores and decides when to publish; the
//! experiments feed it a recorded mission.

use planloc_config::OnlineLearningConfig;
use planloc_model::{
    Augmenter, FastScnn, ModelError, Module, ModuleOptimizer, Sample, StepOutcome, TrainConfig, adam, make_batch,
    no_extra_loss, train_step,
};
use rand::SeedableRng;
use rand::seq::{SliceRandom, index};
use rand_chacha::ChaCha8Rng;

/// What one online step trained on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OnlineStep {
    pub live_frames: usize,
    pub buffered_frames: usize,
    pub source_frames: usize,
    pub outcome: StepOutcome,
}

/// The online learner: the model in training, its optimiser and the buffer of earlier frames.
pub struct OnlineLearner {
    /// Always `Some` between calls: burn's optimiser takes the model by value.
    model: Option<FastScnn>,
    optimizer: ModuleOptimizer,
    augmenter: Augmenter,
    config: OnlineLearningConfig,
    buffer: Vec<Sample>,
    rng: ChaCha8Rng,
    steps: u64,
}

impl OnlineLearner {
    /// Starts from `model`. `augmentation` gives the flip and jitter (the cloud's `[training]`),
    /// `seed` the buffer's draws and cuts.
    pub fn new(model: FastScnn, config: &OnlineLearningConfig, augmentation: &TrainConfig, seed: u64) -> Self {
        OnlineLearner {
            model: Some(model.train()),
            optimizer: adam(),
            augmenter: Augmenter::from_config(augmentation),
            config: config.clone(),
            buffer: Vec::new(),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x0411_4E11),
            steps: 0,
        }
    }

    /// Puts a frame into the buffer without a step (frames stored before a restart).
    pub fn remember(&mut self, sample: Sample) {
        self.buffer.push(sample);
        self.cut_buffer();
    }

    /// One step on the newly arrived frames `live`, `buffered_frames_per_step` frames drawn from
    /// the buffer and `source_frames_per_step` from `source`; then `live` joins the buffer.
    /// All frames must have the model's input size. An empty `live` does nothing.
    pub fn step(&mut self, live: Vec<Sample>, source: &[Sample]) -> Result<Option<OnlineStep>, ModelError> {
        if live.is_empty() {
            return Ok(None);
        }
        let buffered = draw(&mut self.rng, self.buffer.len(), self.config.buffered_frames_per_step);
        let from_source = draw(&mut self.rng, source.len(), self.config.source_frames_per_step);
        let frames: Vec<&Sample> = live
            .iter()
            .chain(buffered.iter().map(|&i| &self.buffer[i]))
            .chain(from_source.iter().map(|&i| &source[i]))
            .collect();
        let model = self.model.take().expect("invariant: the model is back after every step");
        let batch = match make_batch(&frames, Some(&mut self.augmenter), &model.device()) {
            Ok(batch) => batch,
            Err(e) => {
                self.model = Some(model);
                return Err(e);
            }
        };
        let (model, outcome) =
            train_step(model, &mut self.optimizer, &batch, self.config.learning_rate, &no_extra_loss);
        self.model = Some(model);
        self.steps += 1;
        let step = OnlineStep {
            live_frames: live.len(),
            buffered_frames: buffered.len(),
            source_frames: from_source.len(),
            outcome,
        };
        self.buffer.extend(live);
        self.cut_buffer();
        Ok(Some(step))
    }

    /// The model as it is now, for inference (scoring, publishing).
    pub fn model(&self) -> FastScnn {
        self.model.as_ref().expect("invariant: the model is back after every step").valid()
    }

    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Frames in the buffer.
    pub fn buffered(&self) -> usize {
        self.buffer.len()
    }

    /// Over `buffer_max_frames`, the buffer is cut at random to `buffer_cut_to_frames`.
    fn cut_buffer(&mut self) {
        if self.buffer.len() > self.config.buffer_max_frames {
            self.buffer.shuffle(&mut self.rng);
            self.buffer.truncate(self.config.buffer_cut_to_frames);
        }
    }
}

/// Up to `n` distinct indices below `len`, at random.
fn draw(rng: &mut ChaCha8Rng, len: usize, n: usize) -> Vec<usize> {
    index::sample(rng, len, n.min(len)).into_vec()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{samples, tiny_model};
    use planloc_model::evaluate;

    fn config() -> OnlineLearningConfig {
        OnlineLearningConfig {
            enabled: true,
            learning_rate: 1e-3,
            buffer_max_frames: 12,
            buffer_cut_to_frames: 6,
            ..OnlineLearningConfig::default()
        }
    }

    #[test]
    fn each_step_mixes_live_buffered_and_source_frames_and_the_buffer_is_cut_when_full() {
        let mut learner = OnlineLearner::new(tiny_model(1), &config(), &TrainConfig::new(), 7);
        let source = samples(4, 1000, 32);
        let mut sizes = Vec::new();
        for (i, live) in samples(20, 0, 32).into_iter().enumerate() {
            let before = learner.buffered();
            let step = learner.step(vec![live], &source).unwrap().expect("a step");
            assert_eq!(step.live_frames, 1);
            // Nothing buffered before the first frame; then up to 9 of what is there.
            assert_eq!(step.buffered_frames, before.min(9), "step {i}");
            assert_eq!(step.source_frames, 1);
            assert!(step.outcome.labelled_pixels > 0);
            sizes.push(learner.buffered());
        }
        assert_eq!(learner.steps(), 20);
        // 1, 2, ... 12, then the 13th frame cuts it to 6, and it grows again.
        assert_eq!(&sizes[..12], &(1..=12).collect::<Vec<_>>()[..]);
        assert_eq!(sizes[12], 6);
        assert!(sizes.iter().all(|&n| n <= 12));
        assert_eq!(learner.step(Vec::new(), &source).unwrap(), None);
    }

    #[test]
    fn online_steps_learn_frames_the_model_has_not_seen() {
        let mut learner = OnlineLearner::new(tiny_model(2), &config(), &TrainConfig::new(), 3);
        let unseen = samples(6, 500, 32);
        let before = evaluate(&learner.model(), &unseen, 6).unwrap().loss;
        for live in samples(60, 0, 32) {
            learner.step(vec![live], &[]).unwrap();
        }
        let after = evaluate(&learner.model(), &unseen, 6).unwrap().loss;
        assert!(after < 0.8 * before, "hold-out loss {before:.3} -> {after:.3}");
    }
}
