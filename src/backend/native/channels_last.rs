//! Channels-last bf16 activations and the kernels that read and write them: the network's
//! layout from the stem to the heads' logits on AMX hosts ([`super::Precision::Bf16`]). In the
//! planar f32 layout every bf16 product first repacks its input into tile pairs, and the
//! depthwise rows of small maps vectorise badly; here a pixel's channels are one contiguous
//! run, so
//! - a 1x1 convolution is one AMX product whose A operand is the activations themselves
//!   (pixels x channels, read in place) and whose W is the weights, packed once in contiguous
//!   column blocks ([`amx::pack_weight_blocks`]);
//! - a depthwise convolution vectorises over channels and needs no padded copy of its planes;
//! - a dense stride-1 convolution on a wide map (the heads' 3x3) is one product per kernel
//!   tap over a zero-bordered copy of the input, whose rows for a tap are the output rows
//!   shifted: no im2col at all, the taps summed in the tiles;
//! - another dense convolution (the ASPP's atrous 3x3) gathers each output pixel's taps as
//!   whole channel runs (a pixel-major im2col of plain copies) and multiplies them in one product;
//! - a bilinear resize mixes whole channel runs of four pixels;
//! - a dense convolution with few values per output (the stem: 3 channels x 3 x 3) reads a
//!   planar f32 input through a small pixel-major im2col;
//! - a concatenation is free: producers write their channels at an offset of a wider image.
//!
//! Every layer sums in f32 and rounds its finished outputs (bias, residual and activation
//! applied) to bf16, as PyTorch's bf16 autocast stores them. Channels are padded with zeros to
//! whole tiles; zero weights and biases keep the padding zero from layer to layer.

use std::cell::RefCell;

use rayon::prelude::*;

use super::amx::{self, from_bf16, to_bf16};
use super::conv::per_tap_wastes_little;
use super::for_each_chunk;
use crate::ops::conv2d::{Conv2dSpec, Conv2dWeights};
use crate::ops::resize::{source_taps, ResizeSpec};
use crate::ops::{Activation, OpError};
use crate::tensor::{Shape, Tensor};

/// Channels are stored in whole multiples of this (one AMX tile row of bf16).
pub const CHANNEL_ALIGN: usize = 32;
/// Pixels after the last one that are allocated (and zero): AMX reads rows in 32-row blocks.
const SLACK_PIXELS: usize = 32;
/// The most output pixels per parallel task (a task's f32 sums stay in L2).
const TASK_PIXELS: usize = 256;
/// The most values one output of an im2col layer may sum (the stem's 27, rounded up to tiles).
const IM2COL_MAX_K: usize = 64;
/// The most taps of a channels-last depthwise kernel (3x3).
const MAX_TAPS: usize = 9;

const OP: &str = "conv2d (channels-last)";

/// One image's activations as bf16, channels last: pixel `i` (row-major), channel `c` at
/// `data[i * stride + c]`. Channels `channels..stride` and the slack pixels after the last
/// one hold zeros.
#[derive(Clone, Debug)]
pub struct ChannelsLast {
    height: usize,
    width: usize,
    channels: usize,
    stride: usize,
    data: Vec<u16>,
}

impl ChannelsLast {
    /// All zeros, for an image of `shape` (batch 1).
    pub fn zeros(shape: Shape) -> Self {
        let stride = shape.c.div_ceil(CHANNEL_ALIGN) * CHANNEL_ALIGN;
        Self {
            height: shape.h,
            width: shape.w,
            channels: shape.c,
            stride,
            data: vec![0; (shape.h * shape.w + SLACK_PIXELS) * stride],
        }
    }

    /// The image's shape, as a planar tensor's (`[1, c, h, w]`).
    pub fn shape(&self) -> Shape {
        Shape::new(1, self.channels, self.height, self.width)
    }

    fn pixels(&self) -> usize {
        self.height * self.width
    }

    /// The channels of pixel `(y, x)`, as f32.
    pub fn pixel(&self, y: usize, x: usize) -> impl Iterator<Item = f32> + '_ {
        self.data[(y * self.width + x) * self.stride..][..self.channels]
            .iter()
            .map(|&v| from_bf16(v))
    }

    /// The image of a planar tensor of batch 1, rounded to bf16.
    pub fn from_planar(tensor: &Tensor) -> Result<Self, OpError> {
        let shape = tensor.shape();
        if shape.n != 1 {
            return Err(OpError::Shape {
                op: OP,
                detail: format!("channels-last images hold one batch item, got {shape}"),
            });
        }
        let mut image = Self::zeros(shape);
        let plane = image.pixels();
        for (c, values) in tensor.data().chunks(plane).enumerate() {
            for (i, &v) in values.iter().enumerate() {
                image.data[i * image.stride + c] = to_bf16(v);
            }
        }
        Ok(image)
    }

    /// Writes the image into `out` (planar f32, the same shape).
    pub fn to_planar_into(&self, out: &mut Tensor) -> Result<(), OpError> {
        if out.shape() != self.shape() {
            return Err(OpError::Shape {
                op: OP,
                detail: format!("a {} image cannot fill a {} tensor", self.shape(), out.shape()),
            });
        }
        let plane = self.pixels();
        out.data_mut().par_chunks_mut(plane).enumerate().for_each(|(c, values)| {
            for (i, v) in values.iter_mut().enumerate() {
                *v = from_bf16(self.data[i * self.stride + c]);
            }
        });
        Ok(())
    }
}

