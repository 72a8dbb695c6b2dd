//! Which vector instructions the hot loops may use, picked at run time.
//!
//! The loops are written once as plain `#[inline(always)]` Rust (the innermost steps also with
//! intrinsics, see `kernel.rs`) and compiled for the baseline target and, on x86-64, again with
//! AVX2 + FMA and with AVX-512 enabled. All builds do the same IEEE operations in the same order
//! (fused multiply-adds written out as such, `f32::mul_add` in the baseline; Rust never fuses on
//! its own), so they give bit-identical results.

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Isa {
    Baseline,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Isa {
    /// The widest this CPU has (`Avx2` needs FMA too).
    pub(super) fn detect() -> Isa {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                return Isa::Avx2;
            }
        }
        Isa::Baseline
    }

    /// Every build this CPU can run (for tests comparing them).
    #[cfg(test)]
    pub(super) fn available() -> Vec<Isa> {
        let mut all = vec![Isa::Baseline];
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                all.push(Isa::Avx2);
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                all.push(Isa::Avx512);
            }
        }
        all
    }
}
