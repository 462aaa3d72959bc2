//! Dense stride-1 planar convolutions as one GEMM per kernel tap over a zero-padded copy of
//! the input, no im2col: in f32 through the `gemm` crate ([`per_tap`], accumulating) and on AMX
//! tiles ([`per_tap_bf16`], every tap summed in the tiles, finished). Which layers run so:
//! [`crate::backend::native::ConvStrategy::of`].

use crate::backend::native::for_each_chunk;
use crate::backend::native::kernels::amx::{self, PackedA, PairsB};
use crate::backend::native::kernels::epilogue::Finish;
use crate::backend::native::kernels::gemm::gemm_accumulate;
use crate::backend::native::kernels::group::GroupInput;
use crate::backend::native::kernels::operands::{DstBlock, GemmShape, Matrix, MatrixMut};
use crate::backend::native::runtime::scratch::ConvScratch;
use crate::tensor::Shape;

/// Grid positions per chunk of the per-tap path (chunks run in parallel).
const TAP_CHUNK: usize = 512;

/// A stride-1 convolution of one group as one GEMM per kernel tap, accumulating into `dst`
/// (`opg` planes). The input is copied once into a zero-padded buffer of width `wp`; output
/// pixel (oy, ox) is then position `q = oy * wp + ox` of a grid as wide as the padded input, and
/// tap (ky, kx) reads every input channel at `q + ky * dy * wp + kx * dx`: a plain strided matrix,
/// so no im2col is written. Grid positions past the output width are computed and dropped.
/// `tap_weights` holds one row-major `opg x ipg` matrix per tap ([`crate::backend::native::PackedConv`]'s
/// `f32_taps`).
pub(crate) fn per_tap(
    input: GroupInput,
    tap_weights: &[f32],
    dst: &mut [f32],
    scratch: &mut ConvScratch,
    threads: usize,
) {
    let GroupInput { is, os, spec, .. } = input;
    let (kh, kw) = spec.kernel;
    let (py, px) = spec.padding;
    let (dy, dx) = spec.dilation;
    let (ipg, opg) = (spec.in_per_group(), spec.out_per_group());
    let (hp, wp) = (is.h + 2 * py, is.w + 2 * px);
    let padded_plane = hp * wp;
    // Slack past the last plane: the rightmost taps of the last grid row read up to there.
    let padded_len = ipg * padded_plane + (kw - 1) * dx;
    scratch.padded.clear();
    scratch.padded.resize(padded_len, 0.0);
    for (ic, plane) in scratch.padded[..ipg * padded_plane].chunks_mut(padded_plane).enumerate() {
        for (y, row) in input.plane(ic).chunks(is.w).enumerate() {
            plane[(y + py) * wp + px..][..is.w].copy_from_slice(row);
        }
    }
    let taps = kh * kw;
    let grid = os.h * wp;
    // Chunks run in parallel, each with its own tile and single-threaded GEMMs: a 64 x 512 x 304
    // product is too small to share between threads (the crate's own threading costs more than
    // it saves there).
    if scratch.tile.len() < opg * grid {
        scratch.tile.resize(opg * grid, 0.0);
    }
    let padded = &scratch.padded;
    let tap_chunk = |(index, tile): (usize, &mut [f32])| {
        let start = index * TAP_CHUNK;
        let n = tile.len() / opg;
        tile.fill(0.0);
        for tap in 0..taps {
            let (ky, kx) = (tap / kw, tap % kw);
            let rhs = &padded[start + ky * dy * wp + kx * dx..];
            gemm_accumulate(
                GemmShape { m: opg, n, k: ipg },
                MatrixMut { values: tile, row_stride: n },
                Matrix::rows(&tap_weights[tap * opg * ipg..], ipg),
                Matrix::rows(rhs, padded_plane),
                1,
            );
        }
    };
    let tiles = &mut scratch.tile[..opg * grid];
    for_each_chunk(tiles, opg * TAP_CHUNK, threads > 1, tap_chunk);
    scatter_grid_tiles(tiles, opg, os, wp, dst, |_, _, sums, out| {
        out.iter_mut().zip(sums).for_each(|(d, s)| *d += s)
    });
}

