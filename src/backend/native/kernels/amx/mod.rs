//! bf16 matrix products on Intel AMX tiles (`tdpbf16ps`): inputs rounded to bf16, products
//! summed in f32. AMX multiplies 16 x 32 by 32 x 16 bf16 blocks per instruction, about 16
//! times the f32 FMA rate of AVX-512, which is what PyTorch's bf16 path uses on these CPUs.
//!
//! The tile instructions are not in stable Rust's intrinsics, so they are written as inline
//! assembly; the compiler never allocates tile registers itself, so values left in them
//! between `asm!` blocks survive. Linux hands out the tile state only after the process asks
//! for it (`arch_prctl(ARCH_REQ_XCOMP_PERM)`), which [`available`] does once.
//!
//! Layouts:
//! - A (the weights, `m x k`): [`PackedA`], 16 x 32 tiles stored contiguously, zero-padded to
//!   whole 32-row and 32-column blocks.
//! - B (the activations, `k x n`): "pairs": element `(2p + r, j)` is half `r` of the `u32` at
//!   row `p`, column `j` (the VNNI order `tdpbf16ps` reads); rows past `k` must be zero and the
//!   rows padded to whole tiles (see [`pair_rows`]).
//!
//! `gemm_bf16_rows` swaps the roles for channels-last activations: A is the activations,
//! row-major bf16 as they lie in memory (a pixel's channels are one tile row), and W the
//! weights in pairs, packed in contiguous column blocks ([`pack_weight_blocks`]).
//!
//! May import: the other kernels of `super` (the SIMD lanes, the kernel table) and `std`;
//! nothing above the kernels room. `pack.rs` lays the operands out, `tiles.rs` multiplies them.

mod pack;
mod tiles;

pub use pack::{pack_pairs, pack_weight_blocks, pair_columns, pair_rows, pair_slices, PackedA};
pub use tiles::product_bf16;
pub(crate) use tiles::{gemm_bf16, gemm_bf16_rows, ActivationRows, PairsB, RowTap, WeightBlocks};

/// Output rows (weight rows) per block: two tiles of 16.
const BLOCK_M: usize = 32;
/// Output columns (pixels) per block: two tiles of 16.
pub const BLOCK_N: usize = 32;
/// bf16 values of K per tile row.
const TILE_K: usize = 32;
/// f32 per tile row of C, u32 pairs per tile row of B.
const TILE_N: usize = 16;
/// bf16 values per A tile.
const A_TILE: usize = 16 * TILE_K;

/// Whether the bf16 products run on AMX tiles: the kernel table's row is AMX (CPUID amx-tile +
/// amx-bf16, AVX-512 and AVX512-BF16 for the packing and conversions, the tile state granted by
/// the kernel, and `TRIGRASP_SIMD` not narrowing below it: `super::super::isa`).
pub fn available() -> bool {
    super::isa::kernel_table().row == super::isa::KernelRow::Amx
}

/// `x` rounded to the nearest bf16 (ties to even), as the low 16 bits; NaN stays NaN.
#[inline(always)]
fn bf16_bits(x: f32) -> u32 {
    let bits = x.to_bits();
    let rounded = bits.wrapping_add(0x7FFF + ((bits >> 16) & 1)) >> 16;
    if x.is_nan() {
        (bits >> 16) | 0x40
    } else {
        rounded
    }
}

/// Two values as one B element pair.
#[inline(always)]
fn pair(low: f32, high: f32) -> u32 {
    bf16_bits(low) | (bf16_bits(high) << 16)
}

/// `x` rounded to the nearest bf16, as its bits.
#[inline(always)]
pub fn to_bf16(x: f32) -> u16 {
    bf16_bits(x) as u16
}

/// The f32 a bf16 stands for (exact).
#[inline(always)]
pub fn from_bf16(bits: u16) -> f32 {
    f32::from_bits((bits as u32) << 16)
}

