//! The cloud node: ingests pseudolabels, stores one dataset per floorplan (one continual-learning
//! task), trains with replay, and signs and serves versioned weights.
//!
//! Lands with issues 7 and 8.
