//! The AMX tile products themselves (`tdpbf16ps` in inline assembly): the tile configuration,
//! the planar kernel over packed weights and paired activations ([`gemm_bf16`]) and the
//! channels-last one over row-major activations ([`gemm_bf16_rows`], [`product_bf16`]).

#[cfg(target_arch = "x86_64")]
use std::arch::asm;

use super::*;
use crate::backend::native::kernels::operands::{DstBlock, GemmShape};

/// Tile palette 1, all eight tiles 16 rows x 64 bytes.
#[repr(C, align(64))]
struct TileConfig {
    palette: u8,
    start_row: u8,
    reserved: [u8; 14],
    column_bytes: [u16; 16],
    rows: [u8; 16],
}

/// The B operands of [`gemm_bf16`]'s terms, all in one buffer of pairs: term `s`'s matrix
/// has its pair (0, 0) at `ptr + offsets[s]`, and its rows are `row_stride` pairs (u32) apart.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PairsB<'a> {
    /// The buffer's first pair.
    pub(crate) ptr: *const u32,
    /// Where each term's matrix starts in the buffer, in pairs.
    pub(crate) offsets: &'a [usize],
    /// Pairs from one row to the next.
    pub(crate) row_stride: usize,
}

/// `dst (m x n) = sum over s of terms[s] * B_s`, where B_s is the pairs matrix of `b` for term
/// `s` (pair (0, 0) at `b.ptr + b.offsets[s]`, row stride `b.row_stride`). Runs on the calling
/// thread.
///
/// # Safety
/// [`available`] must be true; every term must have `m` rows; from each B_s, `pair_rows(k)` rows
/// of `pair_columns(n)` pairs must be readable from `b.ptr + b.offsets[s]` (zero past `k`);
/// `dst.ptr` must be valid for reads and writes of its `m x n` block (row stride
/// `dst.row_stride`), which no other thread touches meanwhile.
pub(crate) unsafe fn gemm_bf16(m: usize, n: usize, terms: &[PackedA], b: PairsB, dst: DstBlock) {
    let PairsB { ptr: b, offsets, row_stride: b_stride } = b;
    let DstBlock { ptr: dst, row_stride: dst_stride } = dst;
    assert!(terms.len() == offsets.len() && terms.iter().all(|a| a.m == m));
    let mut config = TileConfig {
        palette: 1,
        start_row: 0,
        reserved: [0; 14],
        column_bytes: [0; 16],
        rows: [0; 16],
    };
    config.column_bytes[..8].fill(64);
    config.rows[..8].fill(16);
    let mut staging = [0f32; BLOCK_M * BLOCK_N];
    // SAFETY: the configuration is valid for palette 1; AMX is available (caller).
    unsafe { load_tile_config(&config) };
    for n0 in (0..n).step_by(BLOCK_N) {
        let cols = BLOCK_N.min(n - n0);
        for m0 in (0..m).step_by(BLOCK_M) {
            let rows = BLOCK_M.min(m - m0);
            let (two_m, two_n) = (rows > 16, cols > 16);
            let full = rows == 16 * (1 + two_m as usize) && cols == 16 * (1 + two_n as usize);
            // The block lies inside dst.ptr's (rows, cols clipped); staging holds 32 x 32.
            let (c, c_stride) = if full {
                // SAFETY: a full block lies inside dst.ptr's m x n block (this function's contract).
                (unsafe { dst.add(m0 * dst_stride + n0) }, dst_stride)
            } else {
                (staging.as_mut_ptr(), BLOCK_N)
            };
            let block = m0 / BLOCK_M;
            let steps = terms.iter().zip(offsets).flat_map(|(a, &offset)| {
                (0..a.k_blocks).map(move |kb| {
                    // SAFETY: inside B_s, from b.ptr + b.offsets[s] (this function's contract).
                    (a.tile(block, kb, 0), a.tile(block, kb, 1), unsafe {
                        b.add(offset + kb * 16 * b_stride + n0)
                    })
                })
            });
            // SAFETY: as this function's contract, for this block.
            unsafe { block_kernel_for(two_m, two_n, steps, TILE_K * 2, b_stride * 4, c, c_stride) };
            if !full {
                for r in 0..rows {
                    // SAFETY: row r of the block, inside dst.ptr's.
                    let out = unsafe {
                        std::slice::from_raw_parts_mut(dst.add((m0 + r) * dst_stride + n0), cols)
                    };
                    out.copy_from_slice(&staging[r * BLOCK_N..][..cols]);
                }
            }
        }
    }
    // SAFETY: ends the tile use begun by ldtilecfg.
    unsafe { release_tiles() };
}