/// How a layer runs channels-last.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ChannelsLastKind {
    /// 1x1, stride 1, no padding, one group: one product over a channels-last input.
    Pointwise,
    /// Depthwise, up to 3x3, any stride and dilation, over a channels-last input.
    Depthwise,
    /// Dense (one group), stride 1, on a map the zero border widens little: one product per
    /// tap over a bordered copy of the channels-last input.
    PerTap,
    /// Dense (one group), any kernel, over a channels-last input: the taps' channel runs
    /// gathered per output pixel.
    Dense,
    /// Dense (one group, not 1x1) with at most 64 values per output, over a planar f32 input.
    Im2col,
}

impl ChannelsLastKind {
    /// How `spec` runs channels-last on an input of shape `input`, channels-last
    /// (`input_channels_last`) or planar, if it does.
    pub fn of(spec: &Conv2dSpec, input: Shape, input_channels_last: bool) -> Option<Self> {
        let (kh, kw) = spec.kernel;
        let pointwise = (kh, kw) == (1, 1) && spec.stride == (1, 1) && spec.padding == (0, 0);
        let little_waste =
            spec.output_shape(input).is_ok_and(|out| per_tap_wastes_little(spec, input.w, out.w));
        match (input_channels_last, spec.is_depthwise(), spec.groups == 1) {
            (true, true, _) => (kh * kw <= MAX_TAPS).then_some(Self::Depthwise),
            (true, false, true) if pointwise => Some(Self::Pointwise),
            (true, false, true) if little_waste => Some(Self::PerTap),
            (true, false, true) => Some(Self::Dense),
            // A planar 1x1 input is better multiplied where it is (im2col would only copy it).
            (false, false, true) if !pointwise => {
                (spec.in_channels * kh * kw <= IM2COL_MAX_K).then_some(Self::Im2col)
            }
            _ => None,
        }
    }
}

/// A layer's weights in the channels-last kernels' layouts, with its bias, padded to whole
/// tiles of output channels.
pub struct LayerWeights {
    kind: ChannelsLastKind,
    /// Products: the `k x stride` weight matrix as [`amx::pack_weight_blocks`] lays it out.
    /// Depthwise: empty.
    pairs: Vec<u32>,
    /// Rows of the product (values summed per output, padded to whole tiles; for the per-tap
    /// products all taps' rows, the input's stride each).
    k: usize,
    /// Depthwise: weight of tap `t`, channel `c` at `taps[t * stride + c]`.
    taps: Vec<f32>,
    bias: Vec<f32>,
    stride: usize,
}

impl LayerWeights {
    /// Packs `weights` of a layer `spec` to run as `kind` (what [`ChannelsLastKind::of`] gives).
    pub fn new(spec: &Conv2dSpec, weights: &Conv2dWeights, kind: ChannelsLastKind) -> Self {
        let stride = spec.out_channels.div_ceil(CHANNEL_ALIGN) * CHANNEL_ALIGN;
        let mut bias = weights.bias.clone();
        bias.resize(stride, 0.0);
        let taps_per_channel = spec.kernel.0 * spec.kernel.1;
        let (mut pairs, mut k, mut taps) = (Vec::new(), 0, Vec::new());
        if kind == ChannelsLastKind::Depthwise {
            taps = vec![0.0; taps_per_channel * stride];
            for (c, w) in weights.weight.chunks(taps_per_channel).enumerate() {
                w.iter().enumerate().for_each(|(t, &v)| taps[t * stride + c] = v);
            }
        } else {
            let sums = spec.in_channels * taps_per_channel;
            // The product row of input channel ic, tap t: tap-major, each tap as wide as the
            // input's stride, for the gathered runs and the per-tap products; the planar im2col
            // is channel-major.
            let in_stride = spec.in_channels.div_ceil(CHANNEL_ALIGN) * CHANNEL_ALIGN;
            let (rows_used, row_of): (usize, &dyn Fn(usize, usize) -> usize) = match kind {
                ChannelsLastKind::Dense | ChannelsLastKind::PerTap => {
                    (taps_per_channel * in_stride, &|ic, t| t * in_stride + ic)
                }
                _ => (sums, &|ic, t| ic * taps_per_channel + t),
            };
            k = rows_used.div_ceil(CHANNEL_ALIGN) * CHANNEL_ALIGN;
            // W row kk (one summed value) across the output channels, zero past both ends.
            let mut rows = vec![0.0f32; k * stride];
            for (oc, w) in weights.weight.chunks(sums).enumerate() {
                w.iter().enumerate().for_each(|(i, &v)| {
                    rows[row_of(i / taps_per_channel, i % taps_per_channel) * stride + oc] = v
                });
            }
            pairs = amx::pack_weight_blocks(k, stride, |kk, oc| rows[kk * stride + oc]);
        }
        Self { kind, pairs, k, taps, bias, stride }
    }
}

