//! Runs a plan on the CPU twins of the kernels.

use super::concat::copy_channels_cpu_into;
use super::conv2d::conv2d_cpu_into;
use super::pool::{broadcast_plane_cpu_into, global_avg_pool_cpu, max_pool2d_cpu_into};
use super::resize::resize_bilinear_cpu_into;
use crate::backend::BackendError;
use crate::model::graph::{Network, Node, Plan};
use crate::model::MapOutputs;
use crate::ops::ChannelOffset;
use crate::tensor::Tensor;

/// Executes `plan` of `network` on `input`.
pub fn run(network: &Network, plan: &Plan, input: &Tensor) -> Result<MapOutputs, BackendError> {
    if input.shape() != plan.values[plan.input.0] {
        return Err(BackendError::Internal(format!(
            "input {} does not match the plan's {}",
            input.shape(),
            plan.values[plan.input.0]
        )));
    }
    let mut values: Vec<Option<Tensor>> = vec![None; plan.values.len()];
    values[plan.input.0] = Some(input.clone());
    for node in &plan.nodes {
        // Every node writes a value other than the ones it reads: take it out while writing.
        let output_id = node.output();
        let mut out =
            values[output_id.0].take().unwrap_or_else(|| Tensor::zeros(plan.values[output_id.0]));
        let get = |id: crate::model::graph::ValueId| {
            values[id.0].as_ref().ok_or_else(|| {
                BackendError::Internal(format!("value {} read before written", id.0))
            })
        };
        match node {
            Node::Conv { layer, input, residual, offset, .. } => {
                let layer = &network.layers[layer.0];
                let residual = residual.map(get).transpose()?;
                conv2d_cpu_into(
                    get(*input)?,
                    &layer.weights,
                    &layer.spec,
                    residual,
                    &mut out,
                    *offset,
                )
                .map_err(|e| BackendError::Internal(format!("{}: {e}", layer.name)))?;
            }
            Node::Resize { spec, input, offset, .. } => {
                resize_bilinear_cpu_into(get(*input)?, spec, &mut out, *offset)?
            }
            Node::GlobalAvgPool { input, .. } => copy_channels_cpu_into(
                &global_avg_pool_cpu(get(*input)?),
                &mut out,
                ChannelOffset(0),
            )?,
            Node::Broadcast { input, offset, .. } => {
                broadcast_plane_cpu_into(get(*input)?, &mut out, *offset)?
            }
            Node::MaxPool { spec, input, .. } => {
                max_pool2d_cpu_into(get(*input)?, spec, &mut out, ChannelOffset(0))?
            }
        }
        values[output_id.0] = Some(out);
    }
    let mut take = |id: crate::model::graph::ValueId| {
        values[id.0]
            .take()
            .ok_or_else(|| BackendError::Internal("an output was never written".into()))
    };
    Ok(MapOutputs {
        confidence: take(plan.outputs.confidence)?,
        angle: take(plan.outputs.angle)?,
        width: take(plan.outputs.width)?,
    })
}