/// `dst (m x n) = A (m x k) * W (k x n)` on AMX tiles on the calling thread, through the
/// kernel of the channels-last layers ([`gemm_bf16_rows`]): `a` row-major bf16 bits, `w` as
/// [`pack_weight_blocks`] lays out `k x n`, `dst` row-major f32. `None`, and nothing written,
/// when AMX is not [`available`] or a size is not a multiple of 32 or a slice is too short.
pub fn product_bf16(
    m: usize,
    k: usize,
    n: usize,
    a: &[u16],
    w: &[u32],
    dst: &mut [f32],
) -> Option<()> {
    let whole = |x: usize| x > 0 && x.is_multiple_of(32);
    let fits = a.len() >= m * k && w.len() >= k / 2 * n && dst.len() >= m * n;
    if !(available() && whole(m) && whole(k) && whole(n) && fits) {
        return None;
    }
    let only = [RowTap { row_shift: 0, weight_tap: 0 }];
    // SAFETY: AMX is available; m is a whole number of 32-row blocks, so a's m rows of k values
    // and dst's m rows of n values (checked above) are all the kernel reads and writes; w holds
    // the packed k x n (k / 2 pair rows of n).
    unsafe {
        gemm_bf16_rows(
            GemmShape { m, n, k },
            ActivationRows { ptr: a.as_ptr(), row_stride: k },
            &only,
            WeightBlocks { ptr: w.as_ptr(), taps: 1 },
            DstBlock { ptr: dst.as_mut_ptr(), row_stride: n },
        )
    };
    Some(())
}

/// One term of [`gemm_bf16_rows`]'s sum: A's rows `row_shift` rows further on, times the
/// `weight_tap`-th block of `k` rows of W (a convolution's kernel tap).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct RowTap {
    pub(crate) row_shift: usize,
    pub(crate) weight_tap: usize,
}

/// The A operand of [`gemm_bf16_rows`]: row-major bf16 bits (channels-last activations), row
/// `i` at `ptr + i * row_stride`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ActivationRows {
    /// Row 0's first value.
    pub(crate) ptr: *const u16,
    /// Values from one row to the next.
    pub(crate) row_stride: usize,
}

/// The W operand of [`gemm_bf16_rows`]: one `(taps * k) x n` matrix as [`pack_weight_blocks`]
/// lays it out, a block of `k` rows per kernel tap.
#[derive(Clone, Copy, Debug)]
pub(crate) struct WeightBlocks {
    /// The packed matrix's first pair.
    pub(crate) ptr: *const u32,
    /// Blocks of `k` rows it holds.
    pub(crate) taps: usize,
}

