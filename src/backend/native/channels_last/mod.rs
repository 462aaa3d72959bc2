//! Channels-last bf16 activations and the kernels that read and write them: the network's
//! layout from the stem to the heads' logits on AMX hosts ([`super::Precision::Bf16`]). In the
//! planar f32 layout every bf16 product first repacks its input into tile pairs, and the
//! depthwise rows of small maps vectorise badly; here a pixel's channels are one contiguous
//! run, so
//! - a 1x1 convolution is one AMX product whose A operand is the activations themselves
//!   (pixels x channels, read in place) and whose W is the weights, packed once in contiguous
//!   column blocks ([`amx::pack_weight_blocks`]) (`pointwise.rs`, whose product and finishing
//!   the other products share);
//! - a depthwise convolution vectorises over channels and needs no padded copy of its planes
//!   (`depthwise.rs`);
//! - a dense stride-1 convolution on a wide map (the heads' 3x3) is one product per kernel
//!   tap over a zero-bordered copy of the input, whose rows for a tap are the output rows
//!   shifted: no im2col at all, the taps summed in the tiles (`per_tap.rs`);
//! - a dense stride-1 convolution whose taps read zero padding for a tenth or more of their
//!   products (the ASPP's atrous 3x3 on a small map) splits its output into rectangles whose
//!   pixels read inside the input for the same taps, and multiplies each rectangle's pixels by
//!   those taps only, in one product, its inputs gathered tap after tap (`valid_regions.rs`);
//! - another dense convolution (strided, or whose taps read little padding) gathers each
//!   output pixel's taps as whole channel runs (a pixel-major im2col of plain copies) and
//!   multiplies them in one product (`gathered.rs`);
//! - a bilinear resize mixes whole channel runs of four pixels (`resize.rs`);
//! - a dense convolution with few values per output (the stem: 3 channels x 3 x 3) reads a
//!   bf16-rounded, zero-bordered copy of its planar f32 input and sums each output's window
//!   directly in f32 registers, no product (`stem.rs`);
//! - a concatenation is free: producers write their channels at an offset of a wider image
//!   ([`fits_at_offset`]), a broadcast included (`broadcast.rs`).
//!
//! [`conv`] checks a layer and runs its kernel, which [`ChannelsLastKind::of`] picks
//! (`kind.rs`); its weights are packed by [`LayerWeights::new`] (`weights.rs`); what all of a
//! layer's tasks share is `layer.rs`.
//!
//! Every layer sums in f32 and rounds its finished outputs (bias, residual and activation
//! applied) to bf16, as PyTorch's bf16 autocast stores them. Channels are padded with zeros to
//! whole tiles; zero weights and biases keep the padding zero from layer to layer.
//!
//! May import: the kernels and the runtime rooms (`super::kernels`, `super::runtime`), `crate::ops`,
//! `crate::tensor`; never the planar layers or the planner (the layers use this room: a planar
//! layer's packed weights keep its channels-last form).

mod broadcast;
mod conv;
mod depthwise;
mod gathered;
pub(crate) mod kind;
mod layer;
mod per_tap;
mod pointwise;
mod resize;
mod stem;
mod valid_regions;
pub(crate) mod weights;

pub use self::broadcast::broadcast;
pub use self::conv::{conv, ChannelsLastCall, ConvInput};
pub use self::kind::ChannelsLastKind;
pub use self::resize::resize_bilinear;
pub use self::weights::LayerWeights;
use super::kernels::amx::{self, from_bf16, to_bf16};
use super::runtime::team;
use crate::ops::OpError;
use crate::tensor::{Shape, Tensor};
use std::sync::{Mutex, OnceLock, PoisonError};

/// Channels are stored in whole multiples of this (one AMX tile row of bf16).
pub const CHANNEL_ALIGN: usize = 32;
/// Pixels after the last one that are allocated (and zero): AMX reads rows in 32-row blocks.
const SLACK_PIXELS: usize = 32;
/// The most output pixels per parallel task (a task's f32 sums stay in L2).
const TASK_PIXELS: usize = 256;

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
    /// The image inside a zero border, kept for the next per-tap layer with the same padding
    /// (the three heads' first layers read one image): `per_tap.rs` fills it, every write to
    /// `data` ([`Self::values_to_write`]) empties it.
    bordered: OnceLock<Bordered>,
    /// The allocation of the last bordered copy dropped, for the next one.
    spare: Spare,
}

/// A dropped bordered copy's allocation (a clone of the image starts without one).
#[derive(Debug, Default)]
struct Spare(Mutex<Vec<u16>>);

impl Clone for Spare {
    fn clone(&self) -> Self {
        Self::default()
    }
}

/// A copy of an image inside a zero border of `padding` pixels (`per_tap.rs`'s grid).
#[derive(Clone, Debug)]
struct Bordered {
    padding: (usize, usize),
    pixels: Vec<u16>,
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
            bordered: OnceLock::new(),
            spare: Spare::default(),
        }
    }

    /// The values, to write: any bordered copy of the old ones is dropped.
    fn values_to_write(&mut self) -> &mut [u16] {
        if let Some(old) = self.bordered.take() {
            *self.spare.0.get_mut().unwrap_or_else(PoisonError::into_inner) = old.pixels;
        }
        &mut self.data
    }

    /// The allocation a new bordered copy fills (the last one dropped, or none).
    fn take_spare(&self) -> Vec<u16> {
        std::mem::take(&mut *self.spare.0.lock().unwrap_or_else(PoisonError::into_inner))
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
        // A new image: nothing bordered yet to drop.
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
        // A few planes per task, so each pixel's run is read once per task rather than once
        // per plane.
        const PLANES: usize = 4;
        team::for_each_chunk_mut(out.data_mut(), PLANES * plane, |(task, planes)| {
            let c0 = task * PLANES;
            let mut planes: Vec<&mut [f32]> = planes.chunks_exact_mut(plane).collect();
            for (i, run) in self.data.chunks_exact(self.stride).take(plane).enumerate() {
                for (dst, &v) in planes.iter_mut().zip(&run[c0..]) {
                    dst[i] = from_bf16(v);
                }
            }
        });
        Ok(())
    }
}

/// Whether `channels` channels written from channel `offset` on fit an image of `total`
/// channels without touching another writer's: whole tiles, or the last ones.
pub fn fits_at_offset(offset: usize, channels: usize, total: usize) -> bool {
    offset.is_multiple_of(CHANNEL_ALIGN)
        && offset + channels <= total
        && (channels.is_multiple_of(CHANNEL_ALIGN) || offset + channels == total)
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
