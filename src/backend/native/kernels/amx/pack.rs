//! The operands of the AMX products in the layouts the tiles load: the weights as [`PackedA`]
//! (contiguous 16 x 32 tiles), the activations as bf16 pairs (the VNNI order), and the
//! channels-last kernels' weights in column blocks ([`pack_weight_blocks`]).

use super::*;

/// The A operand (`m x k`) in tiles.
pub struct PackedA {
    pub(super) m: usize,
    pub(super) k: usize,
    pub(super) k_blocks: usize,
    pub(super) tiles: Vec<u16>,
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

    pub(super) fn tile(&self, block: usize, k_block: usize, tile: usize) -> *const u16 {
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
