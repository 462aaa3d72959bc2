//! Runs a plan on wgpu: weights uploaded once, every value a device buffer allocated when the
//! plan is prepared, every dispatch prepared once; an inference is one upload, one compute
//! pass, one submit and the read-back of the three outputs.

use std::sync::Arc;

use super::ops::conv2d::{conv2d_gpu, GpuConv2dWeights};
use super::ops::pool::{broadcast_plane_gpu, global_avg_pool_gpu, max_pool2d_gpu};
use super::ops::resize::resize_bilinear_gpu;
use super::{GpuContext, GpuTensor, PreparedDispatch, Readback};
use crate::backend::{
    check_head_points, BackendError, Features, HeadEvaluation, HeadSample, HeadSource, PreparedPlan,
};
use crate::model::graph::{Network, Node, Plan, ValueId};
use crate::model::MapOutputs;
use crate::ops::ChannelOffset;
use crate::tensor::{Shape, Tensor};

/// A network's weights on the device, shared by its prepared plans.
pub struct GpuWeights {
    layers: Vec<GpuConv2dWeights>,
}

impl GpuWeights {
    /// Uploads every layer of `network`.
    pub fn upload(ctx: &GpuContext, network: &Network) -> Result<Self, BackendError> {
        let layers = network
            .layers
            .iter()
            .map(|l| {
                GpuConv2dWeights::new(ctx, l.spec, &l.weights)
                    .map_err(|e| BackendError::Graph(format!("{}: {e}", l.name)))
            })
            .collect::<Result<_, _>>()?;
        Ok(Self { layers })
    }
}

/// A plan ready to run on the device.
pub struct GpuPlan {
    ctx: Arc<GpuContext>,
    input: ValueId,
    values: Vec<GpuTensor>,
    dispatches: Vec<PreparedDispatch>,
    outputs: [(ValueId, Readback); 3],
    /// The values [`HeadSource::heads_at`] gathers from the angle and width maps (grown to the
    /// largest request).
    gather: Option<Readback>,
}

impl GpuPlan {
    /// Allocates the plan's values and prepares its dispatches.
    pub fn new(
        ctx: Arc<GpuContext>,
        weights: &GpuWeights,
        network: &Network,
        plan: &Plan,
    ) -> Result<Self, BackendError> {
        let values =
            plan.values.iter().map(|s| GpuTensor::new(&ctx, *s)).collect::<Result<Vec<_>, _>>()?;
        let dispatches = {
            let v = |id: ValueId| &values[id.0];
            plan.nodes
                .iter()
                .map(|node| -> Result<PreparedDispatch, BackendError> {
                    Ok(match node {
                        Node::Conv { layer, input, residual, output, offset } => conv2d_gpu(
                            &ctx,
                            v(*input),
                            &weights.layers[layer.0],
                            residual.map(v),
                            v(*output),
                            *offset,
                        )
                        .map_err(|e| {
                            BackendError::Graph(format!("{}: {e}", network.layers[layer.0].name))
                        })?,
                        Node::Resize { spec, input, output, offset } => {
                            resize_bilinear_gpu(&ctx, v(*input), spec, v(*output), *offset)?
                        }
                        Node::GlobalAvgPool { input, output } => {
                            global_avg_pool_gpu(&ctx, v(*input), v(*output))?
                        }
                        Node::Broadcast { input, output, offset } => {
                            broadcast_plane_gpu(&ctx, v(*input), v(*output), *offset)?
                        }
                        Node::MaxPool { spec, input, output } => {
                            max_pool2d_gpu(&ctx, v(*input), spec, v(*output), ChannelOffset(0))?
                        }
                    })
                })
                .collect::<Result<Vec<_>, _>>()?
        };
        let o = plan.outputs;
        let readback = |id: ValueId| (id, Readback::new(&ctx, plan.values[id.0]));
        let outputs = [readback(o.confidence), readback(o.angle), readback(o.width)];
        Ok(Self { ctx, input: plan.input, values, dispatches, outputs, gather: None })
    }

    /// Runs one inference.
    fn infer(&self, input: &Tensor) -> Result<MapOutputs, BackendError> {
        self.submit(input, 3)?;
        let [c, a, w] = &self.outputs;
        Ok(MapOutputs {
            confidence: c.1.read(&self.ctx)?,
            angle: a.1.read(&self.ctx)?,
            width: w.1.read(&self.ctx)?,
        })
    }

    /// One upload, one compute pass over every dispatch, the copies of the first `maps` outputs
    /// (confidence, angle, width) to their read-back buffers, one submit.
    fn submit(&self, input: &Tensor, maps: usize) -> Result<(), BackendError> {
        self.values[self.input.0].write(&self.ctx, input)?;
        let mut encoder = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("gnac") });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("gnac"),
                timestamp_writes: None,
            });
            for d in &self.dispatches {
                d.record(&mut pass);
            }
        }
        for (id, readback) in self.outputs.iter().take(maps) {
            readback.record_copy(&mut encoder, &self.values[id.0]);
        }
        self.ctx.queue.submit([encoder.finish()]);
        Ok(())
    }
}

impl PreparedPlan for GpuPlan {
    fn run(&mut self, input: &Tensor) -> Result<MapOutputs, BackendError> {
        self.infer(input)
    }

    /// Reads back the confidence map only; the heads at the peaks are gathered on the device
    /// afterwards, a few values each, instead of reading back the angle and width maps
    /// (k + 1 of the 2 + k + 1 channels at full resolution).
    fn confidence(
        &mut self,
        input: &Tensor,
        heads: HeadEvaluation,
    ) -> Result<Features<'_>, BackendError> {
        if heads == HeadEvaluation::Dense {
            return Ok(Features::dense(self.infer(input)?));
        }
        self.submit(input, 1)?;
        let confidence = self.outputs[0].1.read(&self.ctx)?;
        Ok(Features::new(confidence, GatheredHeads { plan: self }))
    }
}

/// The heads of one [`GpuPlan`] run, read at the pixels asked for from the device's maps.
struct GatheredHeads<'a> {
    plan: &'a mut GpuPlan,
}

impl HeadSource for GatheredHeads<'_> {
    fn heads_at(
        &mut self,
        item: usize,
        points: &[(usize, usize)],
    ) -> Result<Vec<HeadSample>, BackendError> {
        let plan = &mut *self.plan;
        let (angle, width) =
            (&plan.values[plan.outputs[1].0 .0], &plan.values[plan.outputs[2].0 .0]);
        let (a, k) = (angle.shape, angle.shape.c);
        check_head_points(a, item, points)?;

        let wanted = points.len() * (k + 1);
        if wanted == 0 {
            return Ok(Vec::new());
        }
        if plan.gather.as_ref().is_none_or(|g| g.len() < wanted) {
            plan.gather = Some(Readback::new(&plan.ctx, Shape::new(1, 1, 1, wanted)));
        }
        let gather = plan.gather.as_ref().expect("made above");
        let mut encoder = plan
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("heads") });
        for (p, &(x, y)) in points.iter().enumerate() {
            for c in 0..k {
                gather.record_copy_value(
                    &mut encoder,
                    angle,
                    a.index(item, c, y, x),
                    p * (k + 1) + c,
                );
            }
            let at = width.shape.index(item, 0, y, x);
            gather.record_copy_value(&mut encoder, width, at, p * (k + 1) + k);
        }
        plan.ctx.queue.submit([encoder.finish()]);
        let values = gather.read(&plan.ctx)?;
        Ok(values.data()[..wanted]
            .chunks_exact(k + 1)
            .map(|v| HeadSample { angle: v[..k].to_vec(), width: v[k] })
            .collect())
    }
}