/// A channels-last layer's input: a channels-last image (1x1 and depthwise) or a planar f32
/// tensor of batch 1 (im2col).
#[derive(Clone, Copy)]
pub enum ConvInput<'a> {
    /// Channels-last bf16.
    ChannelsLast(&'a ChannelsLast),
    /// Planar f32.
    Planar(&'a Tensor),
}

/// Whether `channels` channels written from channel `offset` on fit an image of `total`
/// channels without touching another writer's: whole tiles, or the last ones.
pub fn fits_at_offset(offset: usize, channels: usize, total: usize) -> bool {
    offset.is_multiple_of(CHANNEL_ALIGN)
        && offset + channels <= total
        && (channels.is_multiple_of(CHANNEL_ALIGN) || offset + channels == total)
}

/// Runs layer `spec` (weights packed by [`LayerWeights::new`]) on `input` into channels
/// `offset..` of `out` (see [`fits_at_offset`]), plus `residual` before the activation, on
/// `threads` threads.
#[allow(clippy::too_many_arguments)]
pub fn conv(
    input: ConvInput,
    spec: &Conv2dSpec,
    weights: &LayerWeights,
    residual: Option<&ChannelsLast>,
    out: &mut ChannelsLast,
    offset: usize,
    threads: usize,
) -> Result<(), OpError> {
    check_amx()?;
    let (input_shape, input_channels_last) = match input {
        ConvInput::ChannelsLast(image) => (image.shape(), true),
        ConvInput::Planar(tensor) => (tensor.shape(), false),
    };
    let expected = spec.output_shape(input_shape)?;
    let kind_fits =
        ChannelsLastKind::of(spec, input_shape, input_channels_last) == Some(weights.kind);
    let os = out.shape();
    let place_fits =
        (os.h, os.w) == (expected.h, expected.w) && fits_at_offset(offset, expected.c, os.c);
    if !kind_fits || !place_fits || residual.is_some_and(|r| r.shape() != expected) {
        return Err(OpError::Shape {
            op: OP,
            detail: format!("a {:?} layer cannot take {input_shape} to channels {offset}.. of {os} (it makes {expected})", weights.kind),
        });
    }
    if let ConvInput::Planar(tensor) = input {
        return PLANAR_BF16.with(|cell| {
            let mut planar = cell.borrow_mut();
            planar.clear();
            planar.extend(tensor.data().iter().map(|&v| to_bf16(v)));
            let layer = Layer {
                spec,
                weights,
                residual,
                out_width: out.width,
                out_stride: out.stride,
                offset,
                planar_bf16: &planar,
            };
            run_tasks(&layer, input, out, threads);
            Ok(())
        });
    }
    let layer = Layer {
        spec,
        weights,
        residual,
        out_width: out.width,
        out_stride: out.stride,
        offset,
        planar_bf16: &[],
    };
    if let (ChannelsLastKind::PerTap, ConvInput::ChannelsLast(image)) = (weights.kind, input) {
        return BORDERED.with(|cell| {
            let mut bordered = cell.borrow_mut();
            let grid = Grid::new(spec, image, &mut bordered);
            per_tap(&layer, &grid, out, threads);
            Ok(())
        });
    }
    run_tasks(&layer, input, out, threads);
    Ok(())
}

thread_local! {
    /// The calling thread's bf16 copy of an im2col layer's planar input.
    static PLANAR_BF16: RefCell<Vec<u16>> = const { RefCell::new(Vec::new()) };
}

/// Runs a checked layer (not per tap) in tasks of output pixels, two per thread at least, in
/// whole tile blocks.
fn run_tasks(layer: &Layer, input: ConvInput, out: &mut ChannelsLast, threads: usize) {
    let pixels = out.pixels();
    let stride = out.stride;
    let task_pixels =
        pixels.div_ceil(2 * threads.max(1)).div_ceil(32).clamp(1, TASK_PIXELS / 32) * 32;
    let task = |(index, chunk): (usize, &mut [u16])| {
        // SAFETY: AMX (and so AVX-512) checked by the caller; the operands were checked against the spec.
        unsafe { run_task(layer, input, index * task_pixels, chunk) }
    };
    for_each_chunk(&mut out.data[..pixels * stride], task_pixels * stride, threads > 1, task);
}

fn check_amx() -> Result<(), OpError> {
    match amx::available() {
        true => Ok(()),
        false => Err(OpError::Spec {
            op: OP,
            detail: "channels-last layers run on AMX tiles, which this CPU lacks".into(),
        }),
    }
}

/// Copies the per-channel `values` (`[1, c, 1, 1]`, planar) to every pixel of channels
/// `offset..` of `out` (see [`fits_at_offset`]), rounded to bf16.
pub fn broadcast(values: &Tensor, out: &mut ChannelsLast, offset: usize) -> Result<(), OpError> {
    check_amx()?;
    let vs = values.shape();
    if (vs.n, vs.h, vs.w) != (1, 1, 1) || !fits_at_offset(offset, vs.c, out.channels) {
        return Err(OpError::Shape {
            op: OP,
            detail: format!("cannot broadcast {vs} into channels {offset}.. of {}", out.shape()),
        });
    }
    let pixel: Vec<u16> = values.data().iter().map(|&v| to_bf16(v)).collect();
    let (pixels, stride) = (out.pixels(), out.stride);
    out.data[..pixels * stride]
        .par_chunks_mut(stride)
        .for_each(|p| p[offset..offset + pixel.len()].copy_from_slice(&pixel));
    Ok(())
}

/// What every task of one layer shares.
struct Layer<'a> {
    spec: &'a Conv2dSpec,
    weights: &'a LayerWeights,
    residual: Option<&'a ChannelsLast>,
    out_width: usize,
    /// The output image's channel stride, and the channel this layer's outputs start at.
    out_stride: usize,
    offset: usize,
    /// An im2col layer's planar input rounded to bf16 once, for all its tasks.
    planar_bf16: &'a [u16],
}

thread_local! {
    /// Each worker's im2col rows and product sums.
    static TASK_BUFFERS: RefCell<(Vec<u16>, Vec<f32>)> = const { RefCell::new((Vec::new(), Vec::new())) };
}

