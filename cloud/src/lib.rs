//! The cloud node's library: it stores every pseudolabelled frame durably, one dataset per
//! floorplan (one continual-learning task), keeps memory buffers of past tasks, trains with the
//! configured continual-learning strategy, and keeps every trained model as a signed version.
//!
//! - [`DatasetStore`] ([`store`]): append-only, checksummed per-floorplan logs; fsynced before
//!   `append` returns (ack only after it), torn tails repaired on open, deduplicated by
//!   (robot, seq), bounded by `store.max_bytes` (a frame that does not fit is refused, not acked).
//! - [`Curriculum`] ([`curriculum`]): task boundaries from the frames' floorplan IDs.
//! - [`MemoryBuffer`] ([`memory`]): a reproducible uniform `replay_fraction` of each past task,
//!   exact while frames stream in; [`is_holdout`] for the per-task hold-out.
//! - [`frame_to_sample`] ([`samples`]): stored frames as `planloc_model::Sample`s.
//! - [`run_stage`] ([`stage`]): one stage of continual learning, where the strategy's batches
//!   ([`replay`]: finetune, replay by fraction, replay by ratio) and loss terms ([`regularise`]:
//!   output and feature distillation, EWC) meet; [`evaluate_tasks`] for hold-out metrics.
//! - [`Registry`] ([`registry`]): versions with lineage, metrics, SHA-256 and an ed25519
//!   signature by the [`CloudKey`]; `latest`, listing, `verify`, `rollback`.
//!
//! What it never does: talk to the network (no Zenoh in these modules: ingest and publish, which
//! wrap the store and registry in Zenoh, come with the node), unwrap data read from disk, or ack
//! anything itself. Training functions are plain functions on samples and touch no files.
//!
//! Start at [`DatasetStore::open`] and [`run_stage`]. A stage, from the store:
//!
//! ```no_run
//! use std::ops::ControlFlow;
//! use planloc_cloud::{
//!     Curriculum, DatasetStore, MemoryBuffer, StageData, TaskSamples, adaptation_config, frame_to_sample,
//!     memory_for_strategy, run_stage,
//! };
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let config = planloc_config::CloudConfig::default();
//! let store = DatasetStore::open_for(&config)?;
//! let tasks = Curriculum::from_order(store.floorplans());
//! let (h, w) = (config.training.input_height as usize, config.training.input_width as usize);
//! let load = |floorplan| -> Result<Vec<_>, Box<dyn std::error::Error>> {
//!     let mut samples = Vec::new();
//!     for frame in store.frames(floorplan) {
//!         if let Some(frame) = store.read(&frame.key)? {
//!             samples.push(frame_to_sample(&frame, h, w)?);
//!         }
//!     }
//!     Ok(samples)
//! };
//! let current = load(tasks.current().expect("a task"))?;
//! let mut past = Vec::new();
//! for floorplan in tasks.past() {
//!     past.push(TaskSamples::new(floorplan.as_str(), load(floorplan)?));
//! }
//! let memory = memory_for_strategy(&config.continual, past, config.training.seed);
//! let model = planloc_model::FastScnnConfig::new().init(&planloc_model::cpu_device());
//! let data = StageData { current: &current, holdout: &[], memory: &memory, cancel: None };
//! let train = adaptation_config(&config.training);
//! let (model, report) = run_stage(model, data, &config.continual, &train, &mut |_| ControlFlow::Continue(()))?;
//! # let _ = (model, report, MemoryBuffer::<usize>::new(0.1, 0));
//! # Ok(()) }
//! ```

pub mod curriculum;
mod fsutil;
pub mod memory;
pub mod node;
pub mod online;
pub mod registry;
pub mod regularise;
pub mod replay;
pub mod samples;
pub mod stage;
pub mod store;
#[cfg(test)]
mod testutil;

pub use curriculum::{Curriculum, TaskEvent};
pub use memory::{BufferKey, MemoryBuffer, buffer_size, is_holdout};
pub use online::{OnlineLearner, OnlineStep};
pub use registry::{CloudKey, KeyError, Lineage, Registry, RegistryEntry, RegistryError, verify_manifest_signature};
pub use regularise::{Ewc, Regulariser, feature_distillation, output_distillation};
pub use replay::{BatchComposer, Composition, Pick, memory_for_strategy};
pub use samples::{SampleError, TaskSamples, frame_to_sample};
pub use stage::{StageData, StageEpoch, StageError, StageReport, adaptation_config, evaluate_tasks, run_stage};
pub use store::{Appended, DatasetStore, FrameKey, OpenReport, Retained, StoreError, StoredFrame};
