//! Runs a plan on the native CPU kernels: every value preallocated when the plan is prepared,
//! so an inference allocates nothing but its output copies. Besides the whole plan it can run
//! all but the angle and width heads and then evaluate those at chosen pixels
//! ([`super::peak_heads`]).

use super::graph::{Network, Node, Plan, ValueId};
use super::peak_heads::{chain_at, HeadSample};
use super::{MapOutputs, ModelError};
use crate::native::{conv2d_native_into, ConvScratch, NativeOptions, PackedConv};
use crate::ops::concat::copy_channels_cpu_into;
use crate::ops::pool::{broadcast_plane_cpu_into, global_avg_pool_cpu, max_pool2d_cpu_into};
use crate::ops::resize::resize_bilinear_cpu_into;
use crate::ops::ChannelOffset;
use crate::tensor::Tensor;

/// A plan with its value arena and scratch space.
pub struct NativePlan {
    values: Vec<Tensor>,
    scratch: ConvScratch,
    options: NativeOptions,
    /// Per network layer: its weights packed for the bf16 path (filled on first use).
    packed: Vec<PackedConv>,
    /// Seconds spent in each plan node, summed over runs, while profiling.
    profile: Option<Vec<f64>>,
}

fn output_of(node: &Node) -> ValueId {
    match node {
        Node::Conv { output, .. }
        | Node::Resize { output, .. }
        | Node::GlobalAvgPool { output, .. }
        | Node::Broadcast { output, .. }
        | Node::MaxPool { output, .. } => *output,
    }
}

impl NativePlan {
    /// Allocates the plan's values.
    pub fn new(plan: &Plan, options: NativeOptions) -> Self {
        Self { values: plan.values.iter().map(|s| Tensor::zeros(*s)).collect(), scratch: ConvScratch::default(), options, packed: Vec::new(), profile: None }
    }

    /// Starts summing the time of every plan node from the next run on (for benchmarks; the
    /// clock reads cost a little).
    pub fn enable_profile(&mut self, plan: &Plan) {
        self.profile = Some(vec![0.0; plan.nodes.len()]);
    }

    /// The seconds summed per plan node (in `plan.nodes` order) since profiling was enabled.
    pub fn profile(&self) -> Option<&[f64]> {
        self.profile.as_deref()
    }

    /// Runs one inference.
    pub fn run(&mut self, network: &Network, plan: &Plan, input: &Tensor) -> Result<MapOutputs, ModelError> {
        self.execute(network, plan, input, plan.nodes.iter().enumerate())?;
        let o = plan.outputs;
        Ok(MapOutputs {
            confidence: self.values[o.confidence.0].clone(),
            angle: self.values[o.angle.0].clone(),
            width: self.values[o.width.0].clone(),
        })
    }

    /// Runs the plan without the angle and width heads; returns the confidence logits. The
    /// decoder features stay in the arena for [`Self::heads_at`].
    pub fn run_confidence(&mut self, network: &Network, plan: &Plan, input: &Tensor) -> Result<Tensor, ModelError> {
        self.execute(network, plan, input, plan.nodes_without_angle_width())?;
        Ok(self.values[plan.outputs.confidence.0].clone())
    }

    /// The angle logits and width at output pixels `(x, y)` of batch item `item`, from the
    /// features of the last [`Self::run_confidence`] (or [`Self::run`]).
    pub fn heads_at(&mut self, network: &Network, plan: &Plan, item: usize, points: &[(usize, usize)]) -> Result<Vec<HeadSample>, ModelError> {
        let features = &self.values[plan.heads.features.0];
        points
            .iter()
            .map(|&p| {
                let angle = chain_at(network, &plan.heads.angle, features, item, p, &mut self.scratch, self.options, &self.packed)?;
                let width = chain_at(network, &plan.heads.width, features, item, p, &mut self.scratch, self.options, &self.packed)?;
                Ok(HeadSample { angle, width: width[0] })
            })
            .collect()
    }

    fn execute<'p>(&mut self, network: &Network, plan: &Plan, input: &Tensor, nodes: impl Iterator<Item = (usize, &'p Node)>) -> Result<(), ModelError> {
        let slot = &mut self.values[plan.input.0];
        if input.shape() != slot.shape() {
            return Err(ModelError::Graph(format!("input {} does not match the plan's {}", input.shape(), slot.shape())));
        }
        slot.data_mut().copy_from_slice(input.data());
        if self.packed.len() < network.layers.len() {
            self.packed.resize_with(network.layers.len(), PackedConv::default);
        }
        for (index, node) in nodes {
            let started = self.profile.is_some().then(std::time::Instant::now);
            let out_id = output_of(node);
            // Nodes never read the value they write: move it out while writing.
            let mut out = std::mem::replace(&mut self.values[out_id.0], Tensor::zeros(crate::tensor::Shape::new(0, 0, 0, 0)));
            let v = &self.values;
            let result = match node {
                Node::Conv { layer, input, residual, offset, .. } => {
                    let l = &network.layers[layer.0];
                    let residual = residual.map(|r| &v[r.0]);
                    let packed = Some(&self.packed[layer.0]);
                    conv2d_native_into(&v[input.0], &l.weights, &l.spec, residual, &mut out, *offset, &mut self.scratch, self.options, packed)
                        .map_err(|e| ModelError::Graph(format!("{}: {e}", l.name)))
                }
                Node::Resize { spec, input, offset, .. } => resize_bilinear_cpu_into(&v[input.0], spec, &mut out, *offset).map_err(Into::into),
                Node::GlobalAvgPool { input, .. } => {
                    copy_channels_cpu_into(&global_avg_pool_cpu(&v[input.0]), &mut out, ChannelOffset(0)).map_err(Into::into)
                }
                Node::Broadcast { input, offset, .. } => broadcast_plane_cpu_into(&v[input.0], &mut out, *offset).map_err(Into::into),
                Node::MaxPool { spec, input, .. } => max_pool2d_cpu_into(&v[input.0], spec, &mut out, ChannelOffset(0)).map_err(Into::into),
            };
            self.values[out_id.0] = out;
            if let (Some(started), Some(profile)) = (started, &mut self.profile) {
                profile[index] += started.elapsed().as_secs_f64();
            }
            result?;
        }
        Ok(())
    }
}