/// Hands each run of the per-tap tiles (chunks of [`TAP_CHUNK`] grid positions, `opg` rows
/// each, grid rows `wp` wide) that lands inside the output to `emit(plane, first pixel, sums,
/// output run)`; grid positions past the output width are dropped.
fn scatter_grid_tiles(
    tiles: &[f32],
    opg: usize,
    os: Shape,
    wp: usize,
    dst: &mut [f32],
    mut emit: impl FnMut(usize, usize, &[f32], &mut [f32]),
) {
    let plane = os.h * os.w;
    for (index, tile) in tiles.chunks(opg * TAP_CHUNK).enumerate() {
        let start = index * TAP_CHUNK;
        let n = tile.len() / opg;
        for (o, sums) in tile.chunks(n).enumerate() {
            let out = &mut dst[o * plane..(o + 1) * plane];
            let mut q = start;
            while q < start + n {
                let (oy, ox) = (q / wp, q % wp);
                if ox >= os.w {
                    q = (oy + 1) * wp;
                    continue;
                }
                let run = (os.w - ox).min(start + n - q);
                let first = oy * os.w + ox;
                emit(o, first, &sums[q - start..][..run], &mut out[first..first + run]);
                q += run;
            }
        }
    }
}

/// [`per_tap`] on AMX tiles, writing finished values: the padded input is written once as bf16
/// pairs and every tap's product is summed in the tiles before they are stored.
pub(crate) fn per_tap_bf16(
    input: GroupInput,
    taps: &[PackedA],
    dst: &mut [f32],
    finish: &Finish,
    scratch: &mut ConvScratch,
    threads: usize,
) {
    let GroupInput { is, os, spec, first_channel, .. } = input;
    let (kh, kw) = spec.kernel;
    let (py, px) = spec.padding;
    let (dy, dx) = spec.dilation;
    let (ipg, opg) = (spec.in_per_group(), spec.out_per_group());
    let first_out = first_channel / ipg * opg;
    let wp = is.w + 2 * px;
    let padded_plane = (is.h + 2 * py) * wp;
    // Slack: the rightmost taps of the last grid row and the last block's padding columns.
    let row_stride = padded_plane + (kw - 1) * dx + amx::BLOCK_N;
    let rows = amx::pair_rows(ipg);
    let ConvScratch { pairs, tap_offsets, tile, .. } = scratch;
    if pairs.len() < rows * row_stride {
        pairs.resize(rows * row_stride, 0);
    }
    let pair_row = |(p, out): (usize, &mut [u32])| {
        out.fill(0);
        if 2 * p >= ipg {
            return;
        }
        let (low, high) = (input.plane(2 * p), (2 * p + 1 < ipg).then(|| input.plane(2 * p + 1)));
        for y in 0..is.h {
            let row = (y * is.w)..(y + 1) * is.w;
            amx::pair_slices(
                &low[row.clone()],
                high.map(|h| &h[row]),
                &mut out[(y + py) * wp + px..][..is.w],
            );
        }
    };
    for_each_chunk(&mut pairs[..rows * row_stride], row_stride, threads > 1, pair_row);
    tap_offsets.clear();
    tap_offsets.extend((0..kh * kw).map(|t| (t / kw) * dy * wp + (t % kw) * dx));
    let grid = os.h * wp;
    if tile.len() < opg * grid {
        tile.resize(opg * grid, 0.0);
    }
    let (pairs, tap_offsets) = (&pairs[..], &tap_offsets[..]);
    let tap_chunk = |(index, tile): (usize, &mut [f32])| {
        let n = tile.len() / opg;
        // SAFETY: AMX is available (the caller's check); every tap's B (PairsB's ptr plus each
        // of its offsets) lies inside `pairs` (row_stride covers the largest offset plus a
        // padded block); the DstBlock is this task's tile.
        unsafe {
            amx::gemm_bf16(
                opg,
                n,
                taps,
                PairsB {
                    ptr: pairs[index * TAP_CHUNK..].as_ptr(),
                    offsets: tap_offsets,
                    row_stride,
                },
                DstBlock { ptr: tile.as_mut_ptr(), row_stride: n },
            )
        }
    };
    let tiles = &mut tile[..opg * grid];
    for_each_chunk(tiles, opg * TAP_CHUNK, threads > 1, tap_chunk);
    scatter_grid_tiles(tiles, opg, os, wp, dst, |o, first, sums, out| {
        out.copy_from_slice(sums);
        finish.apply(first_out + o, first, out);
    });
}
