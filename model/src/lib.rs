//! The segmentation network (Fast-SCNN with group normalisation, in burn): inference, training
//! step, loss with the ignore label, IoU metrics and weight files.
//!
//! No I/O beyond reading and writing weights. The network lands with issue 6; until then this
//! crate only carries its dependencies (burn with the `flex` CPU backend, `wgpu` as a feature).
