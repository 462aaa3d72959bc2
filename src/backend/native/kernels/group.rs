//! One group's input to a planar convolution kernel: what the dispatcher (`conv.rs`) hands
//! every per-group kernel (per tap, valid taps, Winograd) besides its weights and output.

use crate::ops::conv2d::Conv2dSpec;
use crate::tensor::Shape;

/// A group of a layer's input: one batch item's planes (`image`, of shape `is`, every channel),
/// the layer (`spec`, making `os`) and the group's first input channel.
#[derive(Clone, Copy)]
pub(crate) struct GroupInput<'a> {
    pub(crate) image: &'a [f32],
    pub(crate) is: Shape,
    pub(crate) os: Shape,
    pub(crate) spec: &'a Conv2dSpec,
    pub(crate) first_channel: usize,
}

impl<'a> GroupInput<'a> {
    /// The group's input channel `ic`, one `is.h x is.w` plane.
    pub(crate) fn plane(&self, ic: usize) -> &'a [f32] {
        let len = self.is.h * self.is.w;
        &self.image[(self.first_channel + ic) * len..][..len]
    }
}
