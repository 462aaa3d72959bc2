//! A channels-last convolution: the call checked against the layer's kind, then its kernel
//! run in tasks of output pixels (per-tap layers in tasks of output rows, valid-regions layers
//! in tasks of their regions' pixels).

use super::depthwise::depthwise_task;
use super::gathered::gathered_rows;
use super::kind::ChannelsLastKind;
use super::layer::Layer;
use super::per_tap::per_tap;
use super::pointwise::{pointwise_task, product_task};
use super::stem::{stem_task, with_bordered_input};
use super::valid_regions::valid_regions;
use super::weights::LayerWeights;
use super::{check_amx, fits_at_offset, ChannelsLast, OP, SLACK_PIXELS, TASK_PIXELS};
use crate::backend::native::for_each_chunk;
use crate::backend::native::runtime::scratch::ThreadScratch;
use crate::backend::native::runtime::tasks::balanced_tasks;
use crate::ops::conv2d::Conv2dSpec;
use crate::ops::OpError;
use crate::tensor::Tensor;

/// A channels-last layer's input: a channels-last image (1x1 and depthwise) or a planar f32
/// tensor of batch 1 (the stem).
#[derive(Clone, Copy)]
pub enum ConvInput<'a> {
    /// Channels-last bf16.
    ChannelsLast(&'a ChannelsLast),
    /// Planar f32.
    Planar(&'a Tensor),
}

/// One channels-last layer's call: layer `spec` (weights packed by [`LayerWeights::new`]) on
/// `input` into channels `offset..` of `out` (see [`fits_at_offset`]), plus `residual` before
/// the activation.
pub struct ChannelsLastCall<'a> {
    /// The layer's input.
    pub input: ConvInput<'a>,
    /// The layer.
    pub spec: &'a Conv2dSpec,
    /// Its packed weights, of the kind [`ChannelsLastKind::of`] picks for `spec` and `input`.
    pub weights: &'a LayerWeights,
    /// Added before the activation, if the layer has a residual (the layer's output shape).
    pub residual: Option<&'a ChannelsLast>,
    /// The image written, at channels `offset..`.
    pub out: &'a mut ChannelsLast,
    /// The first channel of `out` the layer writes.
    pub offset: usize,
}

/// Runs the layer `call` on `threads` threads.
pub fn conv(call: ChannelsLastCall, threads: usize) -> Result<(), OpError> {
    let ChannelsLastCall { input, spec, weights, residual, out, offset } = call;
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
        return with_bordered_input(tensor, spec.padding, |bordered| {
            let layer = Layer {
                spec,
                weights,
                residual,
                out_width: out.width,
                out_stride: out.stride,
                offset,
                bordered: Some(&bordered),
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
        bordered: None,
    };
    match (weights.kind, input) {
        (ChannelsLastKind::PerTap, ConvInput::ChannelsLast(image)) => {
            per_tap(&layer, image, out, threads)
        }
        (ChannelsLastKind::ValidRegions, ConvInput::ChannelsLast(image)) => {
            valid_regions(&layer, image, out, threads)
        }
        _ => run_tasks(&layer, input, out, threads),
    }
    Ok(())
}

/// Runs a checked layer (neither per tap nor valid regions) in tasks of output pixels: a
/// multiple of the threads in number, of at most [`TASK_PIXELS`] each, their sizes within one
/// 16-pixel step of each other ([`balanced_tasks`]).
pub(super) fn run_tasks(layer: &Layer, input: ConvInput, out: &mut ChannelsLast, threads: usize) {
    let pixels = out.pixels();
    let stride = out.stride;
    let mut rest = &mut out.values_to_write()[..pixels * stride];
    let mut tasks = Vec::new();
    for (first, n) in balanced_tasks(pixels, threads, TASK_PIXELS, TASK_STEP) {
        let (task, tail) = std::mem::take(&mut rest).split_at_mut(n * stride);
        tasks.push((first, task));
        rest = tail;
    }
    let task = |(_, one): (usize, &mut [(usize, &mut [u16])])| {
        let (first, chunk) = &mut one[0];
        // SAFETY: AMX (and so AVX-512) checked by the caller; the operands were checked against
        // the spec.
        unsafe { run_task(layer, input, *first, chunk) }
    };
    for_each_chunk(&mut tasks, 1, threads > 1, task);
}

/// Pixels a task's size is a multiple of (but the last): one AMX tile of rows.
const TASK_STEP: usize = 16;

/// Output pixels `first..` (as many as `out` holds) of one layer.
///
/// # Safety
/// AMX must be available; the operands must fit the layer (as [`conv`] checks).
#[cfg_attr(
    target_arch = "x86_64",
    target_feature(enable = "avx512f,avx512bw,avx512vl,avx512bf16,avx2,fma")
)]
unsafe fn run_task(layer: &Layer, input: ConvInput, first: usize, out: &mut [u16]) {
    let w = layer.weights;
    let n = out.len() / layer.out_stride;
    match (input, w.kind) {
        (ConvInput::ChannelsLast(image), ChannelsLastKind::Depthwise) => {
            depthwise_task(layer, image, first, out)
        }
        (ConvInput::ChannelsLast(image), ChannelsLastKind::Pointwise) => {
            ThreadScratch::with(|scratch| {
                let sums = &mut *scratch.task_sums.borrow_mut();
                // SAFETY: AMX available (the caller's); the image is the layer's checked input.
                unsafe { pointwise_task(layer, image, first, sums, out) }
            })
        }
        (ConvInput::Planar(_), _) => {
            let bordered =
                layer.bordered.expect("a planar-input layer runs with its bordered input");
            // SAFETY: AVX-512 (AMX checked by the caller); bordered for this layer.
            unsafe { stem_task(layer, bordered, first, out) }
        }
        (ConvInput::ChannelsLast(image), _) => ThreadScratch::with(|scratch| {
            let rows = &mut *scratch.task_rows.borrow_mut();
            let sums = &mut *scratch.task_sums.borrow_mut();
            let len = (n + SLACK_PIXELS) * w.k;
            if rows.len() < len {
                rows.resize(len, 0);
            }
            gathered_rows(layer, image, first, n, w.k, rows);
            // SAFETY: AMX available (the caller's); the rows cover n + the slack rows of k values.
            unsafe { product_task(layer, rows.as_ptr(), w.k, first, sums, out) }
        }),
    }
}
