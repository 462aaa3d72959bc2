//! Which kernel runs a planar convolution, decided from its spec, its input's shape and the
//! options alone: [`ConvStrategy::of`] (for [`crate::backend::native::conv2d_native_into`]) and
//! its thresholds. The channels-last choice is [`crate::backend::native::ChannelsLastKind::of`].

use crate::backend::native::channels_last::kind::{per_tap_wastes_little, skips_enough};
use crate::backend::native::kernels::amx;
use crate::backend::native::kernels::winograd::winograd_enabled;
use crate::backend::native::{NativeOptions, Precision};
use crate::ops::conv2d::Conv2dSpec;
use crate::tensor::Shape;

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

/// Whether [`crate::backend::native::conv2d_native_into`] multiplies this layer in bf16 under `options`: bf16
/// asked for, AMX present, one group, at least 16 output channels (one tile of rows).
pub fn runs_in_bf16(spec: &Conv2dSpec, options: NativeOptions) -> bool {
    options.precision == Precision::Bf16
        && spec.groups == 1
        && spec.out_channels >= 16
        && amx::available()
}

/// How a layer runs in the planar f32 layout. Every strategy but `Depthwise` runs each group
/// apart; the `Bf16` ones ([`runs_in_bf16`]) multiply on AMX tiles with the weights packed once
/// ([`crate::backend::native::PackedConv`]) and write finished values.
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
}
