//! Runs a plan on the native CPU kernels: every value preallocated when the plan is prepared,
//! so an inference allocates nothing but the maps it returns. Besides the whole plan it can run
//! all but the angle and width heads and then evaluate those at chosen pixels
//! ([`crate::backend::native::layers::peak_heads`]).

use crate::backend::native::layers::block::InvertedResidual;
use crate::backend::native::layers::peak_heads::{chain_at, FeatureMap, PlanLayers};
use crate::backend::native::layers::siblings::{find_siblings, SiblingConvs};
use crate::backend::native::runtime::team;
use crate::backend::native::{
    conv2d_native_into, for_each_chunk, resize_bilinear_native, resize_bilinear_native_into,
    ConvCall, ConvScratch, NativeOptions, PackedConv,
};
use crate::backend::reference::concat::copy_channels_cpu_into;
use crate::backend::reference::pool::{
    broadcast_plane_cpu_into, global_avg_pool_cpu, max_pool2d_cpu_into,
};
use crate::backend::{BackendError, HeadSample};
use crate::model::graph::{LayerId, Network, Node, Plan, ValueId};
use crate::model::MapOutputs;
use crate::ops::ChannelOffset;
use crate::tensor::{Shape, Tensor};

use super::layout::{find_blocks, handed_out_maps, layer, ChannelsLastLayout};
use super::steps::{ChannelsLastStep, FusedStep};

/// A plan with its value arena and scratch space.
pub struct NativePlan {
    values: Vec<Tensor>,
    scratch: ConvScratch,
    /// One scratch per point [`Self::heads_at`] evaluates at once.
    head_scratch: Vec<ConvScratch>,
    options: NativeOptions,
    /// Per network layer: its weights packed for the bf16 path (packed on first use).
    packed: Vec<PackedConv>,
    /// Seconds spent in each plan node, summed over runs, while profiling.
    profile: Option<Vec<f64>>,
    /// Per plan node: the band rows of the inverted-residual block it starts, which the native
    /// kernels run as one step with the next two nodes (`None`: not a block start).
    block_bands: Vec<Option<usize>>,
    /// The nodes that run channels-last, and their values.
    channels_last: ChannelsLastLayout,
    /// Per plan node: the sibling convolutions it starts, run together when a run computes
    /// all of them (the whole maps: the three heads' first layers).
    siblings: Vec<Option<SiblingConvs>>,
    /// Per value: whether it is a map the plan returns, written whole by one resize into a new
    /// tensor each run and moved out to the caller (no zeroed buffer, no copy); the arena
    /// holds it only between that resize and the end of the run.
    handed_out: Vec<bool>,
}

