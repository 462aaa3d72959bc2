//! A layer's weights in the layouts the bf16 kernels multiply, packed once per layer and kept
//! as long as the weights live: the planar layout's AMX A operands and Winograd-transformed f32
//! weights ([`PackedConv`]) and the
//! channels-last kernels' W operands and biases ([`LayerWeights`], one of a `PackedConv`'s
//! layouts). Both layouts' kernels read these; the weights depend on neither.

use std::sync::OnceLock;

use crate::backend::native::channels_last::ChannelsLastKind;
use crate::backend::native::channels_last::LayerWeights;
use crate::backend::native::kernels::amx::PackedA;
use crate::backend::native::kernels::winograd::transform_weights;
use crate::ops::conv2d::{Conv2dSpec, Conv2dWeights};

/// A layer's weights in the tile layouts of the bf16 path, packed on first use: the whole
/// `out x (in * taps)` matrix (1x1 and im2col convolutions), one `out x in` matrix per tap
/// (the per-tap path), the channels-last kernels' layout, and the f32 weights transformed for
/// Winograd (the f32 3x3 layers [`crate::backend::native::ConvStrategy::Winograd`] runs). Keep one per layer for as long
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
    pub(crate) fn whole(&self, weights: &Conv2dWeights, m: usize, k: usize) -> &PackedA {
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
    /// F(4x4, 3x3) ([`crate::backend::native::kernels::winograd`]).
    pub(crate) fn winograd(&self, weights: &Conv2dWeights, m: usize, ipg: usize) -> &[f32] {
        self.winograd.get_or_init(|| transform_weights(&weights.weight, m, ipg))
    }

    /// The f32 weights as one row-major `m x ipg` matrix per group and tap (`m` outputs and
    /// `ipg` inputs a group, `taps` taps each), group `g`'s tap `t` at `(g taps + t) m ipg`:
    /// what the f32 per-tap and valid-taps kernels multiply, read in place of every
    /// `taps`-th weight.
    pub(crate) fn f32_taps(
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
    pub(crate) fn taps(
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
