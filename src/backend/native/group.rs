//! One group's input to a planar convolution kernel: what the dispatcher (`conv.rs`) hands
//! every per-group kernel (per tap, valid taps, Winograd) besides its weights and output.

use crate::ops::conv2d::Conv2dSpec;
use crate::tensor::Shape;

/// A group of a layer's input: one batch item's planes (`image`, of shape `is`, every channel),
/// the layer (`spec`, making `os`) and the group's first input channel.
#[derive(Clone, Copy)]
pub(super) struct GroupInput<'a> {
    pub(super) image: &'a [f32],
    pub(super) is: Shape,
    pub(super) os: Shape,
    pub(super) spec: &'a Conv2dSpec,
    pub(super) first_channel: usize,
}

impl<'a> GroupInput<'a> {
    /// The group's input channel `ic`, one `is.h x is.w` plane.
    pub(super) fn plane(&self, ic: usize) -> &'a [f32] {
        let len = self.is.h * self.is.w;
        &self.image[(self.first_channel + ic) * len..][..len]
    }
}