/// Output pixels `first..` (as many as `out` holds) of one layer.
///
/// # Safety
/// AMX must be available; the operands must fit the layer (as [`conv`] checks).
#[cfg_attr(target_arch = "x86_64", target_feature(enable = "avx512f,avx512bw,avx512vl,avx2,fma"))]
unsafe fn run_task(layer: &Layer, input: ConvInput, first: usize, out: &mut [u16]) {
    let w = layer.weights;
    let n = out.len() / layer.out_stride;
    match (input, w.kind) {
        (ConvInput::ChannelsLast(image), ChannelsLastKind::Depthwise) => {
            depthwise_task(layer, image, first, out)
        }
        (ConvInput::ChannelsLast(image), ChannelsLastKind::Pointwise) => {
            TASK_BUFFERS.with(|cell| {
                let sums = &mut cell.borrow_mut().1;
                // SAFETY: A covers n rows past `first` plus the slack, its stride is k or more.
                unsafe {
                    product_task(
                        layer,
                        image.data[first * image.stride..].as_ptr(),
                        image.stride,
                        first,
                        sums,
                        out,
                    )
                }
            })
        }
        (input, _) => TASK_BUFFERS.with(|cell| {
            let (rows, sums) = &mut *cell.borrow_mut();
            let len = (n + SLACK_PIXELS) * w.k;
            if rows.len() < len {
                rows.resize(len, 0);
            }
            match input {
                ConvInput::ChannelsLast(image) => gathered_rows(layer, image, first, n, w.k, rows),
                ConvInput::Planar(tensor) => im2col_rows(layer, tensor, first, n, w.k, rows),
            }
            // SAFETY: the rows cover n + the slack rows of k values.
            unsafe { product_task(layer, rows.as_ptr(), w.k, first, sums, out) }
        }),
    }
}

/// The task's product (A rows from `a`, `a_stride` apart) into `sums`, then finished into `out`.
///
/// # Safety
/// AMX available; A readable for the task's pixels rounded up to 32 rows of `k` values.
#[inline(always)]
unsafe fn product_task(
    layer: &Layer,
    a: *const u16,
    a_stride: usize,
    first: usize,
    sums: &mut Vec<f32>,
    out: &mut [u16],
) {
    let w = layer.weights;
    let n = out.len() / layer.out_stride;
    let len = n.div_ceil(32) * 32 * w.stride;
    if sums.len() < len {
        sums.resize(len, 0.0);
    }
    // SAFETY: the caller's for A; W holds k x stride; sums hold whole blocks.
    unsafe {
        amx::gemm_bf16_rows(
            n,
            w.k,
            w.stride,
            a,
            a_stride,
            &[0],
            w.pairs.as_ptr(),
            sums.as_mut_ptr(),
            w.stride,
        )
    };
    for (i, (sums, out)) in
        sums.chunks_exact(w.stride).zip(out.chunks_exact_mut(layer.out_stride)).take(n).enumerate()
    {
        finish_pixel(layer, sums, first + i, out);
    }
}

/// Finishes one output pixel's sums (bias, the residual of pixel `pixel`, activation) into its
/// row `out` of the output image (all its channels; this layer's from `layer.offset`).
#[inline(always)]
fn finish_pixel(layer: &Layer, sums: &[f32], pixel: usize, out: &mut [u16]) {
    let w = layer.weights;
    let out = &mut out[layer.offset..][..w.stride];
    let residual = layer.residual.map(|r| r.data[pixel * w.stride..][..w.stride].as_ptr());
    for c0 in (0..w.stride).step_by(LANES) {
        // SAFETY: c0 + LANES <= stride, the length of every row here.
        unsafe {
            let mut v =
                lanes::add(lanes::load(sums[c0..].as_ptr()), lanes::load(w.bias[c0..].as_ptr()));
            if let Some(r) = residual {
                v = lanes::add(v, lanes::load_bf16(r.add(c0)));
            }
            lanes::store_bf16(out[c0..].as_mut_ptr(), lanes::activate(v, layer.spec.activation));
        }
    }
}

thread_local! {
    /// The calling thread's zero-bordered copy of a per-tap layer's input.
    static BORDERED: RefCell<Vec<u16>> = const { RefCell::new(Vec::new()) };
}

/// A per-tap layer's input with its zero border, as a grid: output pixel `(y, x)` is grid
/// position `y * width + x`, and tap `t` reads grid row `q + offsets[t]` of `pixels` (grid
/// positions past the output width are computed and dropped).
struct Grid<'a> {
    pixels: &'a [u16],
    stride: usize,
    width: usize,
    offsets: Vec<usize>,
}

impl<'a> Grid<'a> {
    /// Copies `image` into `buffer` inside a border of `spec.padding` zero pixels (plus zero
    /// slack for the last tile rows).
    fn new(spec: &Conv2dSpec, image: &ChannelsLast, buffer: &'a mut Vec<u16>) -> Self {
        let ((kh, kw), (py, px), (dy, dx)) = (spec.kernel, spec.padding, spec.dilation);
        let (stride, width) = (image.stride, image.width + 2 * px);
        let rows = image.height + 2 * py;
        let len = (rows * width + width + 2 * SLACK_PIXELS) * stride;
        buffer.resize(buffer.len().max(len), 0);
        let grid = &mut buffer[..len];
        let row_len = width * stride;
        grid[..py * row_len].fill(0);
        grid[(py + image.height) * row_len..].fill(0);
        let interior = image.width * stride;
        grid[py * row_len..(py + image.height) * row_len]
            .par_chunks_mut(row_len)
            .enumerate()
            .for_each(|(y, row)| {
                row[..px * stride].fill(0);
                row[px * stride..px * stride + interior]
                    .copy_from_slice(&image.data[y * interior..(y + 1) * interior]);
                row[px * stride + interior..].fill(0);
            });
        let offsets = (0..kh * kw).map(|t| (t / kw) * dy * width + (t % kw) * dx).collect();
        Self { pixels: grid, stride, width, offsets }
    }
}

