//! Dense 3x3 stride-1 planar f32 convolutions by Winograd's F(2x2, 3x3): 2.25x fewer
//! multiplications than one product per tap ([`super::per_tap`]). The weights are transformed
//! once per layer ([`transform_weights`], `U = G g G^T`, kept in [`super::PackedConv`]); each
//! 2x2 block of outputs reads a 4x4 tile of the zero-padded input (`V = B^T d B`), the 16
//! transformed positions are 16 products `M = U V` (output channels x input channels times
//! input channels x tiles) and the outputs come back as `Y = A^T M A`. Tiles run in blocks
//! (each block's transformed tiles and products stay in L2), blocks in parallel, each block's
//! products single-threaded. Which layers run so: [`super::ConvStrategy::of`];
//! `TRIGRASP_WINOGRAD=off` ([`WINOGRAD_ENV`]) keeps them per tap.
//!
//! The blocks depend only on the map's size, so each batch item (run apart by the caller) runs
//! the very blocks and products it runs alone, and equals it bit for bit. The heads' windows at
//! the peaks ([`super::peak_heads`]) are too small for Winograd and run per tap: they equal the
//! dense maps up to f32 rounding, as before (the tests' 1e-4 tolerance).

use super::gemm::DstBlock;
use super::group::GroupInput;
use super::scratch::{ConvScratch, ThreadScratch};
use super::sgemm::{sgemm, Parallelism};
use super::wide_simd;
use super::{for_each_chunk, for_each_index};
use crate::tensor::Shape;

/// The environment switch: `TRIGRASP_WINOGRAD=off` runs the layers Winograd would take per tap
/// instead (for comparison).
pub const WINOGRAD_ENV: &str = "TRIGRASP_WINOGRAD";

/// Whether Winograd layers are enabled in this process (not `TRIGRASP_WINOGRAD=off`; read once).
pub fn winograd_enabled() -> bool {
    static ENABLED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ENABLED
        .get_or_init(|| !std::env::var(WINOGRAD_ENV).is_ok_and(|v| v.eq_ignore_ascii_case("off")))
}

/// Transformed positions per tile (4 x 4).
const POSITIONS: usize = 16;

/// Tiles per block: the block's transformed input (`16 x in x 64` values, 1.2 MB at 304
/// channels) and products stay in L2 and each product is still 64 columns wide.
const TILE_BLOCK: usize = 64;

/// The weights `weight` (`opg x ipg x 3 x 3`) transformed for F(2x2, 3x3): `U = G g G^T` per
/// output and input channel, laid out as 16 row-major `opg x ipg` matrices, position
/// `xi = 4 a + b` at `xi * opg * ipg`.
pub(super) fn transform_weights(weight: &[f32], opg: usize, ipg: usize) -> Vec<f32> {
    let mut u = vec![0.0f32; POSITIONS * opg * ipg];
    for o in 0..opg {
        for c in 0..ipg {
            let g = &weight[(o * ipg + c) * 9..][..9];
            // t = G g (4 x 3), G = [1 0 0; 1/2 1/2 1/2; 1/2 -1/2 1/2; 0 0 1].
            let mut t = [[0.0f32; 3]; 4];
            for j in 0..3 {
                let (g0, g1, g2) = (g[j], g[3 + j], g[6 + j]);
                t[0][j] = g0;
                t[1][j] = 0.5 * (g0 + g1 + g2);
                t[2][j] = 0.5 * (g0 - g1 + g2);
                t[3][j] = g2;
            }
            for (a, [r0, r1, r2]) in t.into_iter().enumerate() {
                let row = [r0, 0.5 * (r0 + r1 + r2), 0.5 * (r0 - r1 + r2), r2];
                for (b, value) in row.into_iter().enumerate() {
                    u[(a * 4 + b) * opg * ipg + o * ipg + c] = value;
                }
            }
        }
    }
    u
}

/// The tile grid of a layer: the zero-padded input, `tw` tiles across and `th` down.
#[derive(Clone, Copy)]
struct Grid {
    tw: usize,
    th: usize,
    /// The padded input's width (`2 tw + 2`) and plane (`(2 th + 2) wp`).
    wp: usize,
    padded_plane: usize,
}

