//! Which kernel runs a layer channels-last: [`ChannelsLastKind::of`], decided from the spec,
//! the input's shape and layout alone, with its thresholds (some shared with the planar choice,
//! [`crate::backend::native::ConvStrategy::of`]).

use crate::ops::conv2d::{valid_tap_share, Conv2dSpec};
use crate::tensor::Shape;

/// The most taps of a channels-last depthwise kernel (3x3).
pub(crate) const MAX_TAPS: usize = 9;

/// The most kernel taps along one axis of a layer of this kind: its regions then fit fixed
/// arrays, so that a call allocates nothing.
pub(crate) const MAX_AXIS_TAPS: usize = 7;

/// Whether a layer's per-tap grid (as wide as the padded input) computes few columns past its
/// output width (`in_w`, `out_w`): stride 1 and at most 15% more.
pub(crate) fn per_tap_wastes_little(spec: &Conv2dSpec, in_w: usize, out_w: usize) -> bool {
    spec.stride == (1, 1) && 20 * (in_w + 2 * spec.padding.1) <= 23 * out_w
}

/// Whether a stride-1 layer's taps read padding for at least a tenth of their products, so that
/// multiplying each only where it reads the input ([`crate::backend::native::ConvStrategy::ValidTaps`],
/// [`ChannelsLastKind::ValidRegions`]) saves that much.
pub(crate) fn skips_enough(spec: &Conv2dSpec, input: Shape, out: Shape) -> bool {
    spec.stride == (1, 1) && valid_tap_share(spec, input, out) <= 0.9
}

/// The most values one output of a channels-last planar-input layer may sum (the stem's 27,
/// rounded up to tiles).
const PLANAR_INPUT_MAX_K: usize = 64;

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
    /// Dense (one group), stride 1, up to 7 taps along each axis, over a channels-last input,
    /// where a tenth or more of the taps' products would read zero padding (small maps with
    /// large atrous padding: the ASPP): the output split into rectangles of the same taps inside
    /// the input, each multiplied by those taps only.
    ValidRegions,
    /// Dense (one group), any kernel, over a channels-last input: the taps' channel runs
    /// gathered per output pixel.
    Dense,
    /// Dense (one group, not 1x1) with at most 64 values per output, over a planar f32 input
    /// (the stem): each output's window summed directly.
    PlanarInput,
}

impl ChannelsLastKind {
    /// How `spec` runs channels-last on an input of shape `input`, channels-last
    /// (`input_channels_last`) or planar, if it does.
    pub fn of(spec: &Conv2dSpec, input: Shape, input_channels_last: bool) -> Option<Self> {
        let (kh, kw) = spec.kernel;
        let pointwise = (kh, kw) == (1, 1) && spec.stride == (1, 1) && spec.padding == (0, 0);
        let out = spec.output_shape(input).ok();
        let little_waste = out.is_some_and(|out| per_tap_wastes_little(spec, input.w, out.w));
        let skips_padding =
            kh.max(kw) <= MAX_AXIS_TAPS && out.is_some_and(|out| skips_enough(spec, input, out));
        match (input_channels_last, spec.is_depthwise(), spec.groups == 1) {
            (true, true, _) => (kh * kw <= MAX_TAPS).then_some(Self::Depthwise),
            (true, false, true) if pointwise => Some(Self::Pointwise),
            (true, false, true) if little_waste => Some(Self::PerTap),
            (true, false, true) if skips_padding => Some(Self::ValidRegions),
            (true, false, true) => Some(Self::Dense),
            // A planar 1x1 input is better multiplied where it is (im2col would only copy it).
            (false, false, true) if !pointwise => {
                (spec.in_channels * kh * kw <= PLANAR_INPUT_MAX_K).then_some(Self::PlanarInput)
            }
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The channels-last kinds of dense layers on channels-last inputs: the ASPP's atrous 3x3 on
    /// its 20x20 map skips the padding at every rate (the shipped model's 3, 6, 9 and the
    /// paper's 6, 12, 18), as the f32 layers do (`ValidTaps`).
    #[test]
    fn each_channels_last_dense_shape_gets_its_kind() {
        let map = |c: usize, h: usize, w: usize| Shape::new(1, c, h, w);
        let aspp = |rate: usize| Conv2dSpec::new(320, 256, 3).dilation(rate).padding(rate);
        let cases = [
            (aspp(3), map(320, 20, 20), ChannelsLastKind::ValidRegions),
            (aspp(6), map(320, 20, 20), ChannelsLastKind::ValidRegions),
            (aspp(9), map(320, 20, 20), ChannelsLastKind::ValidRegions),
            (aspp(12), map(320, 20, 20), ChannelsLastKind::ValidRegions),
            (aspp(18), map(320, 20, 20), ChannelsLastKind::ValidRegions),
            // The heads' 3x3 on the 80x80 map: a grid 2.5% wider, per tap.
            (Conv2dSpec::new(304, 64, 3).padding(1), map(304, 80, 80), ChannelsLastKind::PerTap),
            // 90.2% of the products inside, a grid 20% wider: gathered.
            (Conv2dSpec::new(64, 64, 3).padding(1), map(64, 20, 10), ChannelsLastKind::Dense),
            // Strided, or more taps along an axis than the regions hold: gathered.
            (
                Conv2dSpec::new(64, 64, 3).stride(2).padding(6).dilation(6),
                map(64, 20, 20),
                ChannelsLastKind::Dense,
            ),
            (Conv2dSpec::new(16, 32, 9).padding(4), map(16, 12, 12), ChannelsLastKind::Dense),
            (
                Conv2dSpec::new(16, 32, 7).padding(3),
                map(16, 12, 12),
                ChannelsLastKind::ValidRegions,
            ),
        ];
        for (spec, input, want) in cases {
            assert_eq!(ChannelsLastKind::of(&spec, input, true), Some(want), "{spec:?} on {input}");
        }
    }
}