/// A per-tap layer over `grid` into `out`, in tasks of whole output rows.
fn per_tap(layer: &Layer, grid: &Grid, out: &mut ChannelsLast, threads: usize) {
    let (height, width) = (out.height, out.width);
    let rows_per_task =
        (TASK_PIXELS / grid.width).clamp(1, height.div_ceil(2 * threads.max(1)).max(1));
    let task = |(index, chunk): (usize, &mut [u16])| {
        TASK_BUFFERS.with(|cell| {
            let sums = &mut cell.borrow_mut().1;
            // SAFETY: AMX checked by the caller; the grid covers every row a tap reads.
            unsafe { per_tap_task(layer, grid, index * rows_per_task, sums, chunk) }
        })
    };
    for_each_chunk(
        &mut out.data[..height * width * out.stride],
        rows_per_task * width * layer.out_stride,
        threads > 1,
        task,
    );
}

/// Output rows `first_row..` (as many as `out` holds) of a per-tap layer.
///
/// # Safety
/// AMX available; `grid` made for this layer.
#[cfg_attr(target_arch = "x86_64", target_feature(enable = "avx512f,avx512bw,avx512vl,avx2,fma"))]
unsafe fn per_tap_task(
    layer: &Layer,
    grid: &Grid,
    first_row: usize,
    sums: &mut Vec<f32>,
    out: &mut [u16],
) {
    let w = layer.weights;
    let rows = out.len() / (layer.out_stride * layer.out_width);
    let m = rows * grid.width;
    let len = m.div_ceil(32) * 32 * w.stride;
    if sums.len() < len {
        sums.resize(len, 0.0);
    }
    let a = grid.pixels[first_row * grid.width * grid.stride..].as_ptr();
    // SAFETY: every tap's rows, rounded up to whole blocks, lie inside the grid (its slack).
    // The weights hold every tap's rows (k in all); each tap sums the input's stride.
    unsafe {
        amx::gemm_bf16_rows(
            m,
            w.k / grid.offsets.len(),
            w.stride,
            a,
            grid.stride,
            &grid.offsets,
            w.pairs.as_ptr(),
            sums.as_mut_ptr(),
            w.stride,
        )
    };
    for (r, out_row) in out.chunks_exact_mut(layer.out_width * layer.out_stride).enumerate() {
        for (x, out) in out_row.chunks_exact_mut(layer.out_stride).enumerate() {
            let q = r * grid.width + x;
            finish_pixel(
                layer,
                &sums[q * w.stride..][..w.stride],
                (first_row + r) * layer.out_width + x,
                out,
            );
        }
    }
}

/// Bilinear resize of `input` into channels `offset..` of `out` (see [`fits_at_offset`]), with
/// the twin's arithmetic ([`crate::ops::resize::bilinear_sample`]) on whole channel runs.
pub fn resize_bilinear(
    input: &ChannelsLast,
    spec: &ResizeSpec,
    out: &mut ChannelsLast,
    offset: usize,
) -> Result<(), OpError> {
    check_amx()?;
    let os = spec.output_shape(input.shape())?;
    if (os.h, os.w) != (out.height, out.width)
        || !fits_at_offset(offset, input.channels, out.channels)
    {
        return Err(OpError::Shape {
            op: OP,
            detail: format!(
                "cannot resize {} into channels {offset}.. of {}",
                input.shape(),
                out.shape()
            ),
        });
    }
    let xs: Vec<_> = (0..os.w).map(|x| source_taps(x, input.width, os.w, spec.alignment)).collect();
    let ys: Vec<_> =
        (0..os.h).map(|y| source_taps(y, input.height, os.h, spec.alignment)).collect();
    let out_stride = out.stride;
    out.data[..os.h * os.w * out_stride].par_chunks_mut(os.w * out_stride).zip(&ys).for_each(
        |(row, &(y0, y1, fy))| {
            for (pixel, &(x0, x1, fx)) in row.chunks_exact_mut(out_stride).zip(&xs) {
                let at = |y: usize, x: usize| {
                    input.data[(y * input.width + x) * input.stride..].as_ptr()
                };
                // SAFETY: AMX (so AVX-512) checked; four whole runs of the input's stride, and the
                // run at `offset` of the output pixel (fits_at_offset).
                unsafe {
                    mix_runs(
                        [at(y0, x0), at(y0, x1), at(y1, x0), at(y1, x1)],
                        fx,
                        fy,
                        input.stride,
                        pixel[offset..].as_mut_ptr(),
                    )
                };
            }
        },
    );
    Ok(())
}

/// `out = (1 - fy) * ((1 - fx) * a + fx * b) + fy * ((1 - fx) * c + fx * d)` over `len` channels.
///
/// # Safety
/// AVX-512 present; the four runs readable and `out` writable for `len` values.
#[cfg_attr(target_arch = "x86_64", target_feature(enable = "avx512f,avx512bw,avx512vl,avx2,fma"))]
unsafe fn mix_runs([a, b, c, d]: [*const u16; 4], fx: f32, fy: f32, len: usize, out: *mut u16) {
    // SAFETY: the caller's.
    unsafe {
        let (fx, gx, fy, gy) =
            (lanes::splat(fx), lanes::splat(1.0 - fx), lanes::splat(fy), lanes::splat(1.0 - fy));
        for c0 in (0..len).step_by(LANES) {
            let top = lanes::add(
                lanes::mul(gx, lanes::load_bf16(a.add(c0))),
                lanes::mul(fx, lanes::load_bf16(b.add(c0))),
            );
            let bottom = lanes::add(
                lanes::mul(gx, lanes::load_bf16(c.add(c0))),
                lanes::mul(fx, lanes::load_bf16(d.add(c0))),
            );
            lanes::store_bf16(out.add(c0), lanes::add(lanes::mul(gy, top), lanes::mul(fy, bottom)));
        }
    }
}