/// A 3x3, stride-1, dilation-1 convolution of one group by F(2x2, 3x3), accumulating into
/// `dst` (`opg` planes of `os`; the caller seeds them with the bias and residual and applies
/// the activation after, as for [`super::per_tap`]). `u` is [`transform_weights`] of the layer.
pub(super) fn winograd(
    input: GroupInput,
    u: &[f32],
    dst: &mut [f32],
    scratch: &mut ConvScratch,
    threads: usize,
) {
    let GroupInput { is, os, spec, .. } = input;
    let (py, px) = spec.padding;
    let (ipg, opg) = (spec.in_per_group(), spec.out_per_group());
    assert!(spec.kernel == (3, 3) && spec.stride == (1, 1) && spec.dilation == (1, 1));
    assert!(u.len() == POSITIONS * opg * ipg && dst.len() >= opg * os.h * os.w);
    let (th, tw) = (os.h.div_ceil(2), os.w.div_ceil(2));
    // Tiles of the last row and column may reach past the output: the padded copy is large
    // enough for whole tiles (oh + 2 <= 2 th + 2, and oh + 2 = ih + 2 py).
    let (hp, wp) = (2 * th + 2, 2 * tw + 2);
    let grid = Grid { tw, th, wp, padded_plane: hp * wp };
    // Each plane is zeroed where it is copied (in parallel, while in cache).
    if scratch.padded.len() < ipg * grid.padded_plane {
        scratch.padded.resize(ipg * grid.padded_plane, 0.0);
    }
    let copy_plane = |(ic, plane): (usize, &mut [f32])| {
        split_plane(input.plane(ic), is.w, (py, px), grid, plane);
    };
    let padded = &mut scratch.padded[..ipg * grid.padded_plane];
    for_each_chunk(padded, grid.padded_plane, threads > 1, copy_plane);
    let padded = &*padded;
    let tiles = th * tw;
    let out = DstBlock { ptr: dst.as_mut_ptr(), row_stride: os.h * os.w };
    let run_block = |block: usize| {
        let first = block * TILE_BLOCK;
        let n = TILE_BLOCK.min(tiles - first);
        ThreadScratch::with(|scratch| {
            let mut v = scratch.winograd_tiles.borrow_mut();
            let mut m = scratch.winograd_products.borrow_mut();
            if v.len() < POSITIONS * ipg * n {
                v.resize(POSITIONS * ipg * n, 0.0);
            }
            if m.len() < POSITIONS * opg * n {
                m.resize(POSITIONS * opg * n, 0.0);
            }
            let mut rows = scratch.winograd_rows.borrow_mut();
            if rows.len() < 8 * (tw + 1) {
                rows.resize(8 * (tw + 1), 0.0);
            }
            input_tiles(padded, grid, ipg, (first, n), &mut v, &mut rows);
            for xi in 0..POSITIONS {
                // SAFETY: U's matrix xi is opg x ipg (asserted length), V's ipg x n and M's
                // opg x n lie inside the buffers just sized; M is this thread's own.
                unsafe {
                    sgemm(
                        opg,
                        n,
                        ipg,
                        m[xi * opg * n..].as_mut_ptr(),
                        1,
                        n as isize,
                        false,
                        u[xi * opg * ipg..].as_ptr(),
                        1,
                        ipg as isize,
                        v[xi * ipg * n..].as_ptr(),
                        1,
                        n as isize,
                        0.0,
                        1.0,
                        Parallelism::None,
                    )
                };
            }
            // SAFETY: the block's tiles cover output pixels no other block touches (each block
            // index runs once), inside dst's opg planes (asserted).
            unsafe { output_tiles(&m, grid, os, opg, first, n, out) };
        })
    };
    let blocks = tiles.div_ceil(TILE_BLOCK);
    for_each_index(blocks, threads > 1, run_block);
}

/// The tile row, first tile column and length of the run of tiles from block position `j` on
/// (tiles `first..first + n`) that share a tile row.
#[inline(always)]
fn run_at(grid: Grid, first: usize, j: usize, n: usize) -> (usize, usize, usize) {
    let t = first + j;
    let (ty, tx0) = (t / grid.tw, t % grid.tw);
    debug_assert!(ty < grid.th);
    (ty, tx0, (grid.tw - tx0).min(n - j))
}

