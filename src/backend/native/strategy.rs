//! Which kernel runs a convolution, decided from its spec, its input's shape and layout, and
//! the options alone: [`ConvStrategy::of`] for the planar f32 layout
//! ([`super::conv2d_native_into`]), [`ChannelsLastKind::of`] for the channels-last bf16 one
//! ([`super::channels_last::conv`]). The thresholds of both choices live here.

use super::amx;
use super::channels_last::{MAX_AXIS_TAPS, MAX_TAPS};
use super::valid_taps::valid_share;
use super::winograd::winograd_enabled;
use super::{NativeOptions, Precision};
use crate::ops::conv2d::Conv2dSpec;
use crate::tensor::Shape;

/// Whether a layer's per-tap grid (as wide as the padded input) computes few columns past its
/// output width (`in_w`, `out_w`): stride 1 and at most 15% more.
fn per_tap_wastes_little(spec: &Conv2dSpec, in_w: usize, out_w: usize) -> bool {
    spec.stride == (1, 1) && 20 * (in_w + 2 * spec.padding.1) <= 23 * out_w
}

/// Whether a stride-1 layer's taps read padding for at least a tenth of their products, so that
/// multiplying each only where it reads the input ([`ConvStrategy::ValidTaps`],
/// [`ChannelsLastKind::ValidRegions`]) saves that much.
fn skips_enough(spec: &Conv2dSpec, input: Shape, out: Shape) -> bool {
    spec.stride == (1, 1) && valid_share(spec, input, out) <= 0.9
}

/// Output pixels up to which a stride-1 layer always runs per tap.
const TINY_MAP: usize = 64;

/// The least input channels, output channels and output side of a layer Winograd runs: below
/// these the transforms cost more than the multiplications they save.
const WINOGRAD_MIN_INPUTS: usize = 32;
const WINOGRAD_MIN_OUTPUTS: usize = 16;
const WINOGRAD_MIN_SIDE: usize = 16;

/// Whether an f32 layer runs by Winograd's F(4x4, 3x3): dense (one group) 3x3, stride 1,
/// dilation 1, with enough channels and an output at least 16 pixels each way (so never the
/// heads' windows at the peaks), unless `TRIGRASP_WINOGRAD=off`.
fn runs_winograd(spec: &Conv2dSpec, out: Option<Shape>) -> bool {
    spec.groups == 1
        && spec.kernel == (3, 3)
        && spec.stride == (1, 1)
        && spec.dilation == (1, 1)
        && spec.in_channels >= WINOGRAD_MIN_INPUTS
        && spec.out_channels >= WINOGRAD_MIN_OUTPUTS
        && out.is_some_and(|o| o.h >= WINOGRAD_MIN_SIDE && o.w >= WINOGRAD_MIN_SIDE)
        && winograd_enabled()
}

/// 1x1 layers with at most this many outputs (the heads' last layers) sum directly: a GEMM of
/// so few rows spends its time packing.
const FEW_OUTPUTS: usize = 8;

/// The most values one output of a channels-last planar-input layer may sum (the stem's 27,
/// rounded up to tiles).
const PLANAR_INPUT_MAX_K: usize = 64;

/// Whether [`super::conv2d_native_into`] multiplies this layer in bf16 under `options`: bf16
/// asked for, AMX present, one group, at least 16 output channels (one tile of rows).
pub fn runs_in_bf16(spec: &Conv2dSpec, options: NativeOptions) -> bool {
    options.precision == Precision::Bf16
        && spec.groups == 1
        && spec.out_channels >= 16
        && amx::available()
}

/// How a layer runs in the planar f32 layout. Every strategy but `Depthwise` runs each group
/// apart; the `Bf16` ones ([`runs_in_bf16`]) multiply on AMX tiles with the weights packed once
/// ([`super::PackedConv`]) and write finished values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvStrategy {
    /// One group per channel: each plane convolved directly, finished while in cache.
    Depthwise,
    /// 1x1, stride 1, at most 8 outputs per group (f32): the outputs summed directly, one input
    /// plane at a time.
    FewOutputs,
    /// 1x1, stride 1: one GEMM over the input planes, in pixel chunks.
    Pointwise,
    /// [`Self::Pointwise`] on AMX tiles.
    PointwiseBf16,
    /// Stride 1 where the padded grid wastes little or the map is tiny: one GEMM per kernel tap
    /// over a zero-padded copy of the input (no im2col).
    PerTap,
    /// f32 dense 3x3, stride 1, dilation 1, on maps of at least 16x16 with at least 32 inputs and
    /// 16 outputs: Winograd's F(4x4, 3x3) over 6x6 tiles of a zero-padded copy
    /// (`TRIGRASP_WINOGRAD=off`: [`Self::PerTap`] or [`Self::Im2col`] instead).
    Winograd,
    /// [`Self::PerTap`] on AMX tiles, every tap summed in the tiles.
    PerTapBf16,
    /// f32 stride 1 where a tenth or more of the taps' products would read zero padding (small
    /// maps with large atrous padding: the ASPP): each tap one GEMM over the outputs it reaches
    /// inside the input (`valid_taps.rs`).
    ValidTaps,
    /// The rest (strided, or small maps with large atrous padding in bf16): im2col, then GEMM,
    /// in pixel chunks.
    Im2col,
    /// [`Self::Im2col`] on AMX tiles.
    Im2colBf16,
}