/// f32 lanes of one AVX-512 register.
const LANES: usize = 16;

/// A depthwise layer's output pixels `first..` into `out`: for each pixel the input pixels its
/// taps read are found once, then each run of channels sums all of them in registers.
#[inline(always)]
fn depthwise_task(layer: &Layer, image: &ChannelsLast, first: usize, out: &mut [u16]) {
    let spec = layer.spec;
    let w = layer.weights;
    let ((kh, kw), (sy, sx), (py, px), (dy, dx)) =
        (spec.kernel, spec.stride, spec.padding, spec.dilation);
    let stride = w.stride;
    let (height, width) = (image.height as isize, image.width as isize);
    // Where the taps of an output pixel whose window lies inside the image read, from the
    // window's top-left input pixel.
    let mut inside = [0usize; MAX_TAPS];
    for (t, offset) in inside.iter_mut().enumerate().take(kh * kw) {
        *offset = ((t / kw) * dy * image.width + (t % kw) * dx) * stride;
    }
    // The window's top-left input pixel, if the whole window lies inside the image.
    let corner = |oy: usize, ox: usize| {
        let (iy, ix) = ((oy * sy) as isize - py as isize, (ox * sx) as isize - px as isize);
        let (bottom, right) = (iy + ((kh - 1) * dy) as isize, ix + ((kw - 1) * dx) as isize);
        let inside = iy >= 0 && bottom < height && ix >= 0 && right < width;
        inside.then(|| (iy as usize * image.width + ix as usize) * stride)
    };
    let n = out.len() / layer.out_stride;
    let residual_at = |index: usize| {
        layer.residual.map(|r| r.data[(first + index) * stride..][..stride].as_ptr())
    };
    let mut reads = [(0usize, 0usize); MAX_TAPS];
    let mut index = 0;
    while index < n {
        let (oy, ox) = ((first + index) / layer.out_width, (first + index) % layer.out_width);
        // Neighbours of one row with whole 3x3 windows: the weights stay in registers.
        if kh * kw == MAX_TAPS && index + GROUP <= n && ox + GROUP <= layer.out_width {
            if let (Some(c0), Some(_)) = (corner(oy, ox), corner(oy, ox + GROUP - 1)) {
                let bases: [usize; GROUP] = std::array::from_fn(|p| c0 + p * sx * stride);
                let outs: [*mut u16; GROUP] = std::array::from_fn(|p| {
                    out[(index + p) * layer.out_stride + layer.offset..].as_mut_ptr()
                });
                let residuals: [Option<*const u16>; GROUP] =
                    std::array::from_fn(|p| residual_at(index + p));
                // SAFETY: every window lies inside the image; the outputs are this task's.
                unsafe {
                    depthwise_group(image, w, bases, &inside, residuals, spec.activation, outs)
                };
                index += GROUP;
                continue;
            }
        }
        // (input pixel offset, weight offset) of each tap inside the image.
        let mut taps = 0;
        for ky in 0..kh {
            let iy = (oy * sy + ky * dy) as isize - py as isize;
            for kx in 0..kw {
                let ix = (ox * sx + kx * dx) as isize - px as isize;
                if iy >= 0 && iy < height && ix >= 0 && ix < width {
                    reads[taps] = (
                        (iy as usize * image.width + ix as usize) * stride,
                        (ky * kw + kx) * stride,
                    );
                    taps += 1;
                }
            }
        }
        let reads = &reads[..taps];
        let residual = residual_at(index);
        let pixel_out = &mut out[index * layer.out_stride + layer.offset..][..stride];
        let mut c0 = 0;
        // SAFETY (both): the reads lie inside the image, c0 + the run's channels <= stride.
        // Four registers of sums at once where the channels allow: one alone waits on each add.
        while c0 + 4 * LANES <= stride {
            unsafe {
                depthwise_lanes::<4>(
                    image,
                    w,
                    reads,
                    residual,
                    c0,
                    spec.activation,
                    pixel_out[c0..].as_mut_ptr(),
                )
            };
            c0 += 4 * LANES;
        }
        while c0 < stride {
            unsafe {
                depthwise_lanes::<2>(
                    image,
                    w,
                    reads,
                    residual,
                    c0,
                    spec.activation,
                    pixel_out[c0..].as_mut_ptr(),
                )
            };
            c0 += 2 * LANES;
        }
        index += 1;
    }
}

/// Output pixels a 3x3 depthwise pass computes at once, sharing the weights' registers.
const GROUP: usize = 4;