/// `dst = sum over the terms of A_t (m x k) * W_t (k x n)` on the calling thread, for `shape`'s
/// sizes: for term `RowTap { row_shift, weight_tap }`, A_t is `a`'s rows from `row_shift` on
/// (row `i` at `a.ptr + (i + row_shift) * a.row_stride`: channels-last activations, each tap a
/// shift of the same rows), and W_t rows `weight_tap * k..(weight_tap + 1) * k` of `w` (the
/// terms may skip and need not follow W's taps); dst row-major f32 (row stride
/// `dst.row_stride`). `k` and `n` are multiples of 32. The terms are summed in their order. The
/// sums are stored straight from the tiles in whole 32-row blocks, and read only later: reading
/// a tile's store back at once stalls.
///
/// # Safety
/// [`available`] must be true; every A_t must be readable from `a.ptr` and `dst.ptr` writable
/// for `m` rounded up to 32 rows (A's rows past `m` may hold anything; dst's get garbage), A_t
/// for `k` values a row, `w.ptr` for `w.taps x k x n` values, `dst.ptr` for `n` values a row.
pub(crate) unsafe fn gemm_bf16_rows(
    shape: GemmShape,
    a: ActivationRows,
    taps: &[RowTap],
    w: WeightBlocks,
    dst: DstBlock,
) {
    let GemmShape { m, n, k } = shape;
    let ActivationRows { ptr: a, row_stride: a_stride } = a;
    let WeightBlocks { ptr: w, taps: w_taps } = w;
    let DstBlock { ptr: dst, row_stride: dst_stride } = dst;
    assert!(taps.iter().all(|tap| tap.weight_tap < w_taps), "a term past W's taps");
    assert!(k.is_multiple_of(TILE_K) && n.is_multiple_of(BLOCK_N));
    let mut config = TileConfig {
        palette: 1,
        start_row: 0,
        reserved: [0; 14],
        column_bytes: [0; 16],
        rows: [0; 16],
    };
    config.column_bytes[..8].fill(64);
    config.rows[..8].fill(16);
    // SAFETY: the configuration is valid for palette 1; AMX is available (caller).
    unsafe { load_tile_config(&config) };
    for m0 in (0..m).step_by(BLOCK_M) {
        let two_m = m - m0 > 16;
        for n0 in (0..n).step_by(BLOCK_N) {
            // SAFETY: inside the extents of a.ptr, w.ptr and dst.ptr (this function's contract).
            unsafe {
                let block = w.add(n0 * w_taps * k / 2);
                let steps = taps.iter().flat_map(move |tap| {
                    let rows = a.add((m0 + tap.row_shift) * a_stride);
                    let block = block.add(tap.weight_tap * k / 2 * BLOCK_N);
                    (0..k / TILE_K).map(move |kb| {
                        (
                            rows.add(kb * TILE_K),
                            rows.add(16 * a_stride + kb * TILE_K),
                            block.add(kb * 16 * BLOCK_N),
                        )
                    })
                });
                block_kernel_for(
                    two_m,
                    true,
                    steps,
                    a_stride * 2,
                    BLOCK_N * 4,
                    dst.add(m0 * dst_stride + n0),
                    dst_stride,
                );
            }
        }
    }
    // SAFETY: ends the tile use begun by ldtilecfg.
    unsafe { release_tiles() };
}

#[cfg(target_arch = "x86_64")]
unsafe fn load_tile_config(config: &TileConfig) {
    // SAFETY: the caller's (AMX available, valid configuration).
    unsafe {
        asm!("ldtilecfg [{}]", in(reg) config as *const TileConfig, options(nostack, readonly))
    }
}