/// `x` rounded to bf16 and back (the value AMX multiplies).
pub fn round_to_bf16(x: f32) -> f32 {
    f32::from_bits(bf16_bits(x) << 16)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::native::kernels::operands::{DstBlock, GemmShape};

    const NO_AMX: &str = "no AMX on this CPU (the bf16 products need amx-tile and amx-bf16)";

    /// A * B on the values AMX sees (both rounded to bf16), summed in f64.
    fn reference(m: usize, n: usize, k: usize, a: &[f32], b: &[f32], c: &[f32]) -> Vec<f32> {
        let mut out = c.to_vec();
        for i in 0..m {
            for j in 0..n {
                let s: f64 = (0..k)
                    .map(|kk| {
                        round_to_bf16(a[i * k + kk]) as f64 * round_to_bf16(b[kk * n + j]) as f64
                    })
                    .sum();
                out[i * n + j] += s as f32;
            }
        }
        out
    }

    fn values(len: usize, seed: u32) -> Vec<f32> {
        (0..len as u32)
            .map(|i| {
                ((i.wrapping_mul(2654435761).wrapping_add(seed) >> 8) % 2001) as f32 / 1000.0 - 1.0
            })
            .collect()
    }

    #[test]
    fn row_products_sum_their_taps_and_skip_the_rows_past_m() {
        if !available() {
            return crate::backend::HardwarePath::Amx.not_run("AMX row products", NO_AMX);
        }
        // W holds three taps; the terms read the same rows shifted by 0 and 3 (a per-tap
        // convolution's grid) with W's taps 2 and 0: out of order, tap 1 skipped.
        let (m, k, n): (usize, usize, usize) = (45, 64, 64);
        let terms =
            [RowTap { row_shift: 0, weight_tap: 2 }, RowTap { row_shift: 3, weight_tap: 0 }];
        let rows = m.div_ceil(32) * 32 + 3;
        let a = values(rows * k, 5);
        let a_bits: Vec<u16> = a.iter().map(|&v| bf16_bits(v) as u16).collect();
        let w: Vec<Vec<f32>> = (0..3).map(|t| values(k * n, 9 + t)).collect();
        let packed = pack_weight_blocks(3 * k, n, |kk, j| w[kk / k][(kk % k) * n + j]);
        let mut out = vec![f32::NAN; m.div_ceil(32) * 32 * n];
        // SAFETY: AMX available (checked above); `a_bits` holds every row the shifted terms read
        // (m rounded up to 32, plus the largest shift), `packed` the three taps' k x n weights,
        // and `out` m rounded up to 32 rows of n.
        unsafe {
            gemm_bf16_rows(
                GemmShape { m, n, k },
                ActivationRows { ptr: a_bits.as_ptr(), row_stride: k },
                &terms,
                WeightBlocks { ptr: packed.as_ptr(), taps: 3 },
                DstBlock { ptr: out.as_mut_ptr(), row_stride: n },
            )
        };
        for i in 0..m {
            for j in 0..n {
                let want: f64 = terms
                    .iter()
                    .map(|term| {
                        let w = &w[term.weight_tap];
                        (0..k)
                            .map(|kk| {
                                round_to_bf16(a[(i + term.row_shift) * k + kk]) as f64
                                    * round_to_bf16(w[kk * n + j]) as f64
                            })
                            .sum::<f64>()
                    })
                    .sum();
                assert!(
                    (out[i * n + j] as f64 - want).abs() < 1e-3,
                    "({i}, {j}): {} vs {want}",
                    out[i * n + j]
                );
            }
        }
    }

    #[test]
    fn bf16_rounding_is_to_nearest_even() {
        assert_eq!(round_to_bf16(1.0), 1.0);
        // 1 + 2^-8 is halfway between 1 and 1 + 2^-7: ties go to the even mantissa (1).
        assert_eq!(round_to_bf16(1.0 + 1.0 / 256.0), 1.0);
        assert_eq!(round_to_bf16(1.0 + 3.0 / 256.0), 1.0 + 4.0 / 256.0);
        assert!(round_to_bf16(f32::NAN).is_nan());
        assert_eq!(round_to_bf16(f32::INFINITY), f32::INFINITY);
    }

    #[test]
    fn products_match_the_bf16_reference_at_every_edge_shape() {
        if !available() {
            // Hosts without AMX never take this path: the conv layer checks available().
            return crate::backend::HardwarePath::Amx
                .not_run("AMX products at edge shapes", NO_AMX);
        }
        for &(m, n, k) in
            &[(16, 16, 32), (32, 32, 64), (64, 70, 304), (48, 33, 17), (1, 5, 3), (40, 100, 2736)]
        {
            let (a, b, c) = (values(m * k, 1), values(k * n, 7), values(m * n, 3));
            let packed = PackedA::new(m, k, |i, kk| a[i * k + kk]);
            let stride = pair_columns(n);
            let mut pairs = vec![u32::MAX; packed.pair_rows() * stride];
            pack_pairs(k, n, stride, |kk| &b[kk * n..(kk + 1) * n], &mut pairs);
            let mut out = vec![f32::NAN; m * n];
            // SAFETY: AMX available (checked above); `pairs` holds pair_rows(k) rows of
            // pair_columns(n) pairs, zero past k; `out` is the whole m x n block.
            unsafe {
                gemm_bf16(
                    m,
                    n,
                    std::slice::from_ref(&packed),
                    PairsB { ptr: pairs.as_ptr(), offsets: &[0], row_stride: stride },
                    DstBlock { ptr: out.as_mut_ptr(), row_stride: n },
                )
            };
            out.iter_mut().zip(&c).for_each(|(o, c)| *o += c);
            let want = reference(m, n, k, &a, &b, &c);
            let worst = out.iter().zip(&want).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
            assert!(worst < 1e-4 * (k as f32).sqrt(), "{m}x{n}x{k}: max |diff| {worst}");
        }
    }
}