/// [`GROUP`] output pixels of a 3x3 depthwise layer whose windows lie inside the image, their
/// top-left input pixels at `bases`, the taps at `inside` from there: each run of channels
/// loads its nine weights once for all of them.
///
/// # Safety
/// Every window inside the image; `outs` (and `residuals`) valid for the stride's channels.
#[inline(always)]
unsafe fn depthwise_group(
    image: &ChannelsLast,
    w: &LayerWeights,
    bases: [usize; GROUP],
    inside: &[usize; MAX_TAPS],
    residuals: [Option<*const u16>; GROUP],
    activation: Activation,
    outs: [*mut u16; GROUP],
) {
    let (x, taps, bias) = (image.data.as_ptr(), w.taps.as_ptr(), w.bias.as_ptr());
    // SAFETY: the caller's.
    unsafe {
        for c0 in (0..w.stride).step_by(LANES) {
            let weights: [lanes::F32x16; MAX_TAPS] =
                std::array::from_fn(|t| lanes::load(taps.add(t * w.stride + c0)));
            let mut sums = [lanes::load(bias.add(c0)); GROUP];
            for (t, &offset) in inside.iter().enumerate() {
                for (sum, &base) in sums.iter_mut().zip(&bases) {
                    *sum = lanes::mul_add(
                        weights[t],
                        lanes::load_bf16(x.add(base + offset + c0)),
                        *sum,
                    );
                }
            }
            for ((&sum, residual), out) in sums.iter().zip(residuals).zip(outs) {
                let sum = match residual {
                    Some(r) => lanes::add(sum, lanes::load_bf16(r.add(c0))),
                    None => sum,
                };
                lanes::store_bf16(out.add(c0), lanes::activate(sum, activation));
            }
        }
    }
}

/// Channels `c0..c0 + V * LANES` of one depthwise output pixel, its taps' (input pixel, weight)
/// offsets in `reads`.
///
/// # Safety
/// Every read and `c0 + V * LANES` channels past it inside the image (and the weights); `out`
/// and `residual` valid for `V * LANES` values.
#[inline(always)]
unsafe fn depthwise_lanes<const V: usize>(
    image: &ChannelsLast,
    w: &LayerWeights,
    reads: &[(usize, usize)],
    residual: Option<*const u16>,
    c0: usize,
    activation: Activation,
    out: *mut u16,
) {
    // SAFETY: the caller's.
    unsafe {
        let mut sums: [lanes::F32x16; V] =
            std::array::from_fn(|v| lanes::load(w.bias.as_ptr().add(c0 + v * LANES)));
        for &(pixel, tap) in reads {
            let (x, wt) = (image.data.as_ptr().add(pixel + c0), w.taps.as_ptr().add(tap + c0));
            for (v, sum) in sums.iter_mut().enumerate() {
                *sum = lanes::mul_add(
                    lanes::load(wt.add(v * LANES)),
                    lanes::load_bf16(x.add(v * LANES)),
                    *sum,
                );
            }
        }
        for (v, &sum) in sums.iter().enumerate() {
            let sum = match residual {
                Some(r) => lanes::add(sum, lanes::load_bf16(r.add(c0 + v * LANES))),
                None => sum,
            };
            lanes::store_bf16(out.add(v * LANES), lanes::activate(sum, activation));
        }
    }
}

/// One AVX-512 register of f32 and the operations the finishing loops need. Only reached
/// where AMX (and so AVX-512) is present.
#[cfg(target_arch = "x86_64")]
mod lanes {
    use std::arch::x86_64::*;

    use crate::ops::Activation;

    pub type F32x16 = __m512;

    /// 16 f32 at `p`.
    #[inline(always)]
    pub unsafe fn load(p: *const f32) -> F32x16 {
        unsafe { _mm512_loadu_ps(p) }
    }

    /// 16 bf16 at `p`, as f32.
    #[inline(always)]
    pub unsafe fn load_bf16(p: *const u16) -> F32x16 {
        unsafe {
            _mm512_castsi512_ps(_mm512_slli_epi32::<16>(_mm512_cvtepu16_epi32(_mm256_loadu_si256(
                p.cast(),
            ))))
        }
    }

    #[inline(always)]
    pub unsafe fn add(a: F32x16, b: F32x16) -> F32x16 {
        unsafe { _mm512_add_ps(a, b) }
    }

    #[inline(always)]
    pub unsafe fn mul(a: F32x16, b: F32x16) -> F32x16 {
        unsafe { _mm512_mul_ps(a, b) }
    }

    /// `v` in every lane.
    #[inline(always)]
    pub unsafe fn splat(v: f32) -> F32x16 {
        unsafe { _mm512_set1_ps(v) }
    }

    /// `a * b + c`.
    #[inline(always)]
    pub unsafe fn mul_add(a: F32x16, b: F32x16, c: F32x16) -> F32x16 {
        unsafe { _mm512_fmadd_ps(a, b, c) }
    }

    #[inline(always)]
    pub unsafe fn activate(v: F32x16, activation: Activation) -> F32x16 {
        unsafe {
            match activation {
                Activation::None => v,
                Activation::Relu => _mm512_max_ps(v, _mm512_setzero_ps()),
                Activation::Relu6 => {
                    _mm512_min_ps(_mm512_max_ps(v, _mm512_setzero_ps()), _mm512_set1_ps(6.0))
                }
            }
        }
    }

    /// Stores `v` at `p` rounded to the nearest bf16 (ties to even), NaN kept NaN, as
    /// [`super::to_bf16`] does one value.
    #[inline(always)]
    pub unsafe fn store_bf16(p: *mut u16, v: F32x16) {
        unsafe {
            let bits = _mm512_castps_si512(v);
            let high = _mm512_srli_epi32::<16>(bits);
            let bias = _mm512_add_epi32(
                _mm512_and_si512(high, _mm512_set1_epi32(1)),
                _mm512_set1_epi32(0x7FFF),
            );
            let rounded = _mm512_srli_epi32::<16>(_mm512_add_epi32(bits, bias));
            let nan = _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(v, v);
            let out = _mm512_mask_blend_epi32(
                nan,
                rounded,
                _mm512_or_si512(high, _mm512_set1_epi32(0x40)),
            );
            _mm256_storeu_si256(p.cast(), _mm512_cvtepi32_epi16(out));
        }
    }
}