wide_simd! {
    /// Copies one input plane (`width` wide) into its zero-padded plane of `grid`, offset by
    /// `padding` (rows, columns), each padded row split into its even columns (`tw + 1`), then
    /// its odd ones: a tile's four columns are then two runs of each.
    fn split_plane(src: &[f32], width: usize, padding: (usize, usize), grid: Grid, plane: &mut [f32]) => split_plane_inline
}

#[inline(always)]
fn split_plane_inline(
    src: &[f32],
    width: usize,
    (py, px): (usize, usize),
    grid: Grid,
    plane: &mut [f32],
) {
    let (wp, half) = (grid.wp, grid.tw + 1);
    plane.fill(0.0);
    for (y, row) in src.chunks(width).enumerate() {
        let (even, odd) = plane[(y + py) * wp..][..wp].split_at_mut(half);
        // Column x + px of the padded row; an odd padding starts with an odd column.
        let lead = px % 2;
        if lead == 1 {
            odd[px / 2] = row[0];
        }
        let start = (px + lead) / 2;
        let pairs = row[lead..].chunks_exact(2);
        let last = pairs.remainder();
        let count = pairs.len();
        for ((pair, e), o) in
            pairs.zip(&mut even[start..start + count]).zip(&mut odd[start..start + count])
        {
            (*e, *o) = (pair[0], pair[1]);
        }
        if let [value] = last {
            even[start + count] = *value;
        }
    }
}

wide_simd! {
    /// `V = B^T d B` of tiles `first..first + n` into `v` (16 row-major `ipg x n` matrices);
    /// `rows` holds a run's column-transformed rows (8 (tw + 1) values at least).
    fn input_tiles(padded: &[f32], grid: Grid, ipg: usize, block: (usize, usize), v: &mut [f32], rows: &mut [f32]) => input_tiles_inline
}

#[inline(always)]
fn input_tiles_inline(
    padded: &[f32],
    grid: Grid,
    ipg: usize,
    (first, n): (usize, usize),
    v: &mut [f32],
    rows: &mut [f32],
) {
    let (wp, half) = (grid.wp, grid.tw + 1);
    let stride = ipg * n;
    for c in 0..ipg {
        let plane = &padded[c * grid.padded_plane..][..grid.padded_plane];
        let mut j = 0;
        while j < n {
            let (ty, tx0, run) = run_at(grid, first, j, n);
            // Tile tx reads columns 2 tx .. 2 tx + 3 of its four rows: even[tx], odd[tx],
            // even[tx + 1], odd[tx + 1]. First e = B^T d down the columns, B^T = [1 0 -1 0;
            // 0 1 1 0; 0 -1 1 0; 0 1 0 -1], on the run's even and odd columns (`run + 1` each).
            let len = run + 1;
            for side in 0..2 {
                let d = |r: usize| &plane[(2 * ty + r) * wp + side * half + tx0..][..len];
                let e = &mut rows[side * 4 * len..][..4 * len];
                let (e01, e23) = e.split_at_mut(2 * len);
                let ((e0, e1), (e2, e3)) = (e01.split_at_mut(len), e23.split_at_mut(len));
                column_transform([d(0), d(1), d(2), d(3)], [e0, e1, e2, e3]);
            }
            // Then e B across each row a of e: V[a][0..4] of the run's tiles.
            let (even, odd) = rows[..8 * len].split_at(4 * len);
            let at = c * n + j;
            for (a, group) in v.chunks_mut(4 * stride).take(4).enumerate() {
                let mut out = group.chunks_mut(stride).map(|p| &mut p[at..at + run]);
                let mut next = || out.next().expect("four positions per row of V");
                let v = [next(), next(), next(), next()];
                row_transform(&even[a * len..][..len], &odd[a * len..][..len], v);
            }
            j += run;
        }
    }
}

/// `e = B^T d` elementwise over four rows `d`: `d0 - d2, d1 + d2, d2 - d1, d1 - d3`.
#[inline(always)]
fn column_transform([d0, d1, d2, d3]: [&[f32]; 4], [e0, e1, e2, e3]: [&mut [f32]; 4]) {
    e0.iter_mut().zip(d0).zip(d2).for_each(|((e, a), b)| *e = a - b);
    e1.iter_mut().zip(d1).zip(d2).for_each(|((e, a), b)| *e = a + b);
    e2.iter_mut().zip(d2).zip(d1).for_each(|((e, a), b)| *e = a - b);
    e3.iter_mut().zip(d1).zip(d3).for_each(|((e, a), b)| *e = a - b);
}

