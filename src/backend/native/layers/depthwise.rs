//! Depthwise planar convolution, computed directly: each plane copied into a zero-padded
//! buffer (its columns in stride phases), then every tap summed as one contiguous run, the 3x3
//! case in a single pass. The fused blocks ([`crate::backend::native::layers::block`]) run the same plane kernel on
//! their bands.

use crate::backend::native::kernels::epilogue::Finish;
use crate::backend::native::kernels::simd::{lanes_at, LANES};
use crate::backend::native::runtime::scratch::{PlaneLayout, ThreadScratch};
use crate::backend::native::runtime::team;
use crate::backend::native::wide_simd;
use crate::ops::conv2d::Conv2dSpec;
use crate::tensor::Shape;

/// Output values per depthwise task: fewer channels per task leave rayon's overhead on top.
const DEPTHWISE_TASK: usize = 16384;

/// Depthwise convolution of one image into `out` (channels x plane), finished. Each plane is
/// first copied into a zero-padded buffer whose rows hold the columns in `sx` phases (column
/// `c` at `(c % sx) * phase_width + c / sx`), so every tap of every stride is one contiguous
/// run with no bounds checks.
pub(crate) fn depthwise(
    input: &[f32],
    is: Shape,
    os: Shape,
    spec: &Conv2dSpec,
    weights: &[f32],
    out: &mut [f32],
    finish: &Finish,
) {
    let (kh, kw) = spec.kernel;
    let sx = spec.stride.1;
    let (py, px) = spec.padding;
    let (hp, wp) = (is.h + 2 * py, is.w + 2 * px);
    let phase_width = wp.div_ceil(sx);
    let row_len = sx * phase_width;
    let plane = os.h * os.w;
    let per_task = (DEPTHWISE_TASK / plane).clamp(1, spec.out_channels);
    let layout = PlaneLayout { hp, row_len, phase_width, top: py, left: px, sx, rows: is.h };
    let plane_layer = DepthwisePlane { is, os, spec, layout: &layout };
    team::for_each_chunk_mut(out, plane * per_task, |(task, block)| {
        with_padded_plane(layout, |padded| {
            for (index, dst) in block.chunks_mut(plane).enumerate() {
                let c = task * per_task + index;
                let src = &input[c * is.h * is.w..][..is.h * is.w];
                let w = &weights[c * kh * kw..][..kh * kw];
                depthwise_plane(&plane_layer, src, padded, w, dst);
                finish.apply(c, 0, dst);
            }
        })
    });
}

/// Runs `f` with this thread's padded plane buffer for `layout`: zero outside the rows and
/// columns a plane of the layout is copied into (only those are rewritten per plane, so the
/// border is zeroed only when the layout changes).
pub(crate) fn with_padded_plane<R>(layout: PlaneLayout, f: impl FnOnce(&mut [f32]) -> R) -> R {
    ThreadScratch::with(|scratch| {
        let mut padded = scratch.depthwise_plane.borrow_mut();
        f(padded.for_layout(layout, layout.hp * layout.row_len))
    })
}

/// What every plane of a depthwise layer (or of a fused block's band) shares: the input and
/// output plane sizes (`is`, `os`; their `h x w`), the layer, and the padded plane's layout.
#[derive(Clone, Copy)]
pub(crate) struct DepthwisePlane<'a> {
    /// The input planes' shape (`h x w` of one plane).
    pub(crate) is: Shape,
    /// The output planes' shape (`h x w` of one plane).
    pub(crate) os: Shape,
    /// The layer: kernel, stride, dilation.
    pub(crate) spec: &'a Conv2dSpec,
    /// How a plane lies in the padded buffer.
    pub(crate) layout: &'a PlaneLayout,
}

