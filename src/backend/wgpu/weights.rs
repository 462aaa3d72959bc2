//! A network's weights uploaded to the device once ([`GpuWeights`]), each layer in the layout
//! of the kernel it runs on; every prepared plan and the detector's path share them.

use super::ops::conv2d::GpuConv2dWeights;
use super::{ConvMode, GpuContext, GpuPrecision};
use crate::backend::BackendError;
use crate::model::graph::{LayerId, Network};

/// A network's weights on the device, shared by its prepared plans.
pub struct GpuWeights {
    layers: Vec<GpuConv2dWeights>,
    precision: GpuPrecision,
}

impl GpuWeights {
    /// Uploads every layer of `network` in `precision`, each for the kernel `conv` gives it.
    pub fn upload(
        ctx: &GpuContext,
        network: &Network,
        precision: GpuPrecision,
        conv: ConvMode,
    ) -> Result<Self, BackendError> {
        let layers = network
            .layers
            .iter()
            .map(|l| {
                GpuConv2dWeights::with_mode(ctx, l.spec, &l.weights, precision, conv)
                    .map_err(|e| BackendError::Internal(format!("{}: {e}", l.name)))
            })
            .collect::<Result<_, _>>()?;
        Ok(Self { layers, precision })
    }

    /// The precision every layer is stored in.
    pub(super) fn precision(&self) -> GpuPrecision {
        self.precision
    }

    /// The weights of `layer`.
    pub(super) fn layer(&self, layer: LayerId) -> &GpuConv2dWeights {
        &self.layers[layer.0]
    }
}
