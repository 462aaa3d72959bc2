//! A layer's weights in the channels-last kernels' layouts ([`LayerWeights`]), packed once per
//! layer (a planar layer's [`crate::backend::native::PackedConv`] keeps one for its
//! channels-last form).

use super::kind::ChannelsLastKind;
use super::CHANNEL_ALIGN;
use crate::backend::native::kernels::amx;
use crate::backend::native::kernels::simd::split_order;
use crate::ops::conv2d::{Conv2dSpec, Conv2dWeights};

/// A layer's weights in the channels-last kernels' layouts, with its bias, padded to whole
/// tiles of output channels.
pub struct LayerWeights {
    pub(crate) kind: ChannelsLastKind,
    /// Products: the `k x stride` weight matrix as [`amx::pack_weight_blocks`] lays it out.
    /// Depthwise: empty.
    pub(crate) pairs: Vec<u32>,
    /// Rows of the product (values summed per output, padded to whole tiles; for the per-tap
    /// products all taps' rows, the input's stride each).
    pub(crate) k: usize,
    /// Depthwise: weight of tap `t`, channel `c` at `taps[t * stride + c]`. Planar input
    /// ([`ChannelsLastKind::PlanarInput`]): the `k x stride` matrix, bf16-rounded, row-major.
    pub(crate) taps: Vec<f32>,
    pub(crate) bias: Vec<f32>,
    pub(crate) stride: usize,
}

impl LayerWeights {
    /// Packs `weights` of a layer `spec` to run as `kind` (what [`ChannelsLastKind::of`] gives).
    pub fn new(spec: &Conv2dSpec, weights: &Conv2dWeights, kind: ChannelsLastKind) -> Self {
        let stride = spec.out_channels.div_ceil(CHANNEL_ALIGN) * CHANNEL_ALIGN;
        let mut bias = weights.bias.clone();
        bias.resize(stride, 0.0);
        let taps_per_channel = spec.kernel.0 * spec.kernel.1;
        let (mut pairs, mut k, mut taps) = (Vec::new(), 0, Vec::new());
        if kind == ChannelsLastKind::Depthwise {
            // The depthwise kernel loads its channels split by parity: weights and bias alike.
            let mut split = vec![0.0; stride];
            bias.iter().enumerate().for_each(|(c, &v)| split[split_order(c)] = v);
            bias = split;
            taps = vec![0.0; taps_per_channel * stride];
            for (c, w) in weights.weight.chunks(taps_per_channel).enumerate() {
                w.iter().enumerate().for_each(|(t, &v)| taps[t * stride + split_order(c)] = v);
            }
        } else {
            let sums = spec.in_channels * taps_per_channel;
            // The product row of input channel ic, tap t: tap-major, each tap as wide as the
            // input's stride, for the gathered runs, the per-tap and the valid-region products;
            // the planar im2col is channel-major.
            let in_stride = spec.in_channels.div_ceil(CHANNEL_ALIGN) * CHANNEL_ALIGN;
            let (rows_used, row_of): (usize, &dyn Fn(usize, usize) -> usize) = match kind {
                ChannelsLastKind::Dense
                | ChannelsLastKind::PerTap
                | ChannelsLastKind::ValidRegions => {
                    (taps_per_channel * in_stride, &|ic, t| t * in_stride + ic)
                }
                _ => (sums, &|ic, t| ic * taps_per_channel + t),
            };
            k = rows_used.div_ceil(CHANNEL_ALIGN) * CHANNEL_ALIGN;
            // W row kk (one summed value) across the output channels, zero past both ends.
            let mut rows = vec![0.0f32; k * stride];
            for (oc, w) in weights.weight.chunks(sums).enumerate() {
                w.iter().enumerate().for_each(|(i, &v)| {
                    rows[row_of(i / taps_per_channel, i % taps_per_channel) * stride + oc] = v
                });
            }
            if kind == ChannelsLastKind::PlanarInput {
                // The direct planar-input kernel multiplies in f32 registers (channels_last::stem).
                taps = rows.iter().map(|&v| amx::round_to_bf16(v)).collect();
            } else {
                pairs = amx::pack_weight_blocks(k, stride, |kk, oc| rows[kk * stride + oc]);
            }
        }
        Self { kind, pairs, k, taps, bias, stride }
    }
}