wide_simd! {
    /// One depthwise plane of `layer`: `src` copied into `padded`'s interior, then every tap
    /// summed into `dst`.
    pub(crate) fn depthwise_plane(layer: &DepthwisePlane<'_>, src: &[f32], padded: &mut [f32], w: &[f32], dst: &mut [f32]) => depthwise_plane_inline
}

#[inline(always)]
fn depthwise_plane_inline(
    layer: &DepthwisePlane<'_>,
    src: &[f32],
    padded: &mut [f32],
    w: &[f32],
    dst: &mut [f32],
) {
    let DepthwisePlane { is, os, spec, layout } = *layer;
    let (kh, kw) = spec.kernel;
    let (sy, sx) = spec.stride;
    let (dy, dx) = spec.dilation;
    let PlaneLayout { row_len, phase_width, top, left, .. } = *layout;
    for (y, src) in src.chunks(is.w).enumerate() {
        let row = &mut padded[(y + top) * row_len..][..row_len];
        copy_row_in_phases(src, left, sx, phase_width, row);
    }
    // Tap (ky, kx) of output row oy reads the run starting at oy * sy * row_len + offset(ky, kx).
    let offset =
        |ky: usize, kx: usize| ky * dy * row_len + (kx * dx % sx) * phase_width + kx * dx / sx;
    if let (3, 3) = (kh, kw) {
        let offsets: [usize; 9] = std::array::from_fn(|t| offset(t / 3, t % 3));
        let w: &[f32; 9] = w.try_into().expect("3x3 weights");
        for (oy, out_row) in dst.chunks_mut(os.w).enumerate() {
            stencil9(out_row, &padded[oy * sy * row_len..], &offsets, w);
        }
        return;
    }
    dst.fill(0.0);
    for (oy, out_row) in dst.chunks_mut(os.w).enumerate() {
        for ky in 0..kh {
            for kx in 0..kw {
                let src = &padded[oy * sy * row_len + offset(ky, kx)..][..os.w];
                let wv = w[ky * kw + kx];
                out_row.iter_mut().zip(src).for_each(|(o, &v)| *o += wv * v);
            }
        }
    }
}

/// One input row into its zero-padded row (`left` zeros first, then `src`), the padded row's
/// columns in `sx` phases: padded column `x` at `(x % sx) * phase_width + x / sx`.
#[inline(always)]
fn copy_row_in_phases(src: &[f32], left: usize, sx: usize, phase_width: usize, row: &mut [f32]) {
    if sx == 1 {
        row[left..left + src.len()].copy_from_slice(src);
    } else if sx == 2 {
        let (even, odd) = row.split_at_mut(phase_width);
        split_pairs(src, left, even, odd);
    } else {
        for (phase, run) in row.chunks_mut(phase_width).enumerate() {
            // Run index j holds padded column j * sx + phase, input column j * sx + phase - left.
            let first = (left.saturating_sub(phase)).div_ceil(sx);
            let end = (left + src.len()).saturating_sub(phase).div_ceil(sx).min(phase_width);
            for (j, slot) in run.iter_mut().enumerate().take(end).skip(first) {
                *slot = src[j * sx + phase - left];
            }
        }
    }
}

/// Splits one input row into the even and odd columns of its zero-padded row (`left` zeros
/// first): padded column `x + left` of input column `x` at `even[(x + left) / 2]` or
/// `odd[(x + left) / 2]`.
#[inline(always)]
fn split_pairs(src: &[f32], left: usize, even: &mut [f32], odd: &mut [f32]) {
    let lead = (left % 2).min(src.len());
    if lead == 1 {
        odd[left / 2] = src[0];
    }
    let start = (left + lead) / 2;
    let pairs = src[lead..].chunks_exact(2);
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

/// `out[i] = sum over taps t of w[t] * src[offsets[t] + i]`, the taps summed in order: one
/// pass with all nine taps per output instead of nine passes over `out`, [`LANES`] outputs at
/// a time. The loop's own vectorising would leave rows shorter than its unrolled width (the
/// 20- and 40-wide maps) scalar; a row's last partial chunk is summed whole into a copy where
/// `src` has the values, else one output at a time, in the same order either way.
#[inline(always)]
fn stencil9(out: &mut [f32], src: &[f32], offsets: &[usize; 9], w: &[f32; 9]) {
    let n = out.len();
    let chunk_at = |i: usize| {
        let mut sum = [0.0f32; LANES];
        for (&offset, &weight) in offsets.iter().zip(w) {
            for (s, &v) in sum.iter_mut().zip(lanes_at(src, offset + i)) {
                *s += weight * v;
            }
        }
        sum
    };
    let whole = n / LANES * LANES;
    for (i, chunk) in (0..whole).step_by(LANES).zip(out.chunks_exact_mut(LANES)) {
        chunk.copy_from_slice(&chunk_at(i));
    }
    if whole == n {
        return;
    }
    let furthest = offsets.iter().max().copied().unwrap_or(0);
    if furthest + whole + LANES <= src.len() {
        out[whole..].copy_from_slice(&chunk_at(whole)[..n - whole]);
        return;
    }
    for (i, o) in out.iter_mut().enumerate().skip(whole) {
        let mut sum = 0.0;
        for t in 0..9 {
            sum += w[t] * src[offsets[t] + i];
        }
        *o = sum;
    }
}
