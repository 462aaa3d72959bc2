//! Runs a plan on wgpu: weights uploaded once, every value a device buffer allocated when the
//! plan is prepared, every dispatch prepared once; an inference is one upload, one compute
//! pass, one submit and the read-back of the three outputs. The detector's path (`grasp_points`:
//! peaks and heads found on the device, a few hundred bytes read back) is `super::detect`.
//! While profiling, the pass carries timestamps between its dispatches (or becomes a pass per
//! node: `profile.rs`).
//! Weights and values are stored in the weights' [`GpuPrecision`]; the input is converted on
//! upload, the outputs on read-back.

use std::sync::Arc;

use super::detect::DetectPath;
use super::ops::conv2d::conv2d_gpu;
use super::ops::peaks::PeakRecords;
use super::ops::pool::{broadcast_plane_gpu, global_avg_pool_gpu, max_pool2d_gpu};
use super::ops::resize::resize_bilinear_gpu;
use super::profile::GpuProfiler;
use super::weights::GpuWeights;
use super::{Gather, GpuContext, GpuTensor, PlanTraffic, PreparedDispatch, Readback};
use crate::backend::{
    check_head_points, grasp_points_on_host, BackendError, Features, GraspPoints, HeadEvaluation,
    HeadSample, HeadSource, PreparedPlan,
};
use crate::model::graph::{Network, Node, Plan, ValueId};
use crate::model::MapOutputs;
use crate::ops::peaks::PeakSearch;
use crate::ops::ChannelOffset;
use crate::tensor::Tensor;

/// A plan ready to run on the device.
pub struct GpuPlan {
    ctx: Arc<GpuContext>,
    input: ValueId,
    values: Vec<GpuTensor>,
    dispatches: Vec<PreparedDispatch>,
    outputs: [(ValueId, Readback); 3],
    /// The values [`HeadSource::heads_at`] gathers from the angle and width maps (grown to the
    /// largest request).
    gather: Option<Gather>,
    /// Timestamps around every dispatch, once profiling is enabled.
    profiler: Option<GpuProfiler>,
    /// The detector's path: peaks and heads on the device.
    detect: DetectPath,
    /// Bytes the last run read back.
    read_back_bytes: u64,
}

