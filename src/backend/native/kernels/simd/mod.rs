//! The SIMD the native kernels pick at run time. The crate is built for the x86-64 baseline
//! (4 f32 lanes); where the CPU has AVX-512 the hot loops run copies compiled for it:
//! - [`wide_simd!`] gives a plain loop `#[target_feature]` twins for AVX-512 and for AVX2,
//!   chosen by [`has_wide_simd`] and [`has_avx2`];
//! - `lanes` is one AVX-512 register of f32 and the operations the channels-last kernels'
//!   finishing loops need (`x86_64.rs`; elsewhere the never-called `fallback.rs`).
//!
//! Which copies run is the kernel table's row (`super::isa`), read once per process;
//! [`SIMD_ENV`](super::isa::SIMD_ENV) (`TRIGRASP_SIMD=avx2`) narrows it, as on an AVX2-only CPU.
//!
//! May import: the kernel table (`super::isa`) and `std`; every other kernel imports this.

use super::isa::{kernel_table, KernelRow};

#[cfg(not(target_arch = "x86_64"))]
pub(crate) mod fallback;
#[cfg(target_arch = "x86_64")]
pub(crate) mod x86_64;

#[cfg(not(target_arch = "x86_64"))]
pub(crate) use fallback as lanes;
#[cfg(target_arch = "x86_64")]
pub(crate) use x86_64 as lanes;

/// f32 lanes of one AVX-512 register (`lanes::F32x16`).
pub(crate) const LANES: usize = 16;

/// [`LANES`] values of `values` from `at` on, as a fixed-size chunk the plain loops over it
/// vectorise whole.
#[inline(always)]
pub(crate) fn lanes_at(values: &[f32], at: usize) -> &[f32; LANES] {
    values[at..at + LANES].try_into().expect("LANES values")
}

/// [`lanes_at`], to write.
#[inline(always)]
pub(crate) fn lanes_at_mut(values: &mut [f32], at: usize) -> &mut [f32; LANES] {
    (&mut values[at..at + LANES]).try_into().expect("LANES values")
}

/// Where value `c` of a run of channels sits once each block of 32 is split by parity, as
/// `lanes::load_bf16_split` splits it: the even ones first, then the odd ones.
pub(crate) fn split_order(c: usize) -> usize {
    c / 32 * 32 + (c % 2) * 16 + (c % 32) / 2
}

/// Whether [`SIMD_ENV`](super::isa::SIMD_ENV) narrows the kernels below AVX-512 (`TRIGRASP_SIMD=avx2`, `narrow` or
/// `portable`): the native kernels then run as on a CPU without AVX-512, so without AMX too.
pub fn narrow_simd_forced() -> bool {
    kernel_table().limit.is_some_and(|limit| limit < KernelRow::Avx512)
}

/// Whether the `wide_simd!` copies of hot loops run their AVX-512 twins: the kernel table's row
/// is AVX-512 or above.
pub fn has_wide_simd() -> bool {
    kernel_table().row >= KernelRow::Avx512
}

/// Whether the row is AVX2 + FMA or above, the tier below [`has_wide_simd`]: what an AVX2-only
/// CPU (and [`SIMD_ENV`](super::isa::SIMD_ENV)'s narrow paths) runs the `wide_simd!` loops on, 8 lanes wide.
pub fn has_avx2() -> bool {
    kernel_table().row >= KernelRow::Avx2
}

/// `wide_simd!(fn name(args) => body_fn)` defines `name`, which runs the `#[inline(always)]`
/// function `body_fn` compiled for AVX-512 where the CPU has it (its loops then vectorise 16
/// lanes wide instead of the 4 of the x86-64 baseline this crate is built for), else for AVX2
/// and FMA where it has those ([`has_avx2`], 8 lanes), else as built. The loops are plain
/// (no float reassociation), so each copy computes the same values bit for bit.
macro_rules! wide_simd {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) => $body:path) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx512bw,avx512vl,avx2,fma")]
            unsafe fn wide($($arg: $ty),*) {
                $body($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            unsafe fn avx2($($arg: $ty),*) {
                $body($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            if $crate::backend::native::has_wide_simd() {
                // SAFETY: the features were detected on this CPU.
                return unsafe { wide($($arg),*) };
            }
            #[cfg(target_arch = "x86_64")]
            if $crate::backend::native::has_avx2() {
                // SAFETY: the features were detected on this CPU.
                return unsafe { avx2($($arg),*) };
            }
            $body($($arg),*)
        }
    };
}
pub(crate) use wide_simd;

#[cfg(test)]
mod tests {
    use super::split_order;

    #[test]
    fn the_split_order_is_a_permutation_of_each_block() {
        let mut seen = [false; 96];
        for c in 0..96 {
            let at = split_order(c);
            assert_eq!(at / 32, c / 32, "value {c} leaves its block");
            assert!(!seen[at], "two values at {at}");
            seen[at] = true;
        }
        assert_eq!((split_order(2), split_order(3), split_order(33)), (1, 17, 48));
    }
}
