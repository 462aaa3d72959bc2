//! A layer's weights in the layouts the bf16 kernels multiply, packed once per layer and kept
//! as long as the weights live: the planar layout's AMX A operands and Winograd-transformed f32
//! weights ([`PackedConv`]) and the
//! channels-last kernels' W operands and biases ([`LayerWeights`], one of a `PackedConv`'s
//! layouts). Both layouts' kernels read these; the weights depend on neither.

use std::sync::OnceLock;

use super::amx::{self, PackedA};
use super::channels_last::CHANNEL_ALIGN;
use super::simd::split_order;
use super::strategy::ChannelsLastKind;
use super::winograd::transform_weights;
use crate::ops::conv2d::{Conv2dSpec, Conv2dWeights};

/// A layer's weights in the tile layouts of the bf16 path, packed on first use: the whole
/// `out x (in * taps)` matrix (1x1 and im2col convolutions), one `out x in` matrix per tap
/// (the per-tap path), the channels-last kernels' layout, and the f32 weights transformed for
/// Winograd (the f32 3x3 layers [`super::ConvStrategy::Winograd`] runs). Keep one per layer for as long
/// as its weights live.
#[derive(Default)]
pub struct PackedConv {
    whole: OnceLock<PackedA>,
    taps: OnceLock<Vec<PackedA>>,
    channels_last: OnceLock<LayerWeights>,
    winograd: OnceLock<Vec<f32>>,
    f32_taps: OnceLock<Vec<f32>>,
}

impl PackedConv {
    /// The whole `m x k` weight matrix (row `i` the weights of output channel `i`).
    pub(super) fn whole(&self, weights: &Conv2dWeights, m: usize, k: usize) -> &PackedA {
        self.whole.get_or_init(|| PackedA::new(m, k, |i, kk| weights.weight[i * k + kk]))
    }

    /// The layer's weights for its channels-last kernel of `kind` ([`LayerWeights::new`]; a
    /// layer runs as one kind only).
    pub fn channels_last(
        &self,
        spec: &Conv2dSpec,
        weights: &Conv2dWeights,
        kind: ChannelsLastKind,
    ) -> &LayerWeights {
        self.channels_last.get_or_init(|| LayerWeights::new(spec, weights, kind))
    }

    /// The f32 weights of a 3x3 layer of `m` outputs and `ipg` inputs transformed for Winograd's
    /// F(4x4, 3x3) ([`super::winograd`]).
    pub(super) fn winograd(&self, weights: &Conv2dWeights, m: usize, ipg: usize) -> &[f32] {
        self.winograd.get_or_init(|| transform_weights(&weights.weight, m, ipg))
    }

    /// The f32 weights as one row-major `m x ipg` matrix per group and tap (`m` outputs and
    /// `ipg` inputs a group, `taps` taps each), group `g`'s tap `t` at `(g taps + t) m ipg`:
    /// what the f32 per-tap and valid-taps kernels multiply, read in place of every
    /// `taps`-th weight.
    pub(super) fn f32_taps(
        &self,
        weights: &Conv2dWeights,
        m: usize,
        ipg: usize,
        taps: usize,
    ) -> &[f32] {
        self.f32_taps.get_or_init(|| {
            let mut out = vec![0.0f32; weights.weight.len()];
            let group = m * ipg;
            for (row, tap_weights) in weights.weight.chunks_exact(taps).enumerate() {
                let (g, within) = (row / group, row % group);
                for (t, &value) in tap_weights.iter().enumerate() {
                    out[(g * taps + t) * group + within] = value;
                }
            }
            out
        })
    }

    /// One `m x ipg` matrix per kernel tap (the per-tap path).
    pub(super) fn taps(
        &self,
        weights: &Conv2dWeights,
        m: usize,
        ipg: usize,
        taps: usize,
    ) -> &[PackedA] {
        self.taps.get_or_init(|| {
            (0..taps)
                .map(|t| PackedA::new(m, ipg, |i, ic| weights.weight[(i * ipg + ic) * taps + t]))
                .collect()
        })
    }
}

/// A layer's weights in the channels-last kernels' layouts, with its bias, padded to whole
/// tiles of output channels.
pub struct LayerWeights {
    pub(super) kind: ChannelsLastKind,
    /// Products: the `k x stride` weight matrix as [`amx::pack_weight_blocks`] lays it out.
    /// Depthwise: empty.
    pub(super) pairs: Vec<u32>,
    /// Rows of the product (values summed per output, padded to whole tiles; for the per-tap
    /// products all taps' rows, the input's stride each).
    pub(super) k: usize,
    /// Depthwise: weight of tap `t`, channel `c` at `taps[t * stride + c]`. Planar input
    /// ([`ChannelsLastKind::PlanarInput`]): the `k x stride` matrix, bf16-rounded, row-major.
    pub(super) taps: Vec<f32>,
    pub(super) bias: Vec<f32>,
    pub(super) stride: usize,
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