#[cfg(target_arch = "x86_64")]
unsafe fn release_tiles() {
    // SAFETY: tilerelease only resets the tile state.
    unsafe { asm!("tilerelease", options(nostack, nomem)) }
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn load_tile_config(_: &TileConfig) {
    unreachable!("AMX exists on x86-64 only: available() is false here")
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn release_tiles() {}

/// [`block_kernel`] for a block of `two_m` (rows past 16) and `two_n` (columns past 16).
///
/// # Safety
/// As [`block_kernel`].
unsafe fn block_kernel_for(
    two_m: bool,
    two_n: bool,
    steps: impl Iterator<Item = KStep>,
    a_bytes: usize,
    b_bytes: usize,
    c: *mut f32,
    c_stride: usize,
) {
    // SAFETY: the caller's.
    unsafe {
        match (two_m, two_n) {
            (true, true) => block_kernel::<true, true>(steps, a_bytes, b_bytes, c, c_stride),
            (true, false) => block_kernel::<true, false>(steps, a_bytes, b_bytes, c, c_stride),
            (false, true) => block_kernel::<false, true>(steps, a_bytes, b_bytes, c, c_stride),
            (false, false) => block_kernel::<false, false>(steps, a_bytes, b_bytes, c, c_stride),
        }
    }
}

/// One 32-deep step of a block's sum: the A tile of rows 0-15, the A tile of rows 16-31 (read
/// only for two row tiles), the B tile of the block's first 16 columns (the next 16 follow).
type KStep = (*const u16, *const u16, *const u32);

#[cfg(not(target_arch = "x86_64"))]
unsafe fn block_kernel<const TWO_M: bool, const TWO_N: bool>(
    _: impl Iterator<Item = KStep>,
    _: usize,
    _: usize,
    _: *mut f32,
    _: usize,
) {
    unreachable!("AMX exists on x86-64 only: available() is false here")
}

/// C tiles tmm0 (rows 0-15, cols 0-15), tmm1 (0-15, 16-31), tmm2 (16-31, 0-15), tmm3; A tiles
/// tmm4, tmm5; B tiles tmm6, tmm7. Zeroes C, adds every step's product, stores C at `c`.
///
/// # Safety
/// AMX configured (all tiles 16 x 64 bytes); every step's tiles readable with row strides
/// `a_bytes` and `b_bytes` (16 rows each; B 32 columns where `TWO_N`); `c` writable as the block.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn block_kernel<const TWO_M: bool, const TWO_N: bool>(
    steps: impl Iterator<Item = KStep>,
    a_bytes: usize,
    b_bytes: usize,
    c: *mut f32,
    c_stride: usize,
) {
    let c_bytes = c_stride * 4;
    // SAFETY: (the whole function) every pointer is inside the operands the caller vouched for.
    unsafe {
        let c01 = c.add(TILE_N);
        let c10 = c.add(16 * c_stride);
        let c11 = c10.add(TILE_N);
        asm!(
            "tilezero tmm0",
            "tilezero tmm1",
            "tilezero tmm2",
            "tilezero tmm3",
            options(nostack, nomem)
        );
        for (a0, a1, b) in steps {
            asm!("tileloadd tmm4, [{}+{}*1]", in(reg) a0, in(reg) a_bytes, options(nostack, readonly));
            asm!("tileloadd tmm6, [{}+{}*1]", in(reg) b, in(reg) b_bytes, options(nostack, readonly));
            asm!("tdpbf16ps tmm0, tmm4, tmm6", options(nostack, nomem));
            if TWO_N {
                asm!("tileloadd tmm7, [{}+{}*1]", in(reg) b.add(TILE_N), in(reg) b_bytes, options(nostack, readonly));
                asm!("tdpbf16ps tmm1, tmm4, tmm7", options(nostack, nomem));
            }
            if TWO_M {
                asm!("tileloadd tmm5, [{}+{}*1]", in(reg) a1, in(reg) a_bytes, options(nostack, readonly));
                asm!("tdpbf16ps tmm2, tmm5, tmm6", options(nostack, nomem));
                if TWO_N {
                    asm!("tdpbf16ps tmm3, tmm5, tmm7", options(nostack, nomem));
                }
            }
        }
        asm!("tilestored [{}+{}*1], tmm0", in(reg) c, in(reg) c_bytes, options(nostack));
        if TWO_N {
            asm!("tilestored [{}+{}*1], tmm1", in(reg) c01, in(reg) c_bytes, options(nostack));
        }
        if TWO_M {
            asm!("tilestored [{}+{}*1], tmm2", in(reg) c10, in(reg) c_bytes, options(nostack));
            if TWO_N {
                asm!("tilestored [{}+{}*1], tmm3", in(reg) c11, in(reg) c_bytes, options(nostack));
            }
        }
    }
}
