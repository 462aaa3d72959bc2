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

#[cfg(target_arch = "x86_64")]
use std::arch::asm;
use std::sync::OnceLock;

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

/// Whether this CPU and kernel run AMX bf16 (CPUID amx-tile + amx-bf16, AVX-512BW for packing,
/// and the kernel granted the tile state), and `TRIGRASP_SIMD=narrow` does not emulate an
/// AVX2-only CPU ([`super::SIMD_ENV`]). Asked once per process.
pub fn available() -> bool {
    static AVAILABLE: OnceLock<bool> = OnceLock::new();
    *AVAILABLE.get_or_init(detect)
}

/// Other CPUs and systems have no AMX (or no way to ask Linux for it).
#[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
fn detect() -> bool {
    false
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn detect() -> bool {
    // The channels-last kernels round their outputs with AVX512-BF16's conversions.
    let has_avx512 = !super::narrow_simd_forced()
        && is_x86_feature_detected!("avx512f")
        && is_x86_feature_detected!("avx512bw")
        && is_x86_feature_detected!("avx512bf16");
    let leaf7 = std::arch::x86_64::__cpuid_count(7, 0);
    let amx = (leaf7.edx >> 22) & 1 == 1 && (leaf7.edx >> 24) & 1 == 1;
    const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
    const XFEATURE_XTILEDATA: libc::c_long = 18;
    // SAFETY: arch_prctl with this request only changes the process's xsave permissions.
    has_avx512
        && amx
        && unsafe { libc::syscall(libc::SYS_arch_prctl, ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA) }
            == 0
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

/// The A operand (`m x k`) in tiles.
pub struct PackedA {
    m: usize,
    k: usize,
    k_blocks: usize,
    tiles: Vec<u16>,
}

impl PackedA {
    /// Packs `a(i, kk)` for `i < m`, `kk < k`.
    pub fn new(m: usize, k: usize, a: impl Fn(usize, usize) -> f32) -> Self {
        let k_blocks = k.div_ceil(TILE_K);
        let mut tiles = vec![0u16; m.div_ceil(BLOCK_M) * k_blocks * 2 * A_TILE];
        for i in 0..m {
            let (block, tile, row) = (i / BLOCK_M, (i % BLOCK_M) / 16, i % 16);
            for kk in 0..k {
                let index = ((block * k_blocks + kk / TILE_K) * 2 + tile) * A_TILE
                    + row * TILE_K
                    + kk % TILE_K;
                tiles[index] = bf16_bits(a(i, kk)) as u16;
            }
        }
        Self { m, k, k_blocks, tiles }
    }

    /// Rows.
    pub fn m(&self) -> usize {
        self.m
    }

    /// Columns (the reduction length).
    pub fn k(&self) -> usize {
        self.k
    }

    /// B rows of pairs a product with this A reads: `k` rounded up to whole tiles, halved.
    pub fn pair_rows(&self) -> usize {
        pair_rows(self.k)
    }

    fn tile(&self, block: usize, k_block: usize, tile: usize) -> *const u16 {
        self.tiles[((block * self.k_blocks + k_block) * 2 + tile) * A_TILE..].as_ptr()
    }
}

/// Rows of pairs a B operand of `k` rows needs (whole tiles).
pub fn pair_rows(k: usize) -> usize {
    k.div_ceil(TILE_K) * (TILE_K / 2)
}

/// Columns a B operand of `n` columns needs (whole blocks).
pub fn pair_columns(n: usize) -> usize {
    n.div_ceil(BLOCK_N) * BLOCK_N
}

/// Writes the pairs of the `k x n` matrix whose row `kk` is `row(kk)[..n]` into `dst`
/// (`pair_rows(k)` rows of `stride >= n` columns); rows past `k` and columns `n..stride` are zeroed.
pub fn pack_pairs<'a>(
    k: usize,
    n: usize,
    stride: usize,
    row: impl Fn(usize) -> &'a [f32],
    dst: &mut [u32],
) {
    assert!(stride >= n && dst.len() >= pair_rows(k) * stride);
    for (p, out) in dst[..pair_rows(k) * stride].chunks_mut(stride).enumerate() {
        let (low, high) = (2 * p, 2 * p + 1);
        if low >= k {
            out.fill(0);
            continue;
        }
        pair_slices(&row(low)[..n], (high < k).then(|| &row(high)[..n]), &mut out[..n]);
        out[n..].fill(0);
    }
}

/// `out[j] = pair(low[j], high[j])` (`high` absent: zeros), vectorised for AVX-512 (present
/// wherever AMX is).
pub fn pair_slices(low: &[f32], high: Option<&[f32]>, out: &mut [u32]) {
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512bw")]
    unsafe fn wide(low: &[f32], high: Option<&[f32]>, out: &mut [u32]) {
        narrow(low, high, out)
    }
    #[inline(always)]
    fn narrow(low: &[f32], high: Option<&[f32]>, out: &mut [u32]) {
        match high {
            Some(high) => {
                out.iter_mut().zip(low).zip(high).for_each(|((o, &l), &h)| *o = pair(l, h))
            }
            None => out.iter_mut().zip(low).for_each(|(o, &l)| *o = pair(l, 0.0)),
        }
    }
    #[cfg(target_arch = "x86_64")]
    if available() {
        // SAFETY: available() checked AVX-512F/BW.
        return unsafe { wide(low, high, out) };
    }
    narrow(low, high, out)
}

/// Tile palette 1, all eight tiles 16 rows x 64 bytes.
#[repr(C, align(64))]
struct TileConfig {
    palette: u8,
    start_row: u8,
    reserved: [u8; 14],
    column_bytes: [u16; 16],
    rows: [u8; 16],
}

/// `dst (m x n, row stride dst_stride) = sum over s of terms[s] * B_s`, where B_s is the pairs
/// matrix whose pair (0, 0) is at `b + offsets[s]`, row stride `b_stride` (u32). Runs on the
/// calling thread.
///
/// # Safety
/// [`available`] must be true; every term must have `m` rows; from each B_s, `pair_rows(k)` rows
/// of `pair_columns(n)` pairs must be readable (zero past `k`); `dst` must be valid for reads
/// and writes of its `m x n` block, which no other thread touches meanwhile.
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn gemm_bf16(
    m: usize,
    n: usize,
    terms: &[PackedA],
    b: *const u32,
    offsets: &[usize],
    b_stride: usize,
    dst: *mut f32,
    dst_stride: usize,
) {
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
            // The block lies inside dst (rows, cols clipped); staging holds 32 x 32.
            let (c, c_stride) = if full {
                // SAFETY: a full block lies inside dst (this function's contract).
                (unsafe { dst.add(m0 * dst_stride + n0) }, dst_stride)
            } else {
                (staging.as_mut_ptr(), BLOCK_N)
            };
            let block = m0 / BLOCK_M;
            let steps = terms.iter().zip(offsets).flat_map(|(a, &offset)| {
                (0..a.k_blocks).map(move |kb| {
                    // SAFETY: inside B_s (this function's contract).
                    (a.tile(block, kb, 0), a.tile(block, kb, 1), unsafe {
                        b.add(offset + kb * 16 * b_stride + n0)
                    })
                })
            });
            // SAFETY: as this function's contract, for this block.
            unsafe { block_kernel_for(two_m, two_n, steps, TILE_K * 2, b_stride * 4, c, c_stride) };
            if !full {
                for r in 0..rows {
                    // SAFETY: row r of the block, inside dst.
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
    unsafe { gemm_bf16_rows(m, k, n, a.as_ptr(), k, &only, w.as_ptr(), 1, dst.as_mut_ptr(), n) };
    Some(())
}

/// W (`k x n`, both multiples of 32) in the layout `gemm_bf16_rows` reads: column blocks of
/// 32, each its `k / 2` pair rows of 32 pairs one after the other, so that every tile load
/// reads one contiguous run.
pub fn pack_weight_blocks(k: usize, n: usize, w: impl Fn(usize, usize) -> f32) -> Vec<u32> {
    assert!(k.is_multiple_of(TILE_K) && n.is_multiple_of(BLOCK_N));
    let mut blocks = vec![0u32; k / 2 * n];
    for (index, pair) in blocks.iter_mut().enumerate() {
        let (block, p, j) = (index / (k / 2 * BLOCK_N), index / BLOCK_N % (k / 2), index % BLOCK_N);
        let column = block * BLOCK_N + j;
        *pair = self::pair(w(2 * p, column), w(2 * p + 1, column));
    }
    blocks
}

/// One term of [`gemm_bf16_rows`]'s sum: A's rows `row_shift` rows further on, times the
/// `weight_tap`-th block of `k` rows of W (a convolution's kernel tap).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct RowTap {
    pub(crate) row_shift: usize,
    pub(crate) weight_tap: usize,
}

/// `dst = sum over the terms of A_t (m x k) * W_t (k x n)` on the calling thread: for term
/// `RowTap { row_shift, weight_tap }`, A_t is row-major bf16, its row `i` at
/// `a + (i + row_shift) * a_stride` (channels-last activations, each tap a shift of the same
/// rows), and W_t rows `weight_tap * k..(weight_tap + 1) * k` of one `(w_taps * k) x n` matrix
/// as [`pack_weight_blocks`] lays it out (the terms may skip and need not follow W's taps); dst
/// row-major f32 (row stride `dst_stride`). `k` and `n` are multiples of 32. The terms are
/// summed in their order. The sums are stored straight from the tiles in whole 32-row blocks,
/// and read only later: reading a tile's store back at once stalls.
///
/// # Safety
/// [`available`] must be true; every A_t must be readable and dst writable for `m` rounded up
/// to 32 rows (A's rows past `m` may hold anything; dst's get garbage), A_t for `k` values a
/// row, W for `w_taps x k x n` values, dst for `n` values a row.
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn gemm_bf16_rows(
    m: usize,
    k: usize,
    n: usize,
    a: *const u16,
    a_stride: usize,
    taps: &[RowTap],
    w: *const u32,
    w_taps: usize,
    dst: *mut f32,
    dst_stride: usize,
) {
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
            // SAFETY: inside A, W and dst (this function's contract).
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

#[cfg(test)]
mod tests {
    use super::*;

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
                m,
                k,
                n,
                a_bits.as_ptr(),
                k,
                &terms,
                packed.as_ptr(),
                3,
                out.as_mut_ptr(),
                n,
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
                    pairs.as_ptr(),
                    &[0],
                    stride,
                    out.as_mut_ptr(),
                    n,
                )
            };
            out.iter_mut().zip(&c).for_each(|(o, c)| *o += c);
            let want = reference(m, n, k, &a, &b, &c);
            let worst = out.iter().zip(&want).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
            assert!(worst < 1e-4 * (k as f32).sqrt(), "{m}x{n}x{k}: max |diff| {worst}");
        }
    }
}
