//! The planar f32 convolution: checks the call, picks the layer's [`ConvStrategy`], runs it
//! per image (and per group). The strategies' kernels: [`crate::backend::native::layers::depthwise`],
//! [`crate::backend::native::layers::few_outputs`], [`crate::backend::native::layers::per_tap`], [`crate::backend::native::kernels::winograd`], [`crate::backend::native::layers::pixel_chunks`]
//! (1x1 and im2col); every GEMM covers at most a chunk of output pixels (or a block of tiles). With [`crate::backend::native::Precision::Bf16`] (AMX hosts) the
//! dense strategies multiply bf16 tiles instead ([`crate::backend::native::kernels::amx`]), with the weights packed once
//! per layer ([`PackedConv`]).

use crate::backend::native::kernels::epilogue::Finish;
use crate::backend::native::kernels::group::GroupInput;
use crate::backend::native::kernels::winograd::winograd;
use crate::backend::native::layers::depthwise::depthwise;
use crate::backend::native::layers::few_outputs::few_outputs;
use crate::backend::native::layers::packing::PackedConv;
use crate::backend::native::layers::per_tap::{per_tap, per_tap_bf16};
use crate::backend::native::layers::pixel_chunks::{pixel_chunks, GroupWeights};
use crate::backend::native::layers::strategy::ConvStrategy;
use crate::backend::native::layers::valid_taps::valid_taps;
use crate::backend::native::runtime::scratch::ConvScratch;
use crate::backend::native::NativeOptions;
use crate::ops::conv2d::{check_call, Conv2dSpec, Conv2dWeights};
use crate::ops::{ChannelOffset, OpError};
use crate::tensor::Tensor;

/// One convolution layer's call: layer `spec` with `weights` on `input`, plus `residual`
/// (`None`: none) before the activation, into channels `offset..` of `out`.
pub struct ConvCall<'a> {
    /// The layer's input, `[N, C, H, W]`.
    pub input: &'a Tensor,
    /// The layer's weights and biases.
    pub weights: &'a Conv2dWeights,
    /// The layer.
    pub spec: &'a Conv2dSpec,
    /// Added before the activation, if the layer has a residual (the output's shape).
    pub residual: Option<&'a Tensor>,
    /// The tensor written, at channels `offset..`.
    pub out: &'a mut Tensor,
    /// The first channel of `out` the layer writes.
    pub offset: ChannelOffset,
}

/// Native convolution `call`: same contract as
/// [`crate::backend::reference::conv2d::conv2d_cpu_into`], computed through GEMM. With
/// [`crate::backend::native::Precision::Bf16`] on an AMX host, dense layers of at least 16 output channels
/// multiply in bf16 (`packed` keeps their packed weights between calls; `None` packs them for
/// this call).
pub fn conv2d_native_into(
    call: ConvCall,
    scratch: &mut ConvScratch,
    options: NativeOptions,
    packed: Option<&PackedConv>,
) -> Result<(), OpError> {
    let ConvCall { input, weights, spec, residual, out, offset } = call;
    let is = input.shape();
    let os = check_call(spec, is, Some(weights), residual.map(Tensor::shape), out.shape(), offset)?;
    let strategy = ConvStrategy::of(spec, is, options);
    let total = out.shape();
    let plane = os.h * os.w;
    let (ipg, opg) = (spec.in_per_group(), spec.out_per_group());
    let k = ipg * spec.kernel.0 * spec.kernel.1;
    let this_call = PackedConv::default();
    let packed = packed.unwrap_or(&this_call);
    let threads = options.threads;
    for n in 0..is.n {
        let image = &input.data()[n * is.c * is.h * is.w..][..is.c * is.h * is.w];
        let start = total.index(n, offset.0, 0, 0);
        let dst = &mut out.data_mut()[start..start + os.c * plane];
        let residual = residual.map(|r| &r.data()[n * os.c * plane..][..os.c * plane]);
        let finish = Finish { bias: &weights.bias, residual, plane, activation: spec.activation };
        if !strategy.finishes_itself() {
            finish.seed(dst);
        }
        if strategy == ConvStrategy::Depthwise {
            depthwise(image, is, os, spec, &weights.weight, dst, &finish);
        } else {
            for g in 0..spec.groups {
                let lhs = &weights.weight[g * opg * k..(g + 1) * opg * k];
                let group_dst = &mut dst[g * opg * plane..(g + 1) * opg * plane];
                let group = GroupInput { image, is, os, spec, first_channel: g * ipg };
                match strategy {
                    ConvStrategy::FewOutputs => {
                        let group_input = &image[g * ipg * plane..(g + 1) * ipg * plane];
                        few_outputs(group_input, lhs, group_dst, plane, threads)
                    }
                    ConvStrategy::PerTap | ConvStrategy::ValidTaps => {
                        let taps = spec.kernel.0 * spec.kernel.1;
                        let all = packed.f32_taps(weights, opg, ipg, taps);
                        let taps = &all[g * taps * opg * ipg..][..taps * opg * ipg];
                        if strategy == ConvStrategy::PerTap {
                            per_tap(group, taps, group_dst, scratch, threads)
                        } else {
                            valid_taps(group, taps, group_dst, scratch, threads)
                        }
                    }
                    ConvStrategy::Winograd => {
                        let u = packed.winograd(weights, opg, ipg);
                        winograd(group, u, group_dst, scratch, threads)
                    }
                    ConvStrategy::PerTapBf16 => {
                        let taps = packed.taps(weights, opg, ipg, spec.kernel.0 * spec.kernel.1);
                        per_tap_bf16(group, taps, group_dst, &finish, scratch, threads)
                    }
                    ConvStrategy::Pointwise
                    | ConvStrategy::PointwiseBf16
                    | ConvStrategy::Im2col
                    | ConvStrategy::Im2colBf16 => {
                        let whole = strategy.is_bf16().then(|| packed.whole(weights, opg, k));
                        let pointwise = matches!(
                            strategy,
                            ConvStrategy::Pointwise | ConvStrategy::PointwiseBf16
                        );
                        let weights = GroupWeights { rows: lhs, packed: whole };
                        pixel_chunks(
                            group, weights, pointwise, group_dst, &finish, scratch, threads,
                        )
                    }
                    ConvStrategy::Depthwise => unreachable!("depthwise layers run whole, above"),
                }
            }
        }
        if !strategy.finishes_itself() {
            finish.activate(dst);
        }
    }
    Ok(())
}