/// `e B` of a row of tiles from its even and odd columns (`run + 1` each): tile k's four
/// columns are `even[k], odd[k], even[k + 1], odd[k + 1]`, and `v0..v3` get
/// `c0 - c2, c1 + c2, c2 - c1, c1 - c3`.
#[inline(always)]
fn row_transform(even: &[f32], odd: &[f32], [v0, v1, v2, v3]: [&mut [f32]; 4]) {
    let run = v0.len();
    let (e0, e1, o0, o1) = (&even[..run], &even[1..=run], &odd[..run], &odd[1..=run]);
    v0.iter_mut().zip(e0).zip(e1).for_each(|((v, a), b)| *v = a - b);
    v1.iter_mut().zip(o0).zip(e1).for_each(|((v, a), b)| *v = a + b);
    v2.iter_mut().zip(e1).zip(o0).for_each(|((v, a), b)| *v = a - b);
    v3.iter_mut().zip(o0).zip(o1).for_each(|((v, a), b)| *v = a - b);
}

/// `Y = A^T M A` of tiles `first..first + n` (`m`: 16 row-major `opg x n` matrices) added onto
/// the output planes at `out` (`out.row_stride` values each); outputs past the map are dropped.
///
/// # Safety
/// `out` must be valid for the `opg` planes of `os` and no other thread may touch these tiles'
/// output pixels meanwhile.
#[allow(clippy::too_many_arguments)]
unsafe fn output_tiles(
    m: &[f32],
    grid: Grid,
    os: Shape,
    opg: usize,
    first: usize,
    n: usize,
    out: DstBlock,
) {
    let stride = opg * n;
    for o in 0..opg {
        let mut j = 0;
        while j < n {
            let (ty, tx0, run) = run_at(grid, first, j, n);
            let at = o * n + j;
            let mm: [&[f32]; POSITIONS] = std::array::from_fn(|xi| &m[xi * stride + at..][..run]);
            // The tiles whose two columns both lie inside the map (the last of a row may not).
            let whole = run - usize::from(tx0 + run == grid.tw && os.w % 2 == 1);
            let (oy, ox) = (2 * ty, 2 * tx0);
            let rows = if oy + 1 < os.h { 2 } else { 1 };
            let width = (2 * run).min(os.w - ox);
            // SAFETY: rows oy (and oy + 1 when inside) of plane o, columns ox..ox + width: inside
            // the plane, the pixels of these tiles only, which this task alone writes.
            let dst: [&mut [f32]; 2] = std::array::from_fn(|r| unsafe {
                let start = o * out.row_stride + (oy + r.min(rows - 1)) * os.w + ox;
                std::slice::from_raw_parts_mut(out.ptr.add(start), if r < rows { width } else { 0 })
            });
            let [top, bottom] = dst;
            add_tiles(&mm, whole, top, bottom);
            j += run;
        }
    }
}

wide_simd! {
    /// Adds `Y = A^T M A` of a run of tiles (`mm`: their 16 positions, a run each) onto the
    /// output rows `top` and `bottom` (empty past the map's last row), two columns a tile; the
    /// tiles past `whole` (at most one) have their first column only.
    fn add_tiles(mm: &[&[f32]; POSITIONS], whole: usize, top: &mut [f32], bottom: &mut [f32]) => add_tiles_inline
}