impl NativePlan {
    /// Allocates the plan's values and finds the blocks it runs fused.
    pub fn new(network: &Network, plan: &Plan, options: NativeOptions) -> Self {
        let channels_last = ChannelsLastLayout::new(network, plan, options);
        let block_bands = find_blocks(network, plan, options.threads, &channels_last);
        let siblings = find_siblings(network, plan, options, &channels_last.nodes);
        let handed_out = handed_out_maps(plan, &channels_last.nodes);
        // Values only channels-last nodes read keep no planar copy; the maps handed out are
        // made at each run.
        let planar_shape = |(i, s): (usize, &Shape)| {
            let image_only = channels_last.images.get(i).is_some_and(Option::is_some)
                && !channels_last.planar[i];
            if image_only || handed_out[i] {
                Shape::new(0, 0, 0, 0)
            } else {
                *s
            }
        };
        Self {
            values: plan
                .values
                .iter()
                .enumerate()
                .map(|v| Tensor::zeros(planar_shape(v)))
                .collect(),
            // Each value is written once per run, before it is read: the three heads' first
            // layers share one transformed input.
            scratch: ConvScratch::keeping_inputs(),
            head_scratch: Vec::new(),
            options,
            packed: std::iter::repeat_with(PackedConv::default)
                .take(network.layers.len())
                .collect(),
            profile: None,
            block_bands,
            channels_last,
            siblings,
            handed_out,
        }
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
    pub fn run(
        &mut self,
        network: &Network,
        plan: &Plan,
        input: &Tensor,
    ) -> Result<MapOutputs, BackendError> {
        let on_team = self.on_team();
        team::scope_if(on_team, || {
            self.execute_nodes(network, plan, input, plan.nodes.iter().enumerate(), true)?;
            let o = plan.outputs;
            Ok(MapOutputs {
                confidence: self.hand_out(o.confidence, on_team)?,
                angle: self.hand_out(o.angle, on_team)?,
                width: self.hand_out(o.width, on_team)?,
            })
        })
    }

    /// Runs the plan without the angle and width heads; returns the confidence logits. The
    /// decoder features stay in the arena for [`Self::heads_at`].
    pub fn run_confidence(
        &mut self,
        network: &Network,
        plan: &Plan,
        input: &Tensor,
    ) -> Result<Tensor, BackendError> {
        self.execute(network, plan, input, plan.nodes_without_angle_width())?;
        self.hand_out(plan.outputs.confidence, self.on_team())
    }

    /// The angle logits and width at output pixels `(x, y)` of batch item `item`, from the
    /// features of the last [`Self::run_confidence`] (or [`Self::run`]).
    pub fn heads_at(
        &mut self,
        network: &Network,
        plan: &Plan,
        item: usize,
        points: &[(usize, usize)],
    ) -> Result<Vec<HeadSample>, BackendError> {
        let features = match &self.channels_last.images.get(plan.heads.features.0) {
            Some(Some(image)) => FeatureMap::ChannelsLast(image),
            _ => FeatureMap::Planar(&self.values[plan.heads.features.0]),
        };
        // The windows are tiny: one point per thread, each run on one thread.
        let options = NativeOptions { threads: 1, ..self.options };
        let on_team = self.on_team();
        if self.head_scratch.len() < points.len() {
            self.head_scratch.resize_with(points.len(), ConvScratch::default);
        }
        let layers = PlanLayers { network, packed: &self.packed, options };
        let sample = |(&p, scratch): (&(usize, usize), &mut ConvScratch)| {
            let angle = chain_at(&layers, &plan.heads.angle, features, item, p, scratch)?;
            let width = chain_at(&layers, &plan.heads.width, features, item, p, scratch)?;
            Ok(HeadSample { angle, width: width[0] })
        };
        let scratch = &mut self.head_scratch[..points.len()];
        if self.options.threads > 1 {
            let mut work: Vec<_> = scratch.iter_mut().map(|s| (s, None)).collect();
            team::scope_if(on_team, || {
                team::for_each_chunk_mut(&mut work, 1, |(i, one)| {
                    let (scratch, result) = &mut one[0];
                    *result = Some(sample((&points[i], &mut **scratch)));
                })
            });
            work.into_iter().map(|(_, r)| r.expect("every point was sampled")).collect()
        } else {
            points.iter().zip(scratch.iter_mut()).map(sample).collect()
        }
    }

    /// Whether this plan's loops run on the spinning team ([`team::scope`]): with more than one
    /// thread (the products then split on the team too, see `gemm_into`).
    fn on_team(&self) -> bool {
        self.options.threads > 1
    }

    fn execute<'p>(
        &mut self,
        network: &Network,
        plan: &Plan,
        input: &Tensor,
        nodes: impl Iterator<Item = (usize, &'p Node)>,
    ) -> Result<(), BackendError> {
        team::scope_if(self.on_team(), || self.execute_nodes(network, plan, input, nodes, false))
    }

    fn execute_nodes<'p>(
        &mut self,
        network: &Network,
        plan: &Plan,
        input: &Tensor,
        nodes: impl Iterator<Item = (usize, &'p Node)>,
        all_nodes: bool,
    ) -> Result<(), BackendError> {
        let slot = &mut self.values[plan.input.0];
        if input.shape() != slot.shape() {
            return Err(BackendError::Internal(format!(
                "input {} does not match the plan's {}",
                input.shape(),
                slot.shape()
            )));
        }
        slot.data_mut().copy_from_slice(input.data());
        self.scratch.next_run();
        let mut inside_block = 0;
        // Sibling convolutions run at the first of them, where the run computes every node.
        let mut ran_early: Vec<usize> = Vec::new();
        for (index, node) in nodes {
            if inside_block > 0 {
                inside_block -= 1;
                continue;
            }
            if ran_early.contains(&index) {
                continue;
            }
            let started = self.profile.is_some().then(std::time::Instant::now);
            if let (true, Some(Some(group)), Node::Conv { input, .. }) =
                (all_nodes, self.siblings.get(index), node)
            {
                ran_early.extend(group.nodes.iter().skip(1));
                self.run_siblings(network, plan, index, *input)?;
                if let (Some(started), Some(profile)) = (started, &mut self.profile) {
                    profile[index] += started.elapsed().as_secs_f64();
                }
                continue;
            }
            let block = match (&plan.nodes[index..], self.block_bands.get(index).copied().flatten())
            {
                (
                    [Node::Conv { layer: a, input, .. }, Node::Conv { layer: b, .. }, Node::Conv { layer: c, residual, output, offset, .. }, ..],
                    Some(rows),
                ) => {
                    let layer = |id: LayerId| layer(network, id, Some(&self.packed[id.0]));
                    let block = InvertedResidual {
                        expand: layer(*a),
                        depthwise: layer(*b),
                        project: layer(*c),
                    };
                    Some(FusedStep {
                        block,
                        rows,
                        input: *input,
                        residual: *residual,
                        output: *output,
                        offset: *offset,
                        name: &network.layers[a.0].name,
                    })
                }
                _ => None,
            };
            let out_id = block.as_ref().map_or(node.output(), |b| b.output);
            // Nodes never read the value they write: move it out while writing.
            let mut out = std::mem::replace(
                &mut self.values[out_id.0],
                Tensor::zeros(Shape::new(0, 0, 0, 0)),
            );
            let v = &self.values;
            let result = match (node, block) {
                (node, None) if self.channels_last.nodes.get(index) == Some(&true) => {
                    let step = ChannelsLastStep {
                        network,
                        plan,
                        index,
                        node,
                        threads: self.options.threads,
                    };
                    step.run(&mut self.channels_last, &self.packed, v, &mut out)
                }
                (_, Some(step)) => {
                    inside_block = 2;
                    let residual = step.residual.map(|r| &v[r.0]);
                    let result = step.block.run_into(
                        &v[step.input.0],
                        residual,
                        &mut out,
                        step.offset,
                        self.options,
                        step.rows,
                    );
                    result.map_err(|e| {
                        BackendError::Internal(format!("{} (fused block): {e}", step.name))
                    })
                }
                (Node::Conv { layer, input, residual, offset, .. }, None) => {
                    let l = &network.layers[layer.0];
                    let residual = residual.map(|r| &v[r.0]);
                    let packed = Some(&self.packed[layer.0]);
                    let call = ConvCall {
                        input: &v[input.0],
                        weights: &l.weights,
                        spec: &l.spec,
                        residual,
                        out: &mut out,
                        offset: *offset,
                    };
                    conv2d_native_into(call, &mut self.scratch, self.options, packed)
                        .map_err(|e| BackendError::Internal(format!("{}: {e}", l.name)))
                }
                (Node::Resize { spec, input, .. }, None) if self.handed_out[out_id.0] => {
                    resize_bilinear_native(&v[input.0], spec)
                        .map(|map| out = map)
                        .map_err(Into::into)
                }
                (Node::Resize { spec, input, offset, .. }, None) => {
                    resize_bilinear_native_into(&v[input.0], spec, &mut out, *offset)
                        .map_err(Into::into)
                }
                (Node::GlobalAvgPool { input, .. }, None) => copy_channels_cpu_into(
                    &global_avg_pool_cpu(&v[input.0]),
                    &mut out,
                    ChannelOffset(0),
                )
                .map_err(Into::into),
                (Node::Broadcast { input, offset, .. }, None) => {
                    broadcast_plane_cpu_into(&v[input.0], &mut out, *offset).map_err(Into::into)
                }
                (Node::MaxPool { spec, input, .. }, None) => {
                    max_pool2d_cpu_into(&v[input.0], spec, &mut out, ChannelOffset(0))
                        .map_err(Into::into)
                }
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

impl NativePlan {
    /// The map `id` for the caller: moved out of the arena where the run made it for the
    /// caller ([`Self::handed_out`]), else a copy.
    fn hand_out(&mut self, id: ValueId, parallel: bool) -> Result<Tensor, BackendError> {
        if self.handed_out[id.0] {
            let empty = Tensor::zeros(Shape::new(0, 0, 0, 0));
            Ok(std::mem::replace(&mut self.values[id.0], empty))
        } else {
            copy_out(&self.values[id.0], parallel)
        }
    }

    /// Runs the sibling convolutions node `first` starts on `input` into their values.
    fn run_siblings(
        &mut self,
        network: &Network,
        plan: &Plan,
        first: usize,
        input: ValueId,
    ) -> Result<(), BackendError> {
        let Some(Some(group)) = self.siblings.get(first) else {
            return Err(BackendError::Internal(format!(
                "node {first} starts no sibling convolutions"
            )));
        };
        let layers = group.layers(network, plan);
        // Nodes never read the value they write: move the outputs out while writing.
        let mut outputs: Vec<Tensor> = group
            .nodes
            .iter()
            .map(|&i| {
                let slot = &mut self.values[plan.nodes[i].output().0];
                std::mem::replace(slot, Tensor::zeros(Shape::new(0, 0, 0, 0)))
            })
            .collect();
        let result = group.run_into(
            &layers,
            &self.values[input.0],
            &mut outputs,
            &mut self.scratch,
            self.options,
        );
        for (&i, out) in group.nodes.iter().zip(outputs) {
            self.values[plan.nodes[i].output().0] = out;
        }
        result.map_err(|e| {
            let names: Vec<&str> = layers.iter().map(|l| l.name.as_str()).collect();
            BackendError::Internal(format!("{} (run together): {e}", names.join(", ")))
        })
    }
}

/// A copy of an output map for the caller, made on the team's threads where the plan runs on
/// them (`parallel`): the angle head's bins alone are 15 MB at 320x320, a copy one thread
/// makes in about a millisecond.
fn copy_out(map: &Tensor, parallel: bool) -> Result<Tensor, BackendError> {
    const PIECE: usize = 1 << 16;
    let source = map.data();
    let mut data: Vec<f32> = Vec::with_capacity(source.len());
    let spare = &mut data.spare_capacity_mut()[..source.len()];
    for_each_chunk(spare, PIECE, parallel, |(i, piece)| {
        for (d, &s) in piece.iter_mut().zip(&source[i * PIECE..]) {
            d.write(s);
        }
    });
    // SAFETY: the pieces cover the first `source.len()` elements, and each was written above.
    unsafe { data.set_len(source.len()) };
    Tensor::from_vec(map.shape(), data).map_err(|e| BackendError::Internal(e.to_string()))
}
