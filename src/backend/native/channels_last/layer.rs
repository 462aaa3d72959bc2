//! What every task of one channels-last layer shares ([`Layer`]), and a planar input made
//! ready for the channels-last kernels ([`PlanarBordered`]): the types the kernels of this
//! folder take, so that none of them imports another.

use super::weights::LayerWeights;
use super::ChannelsLast;
use crate::ops::conv2d::Conv2dSpec;

/// What every task of one layer shares.
pub(super) struct Layer<'a> {
    pub(super) spec: &'a Conv2dSpec,
    pub(super) weights: &'a LayerWeights,
    pub(super) residual: Option<&'a ChannelsLast>,
    pub(super) out_width: usize,
    /// The output image's channel stride, and the channel this layer's outputs start at.
    pub(super) out_stride: usize,
    pub(super) offset: usize,
    /// A planar-input layer's input, rounded to bf16 and bordered once for all its tasks.
    pub(super) bordered: Option<&'a PlanarBordered<'a>>,
}

/// A planar input rounded to bf16 inside a zero border of the layer's padding: channel `c`,
/// bordered row `y`, column `x` at `data[(c * height + y) * width + x]`.
pub(super) struct PlanarBordered<'a> {
    pub(super) data: &'a [f32],
    pub(super) height: usize,
    pub(super) width: usize,
}
