//! Which kernel runs a convolution layer on the GPU ([`ConvKernel::of`]), and how to force one
//! ([`ConvMode`], `TRIGRASP_GPU_CONV`) for tests and benchmarks.
//!
//! The rule (structure, not one card's timings): a depthwise layer runs its own kernel
//! (`conv2d_depthwise`: a tap per channel has no reduction to tile); a grouped layer that is not
//! depthwise runs the direct kernel (`conv2d_blocked`, which handles groups); every other
//! (ungrouped) layer, 1x1 at any width, dense 3x3 strided or atrous at any rate, runs as an
//! implicit GEMM (`conv_gemm`), except a spatial kernel over fewer than
//! [`GEMM_MIN_SPATIAL_INPUTS`] input channels: the stem on the RGB image, whose reduction
//! (3 x 3 x 3 = 27) is less than one staged step and whose gathered tile re-reads each of its
//! few input planes kh x kw times, so staging buys no reuse over the direct kernel's rows. A
//! layer whose tiles fit no tiling of the adapter's limits runs the direct kernel too.
//! Measured on lavapipe (docs/gpu-conv-kernels.md) the GEMM wins on the 1x1 and dense 3x3
//! layers, ties on the atrous ones and on the stem.

use std::str::FromStr;

use super::GpuError;
use crate::ops::conv2d::Conv2dSpec;

/// The environment variable that forces the kernel of every dense layer where the options say
/// [`ConvMode::Auto`]: `direct`, `gemm` or `auto`.
pub const CONV_MODE_ENV: &str = "TRIGRASP_GPU_CONV";

/// The fewest input channels of a spatial (larger than 1x1) layer that [`ConvMode::Auto`] runs
/// as a GEMM (the module's rule: below it, the image stem).
pub const GEMM_MIN_SPATIAL_INPUTS: usize = 4;

/// How the dense (ungrouped) convolutions choose their kernel.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum ConvMode {
    /// By [`ConvKernel::of`]'s rule (or as `TRIGRASP_GPU_CONV` says, when it is set).
    #[default]
    Auto,
    /// Every dense layer on the direct kernel.
    Direct,
    /// Every dense layer as an implicit GEMM (where the adapter fits a tiling).
    Gemm,
}

impl FromStr for ConvMode {
    type Err = GpuError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "auto" => Ok(Self::Auto),
            "direct" => Ok(Self::Direct),
            "gemm" => Ok(Self::Gemm),
            other => Err(GpuError::UnknownConvMode(other.to_string())),
        }
    }
}

impl ConvMode {
    /// Lower-case name (`auto`, `direct`, `gemm`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::Direct => "direct",
            Self::Gemm => "gemm",
        }
    }

    /// The mode in effect: `self`, except that [`ConvMode::Auto`] defers to
    /// `TRIGRASP_GPU_CONV` when that is set (the one place the variable is read); an unknown
    /// value is an error.
    pub fn resolve(self) -> Result<Self, GpuError> {
        match (self, std::env::var(CONV_MODE_ENV)) {
            (Self::Auto, Ok(value)) if !value.trim().is_empty() => value.parse(),
            (mode, _) => Ok(mode),
        }
    }
}

/// The kernel a convolution layer runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ConvKernel {
    /// `conv2d_blocked`: direct convolution, 4 pixels x 4 channels per invocation, any groups.
    Direct,
    /// `conv2d_depthwise`: one channel per input channel.
    Depthwise,
    /// `conv_gemm`: implicit GEMM with workgroup-memory tiles.
    Gemm,
}

impl ConvKernel {
    /// The kernel of a layer with `spec` under `mode` (the module's rule); [`ConvMode::Auto`]
    /// here is the rule itself (resolve the environment first: [`ConvMode::resolve`]).
    pub fn of(spec: &Conv2dSpec, mode: ConvMode) -> Self {
        if spec.is_depthwise() {
            return Self::Depthwise;
        }
        if spec.groups != 1 {
            return Self::Direct;
        }
        let stem = spec.kernel != (1, 1) && spec.in_channels < GEMM_MIN_SPATIAL_INPUTS;
        match mode {
            ConvMode::Direct => Self::Direct,
            ConvMode::Gemm => Self::Gemm,
            ConvMode::Auto if stem => Self::Direct,
            ConvMode::Auto => Self::Gemm,
        }
    }

    /// Lower-case name (`direct`, `depthwise`, `gemm`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Direct => "direct",
            Self::Depthwise => "depthwise",
            Self::Gemm => "gemm",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::Activation;

    #[test]
    fn the_rule_by_layer_shape() {
        let auto = ConvMode::Auto;
        let stem = Conv2dSpec::new(3, 32, 3).stride(2).padding(1).activation(Activation::Relu6);
        let expand = Conv2dSpec::new(32, 192, 1);
        let depthwise = Conv2dSpec::new(144, 144, 3).groups(144).padding(1);
        let grouped = Conv2dSpec::new(8, 16, 3).groups(2).padding(1);
        let aspp_1x1 = Conv2dSpec::new(320, 256, 1);
        let atrous = Conv2dSpec::new(320, 256, 3).dilation(6).padding(6);
        let head = Conv2dSpec::new(304, 64, 3).padding(1);
        let narrow_1x1 = Conv2dSpec::new(16, 96, 1);
        let few_inputs_1x1 = Conv2dSpec::new(3, 8, 1);
        assert_eq!(ConvKernel::of(&stem, auto), ConvKernel::Direct);
        // A 1x1 over few channels still reads each input once: GEMM.
        assert_eq!(ConvKernel::of(&few_inputs_1x1, auto), ConvKernel::Gemm);
        assert_eq!(ConvKernel::of(&depthwise, auto), ConvKernel::Depthwise);
        assert_eq!(ConvKernel::of(&grouped, auto), ConvKernel::Direct);
        for dense in [expand, narrow_1x1, aspp_1x1, atrous, head] {
            assert_eq!(ConvKernel::of(&dense, auto), ConvKernel::Gemm, "{dense:?}");
            assert_eq!(ConvKernel::of(&dense, ConvMode::Direct), ConvKernel::Direct);
        }
        // Forcing changes the dense layers only.
        assert_eq!(ConvKernel::of(&stem, ConvMode::Gemm), ConvKernel::Gemm);
        assert_eq!(ConvKernel::of(&depthwise, ConvMode::Gemm), ConvKernel::Depthwise);
        assert_eq!(ConvKernel::of(&grouped, ConvMode::Gemm), ConvKernel::Direct);
    }

    #[test]
    fn modes_parse_and_unknown_ones_are_errors() {
        for mode in [ConvMode::Auto, ConvMode::Direct, ConvMode::Gemm] {
            assert_eq!(mode.name().parse::<ConvMode>().unwrap(), mode);
        }
        assert_eq!(" GEMM ".parse::<ConvMode>().unwrap(), ConvMode::Gemm);
        let e = "tiled".parse::<ConvMode>().unwrap_err();
        assert!(e.to_string().contains("tiled") && e.to_string().contains("direct"), "{e}");
        // Explicit modes never read the environment.
        assert_eq!(ConvMode::Direct.resolve().unwrap(), ConvMode::Direct);
        assert_eq!(ConvMode::Gemm.resolve().unwrap(), ConvMode::Gemm);
    }
}