#[inline(always)]
fn add_tiles_inline(mm: &[&[f32]; POSITIONS], whole: usize, top: &mut [f32], bottom: &mut [f32]) {
    // A^T = [1 1 1 0; 0 1 -1 -1]: across first (s0, s1 per row of M), then down.
    let tile = |k: usize| {
        let s0: [f32; 4] =
            std::array::from_fn(|r| mm[4 * r][k] + mm[4 * r + 1][k] + mm[4 * r + 2][k]);
        let s1: [f32; 4] =
            std::array::from_fn(|r| mm[4 * r + 1][k] - mm[4 * r + 2][k] - mm[4 * r + 3][k]);
        [
            [s0[0] + s0[1] + s0[2], s1[0] + s1[1] + s1[2]],
            [s0[1] - s0[2] - s0[3], s1[1] - s1[2] - s1[3]],
        ]
    };
    let run = mm[0].len();
    if !bottom.is_empty() {
        let (top, bottom) = (&mut top[..2 * whole], &mut bottom[..2 * whole]);
        for (k, (t, b)) in top.chunks_exact_mut(2).zip(bottom.chunks_exact_mut(2)).enumerate() {
            let y = tile(k);
            t[0] += y[0][0];
            t[1] += y[0][1];
            b[0] += y[1][0];
            b[1] += y[1][1];
        }
    } else {
        for (k, t) in top[..2 * whole].chunks_exact_mut(2).enumerate() {
            let y = tile(k);
            t[0] += y[0][0];
            t[1] += y[0][1];
        }
    }
    if whole < run {
        let y = tile(whole);
        top[2 * whole] += y[0][0];
        if let Some(b) = bottom.get_mut(2 * whole) {
            *b += y[1][0];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::native::epilogue::Finish;
    use crate::backend::reference::conv2d::conv2d_cpu_into;
    use crate::ops::conv2d::{Conv2dSpec, Conv2dWeights};
    use crate::ops::{Activation, ChannelOffset};
    use crate::tensor::Tensor;

    /// A deterministic value in [-1, 1) for index `i` of stream `seed`.
    fn noise(seed: u64, i: usize) -> f32 {
        let mut x = (i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ seed.wrapping_mul(0xD1B5_4A32_D192_ED03);
        x ^= x >> 29;
        x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        x ^= x >> 32;
        (x >> 40) as f32 / (1u64 << 23) as f32 - 1.0
    }

    fn tensor(shape: Shape, seed: u64) -> Tensor {
        Tensor::from_vec(shape, (0..shape.len()).map(|i| noise(seed, i)).collect()).unwrap()
    }

    /// Runs `spec` on `input` by Winograd into channels `offset..` of an output of `out_c`
    /// channels, finished as `conv2d_native_into` finishes it, next to the reference.
    fn both(
        spec: &Conv2dSpec,
        input: Shape,
        residual: bool,
        (offset, out_c): (usize, usize),
        threads: usize,
    ) -> (Tensor, Tensor) {
        let seed = (input.c * 131 + input.h * 17 + input.w) as u64;
        let image = tensor(input, seed);
        let weights = Conv2dWeights {
            weight: tensor(Shape::new(spec.out_channels, spec.in_channels, 3, 3), seed + 1)
                .data()
                .to_vec(),
            bias: tensor(Shape::new(1, 1, 1, spec.out_channels), seed + 2).data().to_vec(),
        };
        let os = spec.output_shape(input).unwrap();
        let residual = residual.then(|| tensor(os, seed + 3));
        let total = Shape::new(input.n, out_c, os.h, os.w);
        let prefill = tensor(total, seed + 4);
        let mut expected = prefill.clone();
        conv2d_cpu_into(
            &image,
            &weights,
            spec,
            residual.as_ref(),
            &mut expected,
            ChannelOffset(offset),
        )
        .unwrap();
        let mut got = prefill;
        let u = transform_weights(&weights.weight, spec.out_channels, spec.in_channels);
        let mut scratch = ConvScratch::default();
        let plane = os.h * os.w;
        for item in 0..input.n {
            let one = &image.data()[item * input.c * input.h * input.w..];
            let start = total.index(item, offset, 0, 0);
            let dst = &mut got.data_mut()[start..start + os.c * plane];
            let residual =
                residual.as_ref().map(|r| &r.data()[item * os.c * plane..][..os.c * plane]);
            let finish =
                Finish { bias: &weights.bias, residual, plane, activation: spec.activation };
            finish.seed(dst);
            let group = GroupInput { image: one, is: input, os, spec, first_channel: 0 };
            winograd(group, &u, dst, &mut scratch, threads);
            finish.activate(dst);
        }
        (got, expected)
    }

    fn assert_near(what: &str, got: &Tensor, want: &Tensor) {
        assert_eq!(got.shape(), want.shape(), "{what}");
        let scale = want.data().iter().fold(1.0f32, |s, v| s.max(v.abs()));
        let worst =
            got.data().iter().zip(want.data()).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(worst <= 1e-5 * scale, "{what}: differs by {worst} (scale {scale})");
    }

    #[test]
    fn transformed_weights_of_a_unit_tap_are_its_g_columns() {
        // g = 1 at the centre tap only: U = G e1 e1^T G^T = outer product of G's middle column.
        let mut g = [0.0f32; 9];
        g[4] = 1.0;
        let u = transform_weights(&g, 1, 1);
        let column = [0.0, 0.5, -0.5, 0.0];
        for a in 0..4 {
            for b in 0..4 {
                assert_eq!(u[a * 4 + b], column[a] * column[b], "U[{a}][{b}]");
            }
        }
    }

    #[test]
    fn winograd_equals_the_direct_convolution() {
        let cases = [
            // 1 tile, 2x2 output.
            (Conv2dSpec::new(3, 4, 3).padding(1), Shape::new(1, 3, 2, 2), false),
            // Odd sizes: the last tile row and column partial (1x1 output; 3 tiles across).
            (Conv2dSpec::new(5, 3, 3).padding(1), Shape::new(1, 5, 1, 5), false),
            (Conv2dSpec::new(7, 9, 3).padding(1), Shape::new(1, 7, 3, 6), true),
            // No padding, odd and even: 5x4 output.
            (Conv2dSpec::new(6, 5, 3), Shape::new(1, 6, 7, 6), false),
            // A wide map (101 tiles across): blocks that end mid-row.
            (Conv2dSpec::new(5, 3, 3).padding(1), Shape::new(1, 5, 3, 201), true),
            // Several blocks of tiles with a partial last one, two images.
            (
                Conv2dSpec::new(33, 17, 3).padding(1).activation(Activation::Relu),
                Shape::new(2, 33, 19, 23),
                true,
            ),
            (
                Conv2dSpec::new(10, 19, 3).padding(1).activation(Activation::Relu6),
                Shape::new(1, 10, 24, 31),
                false,
            ),
        ];
        for (spec, input, residual) in cases {
            for threads in [1, 2] {
                for (offset, extra) in [(0, 0), (2, 3)] {
                    let (got, want) =
                        both(&spec, input, residual, (offset, spec.out_channels + extra), threads);
                    assert_near(
                        &format!("{spec:?} on {input}, offset {offset}, {threads} threads"),
                        &got,
                        &want,
                    );
                }
            }
        }
    }

    #[test]
    fn a_batch_item_equals_the_item_alone_bit_for_bit() {
        // A 2-image batch on 2 threads: each image's outputs equal the image run alone on one
        // thread bit for bit (7 blocks of tiles, the last partial).
        let spec = Conv2dSpec::new(9, 8, 3).padding(1);
        let input = Shape::new(2, 9, 21, 27);
        let (batch, _) = both(&spec, input, false, (0, 8), 2);
        for item in 0..2 {
            let alone = Shape::new(1, 9, 21, 27);
            let seed = (input.c * 131 + input.h * 17 + input.w) as u64;
            let image = tensor(input, seed);
            let one = Tensor::from_vec(
                alone,
                image.data()[item * alone.len()..(item + 1) * alone.len()].to_vec(),
            )
            .unwrap();
            let weights = tensor(Shape::new(8, 9, 3, 3), seed + 1);
            let u = transform_weights(weights.data(), 8, 9);
            let os = spec.output_shape(alone).unwrap();
            let mut dst = vec![0.0f32; os.len()];
            let group =
                GroupInput { image: one.data(), is: alone, os, spec: &spec, first_channel: 0 };
            winograd(group, &u, &mut dst, &mut ConvScratch::default(), 1);
            let bias = tensor(Shape::new(1, 1, 1, 8), seed + 2);
            let want = &batch.data()[item * os.len()..(item + 1) * os.len()];
            let plane = os.h * os.w;
            for (i, (&got, &want)) in dst.iter().zip(want).enumerate() {
                assert_eq!(got + bias.data()[i / plane], want, "item {item}, value {i}");
            }
        }
    }
}