/// Never called: AMX, and so every channels-last kernel, exists on x86-64 only.
#[cfg(not(target_arch = "x86_64"))]
mod lanes {
    use crate::ops::Activation;

    pub type F32x16 = [f32; 16];

    pub unsafe fn load(_: *const f32) -> F32x16 {
        unreachable!()
    }
    pub unsafe fn load_bf16(_: *const u16) -> F32x16 {
        unreachable!()
    }
    pub unsafe fn add(_: F32x16, _: F32x16) -> F32x16 {
        unreachable!()
    }
    pub unsafe fn mul(_: F32x16, _: F32x16) -> F32x16 {
        unreachable!()
    }
    pub unsafe fn splat(_: f32) -> F32x16 {
        unreachable!()
    }
    pub unsafe fn mul_add(_: F32x16, _: F32x16, _: F32x16) -> F32x16 {
        unreachable!()
    }
    pub unsafe fn activate(_: F32x16, _: Activation) -> F32x16 {
        unreachable!()
    }
    pub unsafe fn store_bf16(_: *mut u16, _: F32x16) {
        unreachable!()
    }
}

/// The gathered rows (one per output pixel, `k` bf16 values: each tap's whole channel run of
/// the input, zeros where the tap falls outside it) of output pixels `first..first + n`.
#[inline(always)]
fn gathered_rows(
    layer: &Layer,
    image: &ChannelsLast,
    first: usize,
    n: usize,
    k: usize,
    rows: &mut [u16],
) {
    let spec = layer.spec;
    let ((kh, kw), (sy, sx), (py, px), (dy, dx)) =
        (spec.kernel, spec.stride, spec.padding, spec.dilation);
    let run = image.stride;
    for (index, row) in rows[..n * k].chunks_exact_mut(k).enumerate() {
        let (oy, ox) = ((first + index) / layer.out_width, (first + index) % layer.out_width);
        for (t, dst) in row.chunks_exact_mut(run).take(kh * kw).enumerate() {
            let iy = (oy * sy + (t / kw) * dy) as isize - py as isize;
            let ix = (ox * sx + (t % kw) * dx) as isize - px as isize;
            if iy >= 0 && iy < image.height as isize && ix >= 0 && ix < image.width as isize {
                dst.copy_from_slice(
                    &image.data[(iy as usize * image.width + ix as usize) * run..][..run],
                );
            } else {
                dst.fill(0);
            }
        }
        row[kh * kw * run..].fill(0);
    }
}

/// The im2col rows (one per output pixel, `k` bf16 values: input channel, then kernel row,
/// then kernel column, as the weights are laid out) of output pixels `first..first + n`, from
/// the input of shape `tensor`'s as `layer.planar_bf16` holds it.
#[inline(always)]
fn im2col_rows(layer: &Layer, tensor: &Tensor, first: usize, n: usize, k: usize, rows: &mut [u16]) {
    let spec = layer.spec;
    let ((kh, kw), (sy, sx), (py, px), (dy, dx)) =
        (spec.kernel, spec.stride, spec.padding, spec.dilation);
    let is = tensor.shape();
    let plane = is.h * is.w;
    let data = layer.planar_bf16;
    let used = is.c * kh * kw;
    let (mut oy, mut ox) = (first / layer.out_width, first % layer.out_width);
    for row in rows[..n * k].chunks_exact_mut(k) {
        let (iy, ix) = ((oy * sy) as isize - py as isize, (ox * sx) as isize - px as isize);
        let inside = iy >= 0
            && iy as usize + (kh - 1) * dy < is.h
            && ix >= 0
            && ix as usize + (kw - 1) * dx < is.w;
        if inside {
            // The whole window inside the input: no checks per tap.
            let base = iy as usize * is.w + ix as usize;
            let lines =
                (0..is.c).flat_map(|ic| (0..kh).map(move |ky| ic * plane + base + ky * dy * is.w));
            if (kw, dx) == (3, 1) {
                // The stem's case: each kernel row is three neighbours, one fixed-size copy.
                for (dst, start) in row[..used].chunks_exact_mut(3).zip(lines) {
                    let src: &[u16; 3] = data[start..start + 3].try_into().expect("three taps");
                    dst.copy_from_slice(src);
                }
            } else {
                for (dst, start) in row[..used].chunks_exact_mut(kw).zip(lines) {
                    dst.iter_mut().enumerate().for_each(|(kx, d)| *d = data[start + kx * dx]);
                }
            }
        } else {
            row[..used].fill(0);
            for ic in 0..is.c {
                let channel = &data[ic * plane..][..plane];
                for ky in 0..kh {
                    let y = iy + (ky * dy) as isize;
                    if y < 0 || y >= is.h as isize {
                        continue;
                    }
                    for kx in 0..kw {
                        let x = ix + (kx * dx) as isize;
                        if x >= 0 && x < is.w as isize {
                            row[(ic * kh + ky) * kw + kx] = channel[y as usize * is.w + x as usize];
                        }
                    }
                }
            }
        }
        row[used..].fill(0);
        ox += 1;
        if ox == layer.out_width {
            (oy, ox) = (oy + 1, 0);
        }
    }
}
