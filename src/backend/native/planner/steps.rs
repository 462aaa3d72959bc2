//! The steps a prepared plan runs besides single layers: a fused inverted-residual block
//! ([`FusedStep`]) and a layer on the channels-last layout ([`ChannelsLastStep`]).

use crate::backend::native::channels_last::{
    self, ChannelsLast, ChannelsLastCall, ChannelsLastKind, ConvInput,
};
use crate::backend::native::layers::block::InvertedResidual;
use crate::backend::native::PackedConv;
use crate::backend::BackendError;
use crate::model::graph::{Network, Node, Plan, ValueId};
use crate::ops::ChannelOffset;
use crate::tensor::Tensor;

use super::layout::ChannelsLastLayout;

/// A fused block as one step of a run: its layers, band rows and plan values.
pub(super) struct FusedStep<'a> {
    pub(super) block: InvertedResidual<'a>,
    pub(super) rows: usize,
    pub(super) input: ValueId,
    pub(super) residual: Option<ValueId>,
    pub(super) output: ValueId,
    pub(super) offset: ChannelOffset,
    pub(super) name: &'a str,
}

/// One plan node the layout runs channels-last.
pub(super) struct ChannelsLastStep<'a> {
    pub(super) network: &'a Network,
    pub(super) plan: &'a Plan,
    pub(super) index: usize,
    pub(super) node: &'a Node,
    pub(super) threads: usize,
}

impl ChannelsLastStep<'_> {
    /// Writes the node's output image (its input an image, or planar in `values`), then, after
    /// the value's last writer, its planar copy `out` where planar nodes read it.
    pub(super) fn run(
        &self,
        layout: &mut ChannelsLastLayout,
        packed: &[PackedConv],
        values: &[Tensor],
        out: &mut Tensor,
    ) -> Result<(), BackendError> {
        let out_id = self.node.output();
        let Some(mut image) = layout.images[out_id.0].take() else {
            return Err(BackendError::Internal(
                "a channels-last node's output has no image".into(),
            ));
        };
        let written = self.write(layout, packed, values, &mut image);
        let convert = layout.planar[out_id.0] && layout.last_writer[out_id.0] == Some(self.index);
        let result = written.and_then(|()| {
            if convert {
                image.to_planar_into(out).map_err(Into::into)
            } else {
                Ok(())
            }
        });
        layout.images[out_id.0] = Some(image);
        result
    }

    pub(super) fn write(
        &self,
        layout: &ChannelsLastLayout,
        packed: &[PackedConv],
        values: &[Tensor],
        image: &mut ChannelsLast,
    ) -> Result<(), BackendError> {
        let missing = |what: &str| {
            BackendError::Internal(format!("a channels-last node's {what} has no image"))
        };
        match self.node {
            Node::Conv { layer, input, residual, offset, .. } => {
                let l = &self.network.layers[layer.0];
                let source = layout.images[input.0]
                    .as_ref()
                    .map_or(ConvInput::Planar(&values[input.0]), ConvInput::ChannelsLast);
                let kind = ChannelsLastKind::of(
                    &l.spec,
                    self.plan.values[input.0],
                    layout.images[input.0].is_some(),
                )
                .ok_or_else(|| {
                    BackendError::Internal(format!("{} has no channels-last form here", l.name))
                })?;
                let residual = match residual {
                    Some(r) => {
                        Some(layout.images[r.0].as_ref().ok_or_else(|| missing("residual"))?)
                    }
                    None => None,
                };
                let weights = packed[layer.0].channels_last(&l.spec, &l.weights, kind);
                let call = ChannelsLastCall {
                    input: source,
                    spec: &l.spec,
                    weights,
                    residual,
                    out: image,
                    offset: offset.0,
                };
                channels_last::conv(call, self.threads)
                    .map_err(|e| BackendError::Internal(format!("{}: {e}", l.name)))
            }
            Node::Broadcast { input, offset, .. } => {
                Ok(channels_last::broadcast(&values[input.0], image, offset.0)?)
            }
            Node::Resize { spec, input, offset, .. } => {
                let source = layout.images[input.0].as_ref().ok_or_else(|| missing("input"))?;
                Ok(channels_last::resize_bilinear(source, spec, image, offset.0)?)
            }
            _ => Err(BackendError::Internal(
                "only convolutions, broadcasts and resizes run channels-last".into(),
            )),
        }
    }
}