impl GpuPlan {
    /// Allocates the plan's values and prepares its dispatches.
    pub fn new(
        ctx: Arc<GpuContext>,
        weights: &GpuWeights,
        network: &Network,
        plan: &Plan,
    ) -> Result<Self, BackendError> {
        let precision = weights.precision();
        let values = plan
            .values
            .iter()
            .map(|s| GpuTensor::new(&ctx, *s, precision))
            .collect::<Result<Vec<_>, _>>()?;
        let dispatches = {
            let v = |id: ValueId| &values[id.0];
            plan.nodes
                .iter()
                .map(|node| -> Result<PreparedDispatch, BackendError> {
                    Ok(match node {
                        Node::Conv { layer, input, residual, output, offset } => conv2d_gpu(
                            &ctx,
                            v(*input),
                            weights.layer(*layer),
                            residual.map(v),
                            v(*output),
                            *offset,
                        )
                        .map_err(|e| {
                            BackendError::Internal(format!("{}: {e}", network.layers[layer.0].name))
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
        let readback = |id: ValueId| (id, Readback::new(&ctx, plan.values[id.0], precision));
        let outputs = [readback(o.confidence), readback(o.angle), readback(o.width)];
        let detect = DetectPath::new(&ctx, weights, plan, &values)?;
        Ok(Self {
            ctx,
            input: plan.input,
            values,
            dispatches,
            outputs,
            gather: None,
            profiler: None,
            detect,
            read_back_bytes: 0,
        })
    }

    /// What one forward records and moves: dispatches, bytes up, bytes back, bytes bound.
    pub fn traffic(&self) -> PlanTraffic {
        let bytes = |v: &GpuTensor| v.precision.words_bytes(v.shape.len());
        let [c, a, w] = &self.outputs;
        let (c, a, w) = (&self.values[c.0 .0], &self.values[a.0 .0], &self.values[w.0 .0]);
        PlanTraffic {
            nodes: self.dispatches.len(),
            dispatches: self.dispatches.len(),
            detector_dispatches: self.detect.dispatches(self.dispatches.len()),
            upload_bytes: bytes(&self.values[self.input.0]),
            dense_readback_bytes: bytes(c) + bytes(a) + bytes(w),
            batch: c.shape.n,
            peak_record_bytes: (PeakRecords::PEAK_WORDS + a.shape.c + 1) as u64 * 4,
            bound_bytes_per_node: self.dispatches.iter().map(|d| d.bound_bytes).collect(),
        }
    }

    /// Runs one inference.
    fn infer(&mut self, input: &Tensor) -> Result<MapOutputs, BackendError> {
        self.submit(input, 3)?;
        let [c, a, w] = &self.outputs;
        self.read_back_bytes = [c, a, w].iter().map(|o| o.1.bytes()).sum();
        Ok(MapOutputs {
            confidence: c.1.read(&self.ctx)?,
            angle: a.1.read(&self.ctx)?,
            width: w.1.read(&self.ctx)?,
        })
    }

    /// One upload, one compute pass over every dispatch, the copies of the first `maps` outputs
    /// (confidence, angle, width) to their read-back buffers, one submit.
    /// While profiling, the pass carries timestamps (or is a pass per node), read after the
    /// submit.
    fn submit(&mut self, input: &Tensor, maps: usize) -> Result<(), BackendError> {
        let mut encoder = self.encode(input, |_| false, |_| Ok(()))?;
        for (id, readback) in self.outputs.iter().take(maps) {
            readback.record_copy(&mut encoder, &self.values[id.0])?;
        }
        self.ctx.queue.submit([encoder.finish()]);
        self.collect_profile()
    }

    /// Adds the last submission's node times to the profile, while profiling.
    fn collect_profile(&mut self) -> Result<(), BackendError> {
        if let Some(profiler) = &mut self.profiler {
            profiler.collect(&self.ctx)?;
        }
        Ok(())
    }

    /// Uploads `input` and encodes one compute pass over every dispatch but the nodes `skip`
    /// names, then what `after` records into the same pass (while profiling: the profiled
    /// pass or passes of the nodes, then `after` in a pass of its own).
    fn encode(
        &self,
        input: &Tensor,
        skip: impl Fn(usize) -> bool,
        after: impl FnOnce(&mut wgpu::ComputePass<'_>) -> Result<(), BackendError>,
    ) -> Result<wgpu::CommandEncoder, BackendError> {
        self.values[self.input.0].write(&self.ctx, input)?;
        let mut encoder = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("gnac") });
        if let Some(profiler) = &self.profiler {
            profiler.record(&mut encoder, &self.dispatches, &skip);
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("gnac detector"),
                timestamp_writes: None,
            });
            after(&mut pass)?;
            drop(pass);
            return Ok(encoder);
        }
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("gnac"),
                timestamp_writes: None,
            });
            for (i, d) in self.dispatches.iter().enumerate() {
                if !skip(i) {
                    d.record(&mut pass);
                }
            }
            after(&mut pass)?;
        }
        Ok(encoder)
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
        self.read_back_bytes = self.outputs[0].1.bytes();
        Ok(Features::new(confidence, GatheredHeads { plan: self }))
    }

    /// Times each dispatch with timestamp queries, where the device has them.
    fn enable_profile(&mut self) -> bool {
        if self.profiler.is_none() {
            self.profiler = GpuProfiler::new(&self.ctx, self.dispatches.len()).ok();
        }
        self.profiler.is_some()
    }

    fn profile(&self) -> Option<&[f64]> {
        self.profiler.as_ref().map(GpuProfiler::seconds)
    }

    fn profile_clock(&self) -> Result<String, String> {
        GpuProfiler::clock(&self.ctx)
    }

    fn traffic(&self) -> Option<PlanTraffic> {
        Some(GpuPlan::traffic(self))
    }

    /// One upload, one compute pass (the network, without the dense angle and width heads
    /// under [`HeadEvaluation::AtPeaks`], the peak search and the heads at the peaks), one
    /// small read-back (`super::detect`); a `top_k` past `detect::MAX_DEVICE_TOP_K` is searched
    /// on the host.
    fn grasp_points(
        &mut self,
        input: &Tensor,
        search: &PeakSearch,
        heads: HeadEvaluation,
    ) -> Result<GraspPoints, BackendError> {
        let Some(top_k) = self.detect.device_top_k(search)? else {
            return grasp_points_on_host(self.confidence(input, heads)?, search);
        };
        self.detect.prepare(&self.ctx, &self.values, search, top_k, heads)?;
        let detect = &self.detect;
        let mut encoder =
            self.encode(input, |node| detect.skips(node, heads), |pass| detect.record(pass))?;
        let bytes = detect.record_copy(&mut encoder, top_k)?;
        self.ctx.queue.submit([encoder.finish()]);
        self.read_back_bytes = bytes;
        self.collect_profile()?;
        self.detect.read(&self.ctx, top_k)
    }

    fn read_back_bytes(&self) -> Option<u64> {
        Some(self.read_back_bytes)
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
        if plan.gather.as_ref().is_none_or(|g| g.capacity() < wanted) {
            plan.gather = Some(Gather::new(&plan.ctx, wanted));
        }
        let gather = plan.gather.as_mut().expect("made above");
        gather.clear();
        let mut encoder = plan
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("heads") });
        for &(x, y) in points {
            for c in 0..k {
                gather.record(&mut encoder, angle, a.index(item, c, y, x))?;
            }
            gather.record(&mut encoder, width, width.shape.index(item, 0, y, x))?;
        }
        plan.ctx.queue.submit([encoder.finish()]);
        let values = gather.read(&plan.ctx)?;
        plan.read_back_bytes += wanted as u64 * 4;
        Ok(values
            .chunks_exact(k + 1)
            .map(|v| HeadSample { angle: v[..k].to_vec(), width: v[k] })
            .collect())
    }
}
