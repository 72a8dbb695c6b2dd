//! Which vector instructions the hot loops may use, picked at run time.
//!
//! The loops are written once as plain `#[inline(always)]` Rust (the innermost step also with
//! intrinsics, see `kernel.rs`) and compiled for the baseline target and, on x86-64, again with
//! AVX2 and with AVX-512 enabled. All builds do the same IEEE operations in the same order (Rust
//! never fuses a multiply and an add on its own), so they give bit-identical results.

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Isa {
    Baseline,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Isa {
    /// The widest this CPU has.
    pub(super) fn detect() -> Isa {
        #[cfg(target_arch = "x86_64")]
        {
            match std::env::var("SLIC_ISA").as_deref() {
                Ok("base") => return Isa::Baseline,
                Ok("avx2") => return Isa::Avx2,
                _ => {}
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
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
            if std::arch::is_x86_feature_detected!("avx2") {
                all.push(Isa::Avx2);
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                all.push(Isa::Avx512);
            }
        }
        all
    }
}
