//! Which vector instructions the hot loops may use, picked at run time.
//!
//! The loops are written once as plain `#[inline(always)]` Rust and compiled twice: for the
//! baseline target and, on x86-64, again with AVX2 enabled. Both builds do the same IEEE
//! operations in the same order (Rust never fuses a multiply and an add on its own), so they
//! give bit-identical results.

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Isa {
    Baseline,
    #[cfg(target_arch = "x86_64")]
    Avx2,
}

impl Isa {
    pub(super) fn detect() -> Isa {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            return Isa::Avx2;
        }
        Isa::Baseline
    }
}