impl ConvStrategy {
    /// How `spec` runs on a planar input of shape `input` under `options` (an input the spec
    /// cannot take, which the call's checks refuse, gets the im2col strategies).
    pub fn of(spec: &Conv2dSpec, input: Shape, options: NativeOptions) -> Self {
        if spec.is_depthwise() {
            return Self::Depthwise;
        }
        let out = spec.output_shape(input).ok();
        let pointwise = spec.kernel == (1, 1) && spec.stride == (1, 1) && spec.padding == (0, 0);
        let bf16 = runs_in_bf16(spec, options);
        if pointwise && spec.out_per_group() <= FEW_OUTPUTS && !bf16 {
            return Self::FewOutputs;
        }
        // Per tap when the padded grid wastes little (wide maps, small padding: the heads) or
        // the map is tiny (the heads' windows at the peaks, where im2col's short runs cost more
        // than the wasted grid columns); small maps with large atrous padding (ASPP) do better
        // with im2col.
        if !bf16 && runs_winograd(spec, out) {
            return Self::Winograd;
        }
        let tiny = spec.stride == (1, 1) && out.is_some_and(|o| o.h * o.w <= TINY_MAP);
        let little_waste = out.is_some_and(|o| per_tap_wastes_little(spec, input.w, o.w));
        match (pointwise, little_waste || tiny, bf16) {
            (false, true, false) => Self::PerTap,
            (false, true, true) => Self::PerTapBf16,
            (true, _, false) => Self::Pointwise,
            (true, _, true) => Self::PointwiseBf16,
            (false, false, false) if out.is_some_and(|o| skips_enough(spec, input, o)) => {
                Self::ValidTaps
            }
            (false, false, false) => Self::Im2col,
            (false, false, true) => Self::Im2colBf16,
        }
    }

    /// Whether the strategy multiplies in bf16.
    pub fn is_bf16(self) -> bool {
        matches!(self, Self::PointwiseBf16 | Self::PerTapBf16 | Self::Im2colBf16)
    }

    /// Whether its kernels write finished values (depthwise and bf16); the f32 GEMMs instead
    /// accumulate onto the bias (+ residual), and the activation follows.
    pub fn finishes_itself(self) -> bool {
        self == Self::Depthwise || self.is_bf16()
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

    /// The planar strategies of the shapes the network has, as the dispatcher chose them
    /// before the choice had a name.
    #[test]
    fn each_planar_layer_shape_gets_its_strategy() {
        let f32 = NativeOptions { threads: 2, precision: Precision::F32 };
        let winograd =
            if winograd_enabled() { ConvStrategy::Winograd } else { ConvStrategy::PerTap };
        let map = |c: usize, side: usize| Shape::new(1, c, side, side);
        let cases = [
            (
                Conv2dSpec::new(32, 32, 3).padding(1).groups(32),
                map(32, 40),
                ConvStrategy::Depthwise,
            ),
            (Conv2dSpec::new(64, 4, 1), map(64, 80), ConvStrategy::FewOutputs),
            (Conv2dSpec::new(64, 96, 1), map(64, 80), ConvStrategy::Pointwise),
            // A wide map with a small border: Winograd (per tap, whose grid wastes 2.5%, when
            // switched off).
            (Conv2dSpec::new(304, 64, 3).padding(1), map(304, 80), winograd),
            (Conv2dSpec::new(64, 32, 3).padding(1), map(64, 80), winograd),
            // Too few inputs, or a map too small, for Winograd.
            (Conv2dSpec::new(31, 64, 3).padding(1), map(31, 80), ConvStrategy::PerTap),
            (Conv2dSpec::new(64, 32, 3).padding(1), map(64, 15), ConvStrategy::PerTap),
            // Dilated: never Winograd.
            (Conv2dSpec::new(64, 64, 3).padding(2).dilation(2), map(64, 80), ConvStrategy::PerTap),
            // A tiny map (a head's window at a peak): per tap whatever the waste.
            (Conv2dSpec::new(304, 64, 3), map(304, 8), ConvStrategy::PerTap),
            (Conv2dSpec::new(3, 32, 3).stride(2).padding(1), map(3, 80), ConvStrategy::Im2col),
            // Atrous padding on a small map: 36% of the products read padding, so each tap only
            // over the outputs it reaches (in bf16 im2col, whose grid this padding widens by 60%).
            (
                Conv2dSpec::new(320, 256, 3).padding(6).dilation(6),
                map(320, 20),
                ConvStrategy::ValidTaps,
            ),
            // More than nine tenths of the products inside (90.2%), a grid 20% wider: im2col.
            (
                Conv2dSpec::new(64, 64, 3).padding(1),
                Shape::new(1, 64, 20, 10),
                ConvStrategy::Im2col,
            ),
            // Grouped, not depthwise: each group's 1x1 product apart.
            (Conv2dSpec::new(64, 64, 1).groups(2), map(64, 20), ConvStrategy::Pointwise),
        ];
        for (spec, input, want) in cases {
            assert_eq!(ConvStrategy::of(&spec, input, f32), want, "{spec:?} on {input}");
            assert_eq!(want.finishes_itself(), want == ConvStrategy::Depthwise);
        }
        let bf16 = NativeOptions { precision: Precision::Bf16, ..f32 };
        let expect_bf16 = |strategy: ConvStrategy| match strategy {
            _ if !amx::available() => strategy,
            ConvStrategy::Pointwise => ConvStrategy::PointwiseBf16,
            ConvStrategy::PerTap | ConvStrategy::Winograd => ConvStrategy::PerTapBf16,
            ConvStrategy::Im2col | ConvStrategy::ValidTaps => ConvStrategy::Im2colBf16,
            other => other,
        };
        for (spec, input, want) in cases {
            // Few outputs, depthwise and grouped layers stay f32 (fewer than 16 rows, or groups).
            let want = if spec.groups == 1 { expect_bf16(want) } else { want };
            assert_eq!(ConvStrategy::of(&spec, input, bf16), want, "bf16: {spec:?} on {input}");
        }
    }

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
