//! Runs a plan on the native CPU kernels: every value preallocated when the plan is prepared,
//! so an inference allocates nothing but the maps it returns. Besides the whole plan it can run
//! all but the angle and width heads and then evaluate those at chosen pixels
//! ([`super::peak_heads`]).

use std::sync::Arc;

use super::block::{is_inverted_residual, BlockLayer, InvertedResidual};
use super::channels_last::{self, ChannelsLast, ChannelsLastKind, ConvInput};
use super::peak_heads::{chain_at, FeatureMap};
use super::siblings::{find_siblings, SiblingConvs};
use super::team;
use super::{
    amx, conv2d_native_into, for_each_chunk, resize_bilinear_native, resize_bilinear_native_into,
    ConvScratch, NativeOptions, PackedConv, Precision,
};
use crate::backend::reference::concat::copy_channels_cpu_into;
use crate::backend::reference::pool::{
    broadcast_plane_cpu_into, global_avg_pool_cpu, max_pool2d_cpu_into,
};
use crate::backend::{
    BackendError, Features, HeadEvaluation, HeadSample, HeadSource, PreparedPlan,
};
use crate::model::graph::{LayerId, Network, Node, Plan, ValueId};
use crate::model::{MapOutputs, Model};
use crate::ops::ChannelOffset;
use crate::tensor::{Shape, Tensor};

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

/// Per value: whether it is a map `plan` returns whose only writer is a planar resize of all
/// its channels (`channels_last` nodes never write those maps).
fn handed_out_maps(plan: &Plan, channels_last: &[bool]) -> Vec<bool> {
    let writers = plan.writers();
    let whole_resize = |i: usize| match &plan.nodes[i] {
        Node::Resize { input, output, offset: ChannelOffset(0), .. } => {
            plan.values[input.0].c == plan.values[output.0].c
                && !channels_last.get(i).copied().unwrap_or(false)
        }
        _ => false,
    };
    let mut handed_out = vec![false; plan.values.len()];
    let o = plan.outputs;
    for v in [o.confidence, o.angle, o.width] {
        handed_out[v.0] = matches!(writers[v.0][..], [only] if whole_resize(only));
    }
    handed_out
}

/// Which plan nodes run on channels-last bf16 images ([`channels_last`]), in bf16 on AMX hosts
/// (batch 1). A value is an image when every node writing it can write one: a convolution of
/// a channels-last kind for its input's layout (residual an image too), a broadcast, or a resize
/// of an image, each writing channels [`channels_last::fits_at_offset`] allows; the maps the plan
/// returns never are. That is everything from the stem to the heads' logits, concatenations
/// included. A value some planar node reads is converted to planar f32 once, after its last
/// writer; the heads at the peaks read the decoder features from their image.
#[derive(Default)]
struct ChannelsLastLayout {
    /// Per plan node: whether it runs channels-last.
    nodes: Vec<bool>,
    /// Per value: its channels-last image, where channels-last nodes write it.
    images: Vec<Option<ChannelsLast>>,
    /// Per value: whether other nodes read it planar (converted after its last writer).
    planar: Vec<bool>,
    /// Per value: the plan node that writes it last.
    last_writer: Vec<Option<usize>>,
}

impl ChannelsLastLayout {
    fn new(network: &Network, plan: &Plan, options: NativeOptions) -> Self {
        if options.precision != Precision::Bf16
            || !amx::available()
            || plan.values[plan.input.0].n != 1
        {
            return Self::default();
        }
        let writers = plan.writers();
        let mut capable = vec![false; plan.nodes.len()];
        // Per value, once decided (when first read, after the nodes writing it): an image or not.
        let mut is_image: Vec<Option<bool>> = vec![None; plan.values.len()];
        let decide = |v: ValueId, capable: &[bool], is_image: &mut [Option<bool>]| {
            // A writer not yet seen counts as planar, so a value read early stays planar.
            *is_image[v.0].get_or_insert_with(|| {
                !writers[v.0].is_empty() && writers[v.0].iter().all(|&w| capable[w])
            })
        };
        // The maps the plan returns stay planar.
        let o = plan.outputs;
        for v in [o.confidence, o.angle, o.width] {
            is_image[v.0] = Some(false);
        }
        for (i, node) in plan.nodes.iter().enumerate() {
            node.inputs().for_each(|v| _ = decide(v, &capable, &mut is_image));
            let image = |v: &ValueId| is_image[v.0] == Some(true);
            capable[i] = match node {
                Node::Conv { layer, input, residual, output, offset } => {
                    let spec = &network.layers[layer.0].spec;
                    ChannelsLastKind::of(spec, plan.values[input.0], image(input)).is_some()
                        && residual.as_ref().is_none_or(image)
                        && channels_last::fits_at_offset(
                            offset.0,
                            spec.out_channels,
                            plan.values[output.0].c,
                        )
                }
                Node::Broadcast { input, output, offset } => channels_last::fits_at_offset(
                    offset.0,
                    plan.values[input.0].c,
                    plan.values[output.0].c,
                ),
                Node::Resize { input, output, offset, .. } => {
                    image(input)
                        && channels_last::fits_at_offset(
                            offset.0,
                            plan.values[input.0].c,
                            plan.values[output.0].c,
                        )
                }
                _ => false,
            };
        }
        let is_image: Vec<bool> =
            (0..plan.values.len()).map(|v| decide(ValueId(v), &capable, &mut is_image)).collect();
        let nodes: Vec<bool> =
            plan.nodes.iter().zip(&capable).map(|(n, &c)| c && is_image[n.output().0]).collect();
        let mut planar = vec![false; plan.values.len()];
        for (node, &cl) in plan.nodes.iter().zip(&nodes) {
            match node {
                // A channels-last broadcast reads its (1x1) input planar.
                Node::Broadcast { input, .. } if cl => planar[input.0] = true,
                _ if cl => {}
                _ => node.inputs().for_each(|v| planar[v.0] = true),
            }
        }
        // The heads at the peaks read the decoder features from their image.
        planar.iter_mut().zip(&is_image).for_each(|(p, &image)| *p &= image);
        let last_writer = writers.iter().map(|w| w.last().copied()).collect();
        let images = plan
            .values
            .iter()
            .zip(&is_image)
            .map(|(&shape, &image)| image.then(|| ChannelsLast::zeros(shape)))
            .collect();
        Self { nodes, images, planar, last_writer }
    }
}

/// Per plan node: the band rows ([`InvertedResidual::band_rows`]) of each expand -> depthwise
/// -> project chain whose two inner values nothing else reads, whose maps give enough bands and
/// none of whose layers `layout` runs channels-last.
fn find_blocks(
    network: &Network,
    plan: &Plan,
    threads: usize,
    layout: &ChannelsLastLayout,
) -> Vec<Option<usize>> {
    let mut readers = vec![0usize; plan.values.len()];
    plan.nodes.iter().flat_map(Node::inputs).for_each(|v| readers[v.0] += 1);
    let private = |v: ValueId| readers[v.0] == 1 && v != plan.heads.features && v != plan.input;
    let mut bands = vec![None; plan.nodes.len()];
    for (i, window) in plan.nodes.windows(3).enumerate() {
        if let [Node::Conv {
            layer: a,
            input,
            residual: None,
            output: v1,
            offset: ChannelOffset(0),
        }, Node::Conv {
            layer: b,
            input: i1,
            residual: None,
            output: v2,
            offset: ChannelOffset(0),
        }, Node::Conv { layer: c, input: i2, .. }] = window
        {
            let block = InvertedResidual {
                expand: layer(network, *a, None),
                depthwise: layer(network, *b, None),
                project: layer(network, *c, None),
            };
            let chained = i1 == v1 && i2 == v2 && private(*v1) && private(*v2);
            // A block never overlaps the previous one, nor runs a layer the layout runs channels-last.
            let free = (i < 2 || bands[i - 1].is_none() && bands[i - 2].is_none())
                && !layout.nodes.iter().skip(i).take(3).any(|&cl| cl);
            if chained
                && free
                && is_inverted_residual(block.expand.spec, block.depthwise.spec, block.project.spec)
            {
                bands[i] = block.band_rows(plan.values[input.0], threads);
            }
        }
    }
    bands
}

/// Network layer `id` as a block layer.
fn layer<'a>(network: &'a Network, id: LayerId, packed: Option<&'a PackedConv>) -> BlockLayer<'a> {
    let l = &network.layers[id.0];
    BlockLayer { weights: &l.weights, spec: &l.spec, packed }
}

/// A fused block as one step of a run: its layers, band rows and plan values.
struct FusedStep<'a> {
    block: InvertedResidual<'a>,
    rows: usize,
    input: ValueId,
    residual: Option<ValueId>,
    output: ValueId,
    offset: ChannelOffset,
    name: &'a str,
}

/// One plan node the layout runs channels-last.
struct ChannelsLastStep<'a> {
    network: &'a Network,
    plan: &'a Plan,
    index: usize,
    node: &'a Node,
    threads: usize,
}

impl ChannelsLastStep<'_> {
    /// Writes the node's output image (its input an image, or planar in `values`), then, after
    /// the value's last writer, its planar copy `out` where planar nodes read it.
    fn run(
        &self,
        layout: &mut ChannelsLastLayout,
        packed: &[PackedConv],
        values: &[Tensor],
        out: &mut Tensor,
    ) -> Result<(), BackendError> {
        let out_id = self.node.output();
        let Some(mut image) = layout.images[out_id.0].take() else {
            return Err(BackendError::Graph("a channels-last node's output has no image".into()));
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

    fn write(
        &self,
        layout: &ChannelsLastLayout,
        packed: &[PackedConv],
        values: &[Tensor],
        image: &mut ChannelsLast,
    ) -> Result<(), BackendError> {
        let missing =
            |what: &str| BackendError::Graph(format!("a channels-last node's {what} has no image"));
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
                    BackendError::Graph(format!("{} has no channels-last form here", l.name))
                })?;
                let residual = match residual {
                    Some(r) => {
                        Some(layout.images[r.0].as_ref().ok_or_else(|| missing("residual"))?)
                    }
                    None => None,
                };
                let weights = packed[layer.0].channels_last(&l.spec, &l.weights, kind);
                channels_last::conv(
                    source,
                    &l.spec,
                    weights,
                    residual,
                    image,
                    offset.0,
                    self.threads,
                )
                .map_err(|e| BackendError::Graph(format!("{}: {e}", l.name)))
            }
            Node::Broadcast { input, offset, .. } => {
                Ok(channels_last::broadcast(&values[input.0], image, offset.0)?)
            }
            Node::Resize { spec, input, offset, .. } => {
                let source = layout.images[input.0].as_ref().ok_or_else(|| missing("input"))?;
                Ok(channels_last::resize_bilinear(source, spec, image, offset.0)?)
            }
            _ => Err(BackendError::Graph(
                "only convolutions, broadcasts and resizes run channels-last".into(),
            )),
        }
    }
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
        let packed = &self.packed;
        let sample = |(&p, scratch): (&(usize, usize), &mut ConvScratch)| {
            let angle =
                chain_at(network, &plan.heads.angle, features, item, p, scratch, options, packed)?;
            let width =
                chain_at(network, &plan.heads.width, features, item, p, scratch, options, packed)?;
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
            return Err(BackendError::Graph(format!(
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
                        BackendError::Graph(format!("{} (fused block): {e}", step.name))
                    })
                }
                (Node::Conv { layer, input, residual, offset, .. }, None) => {
                    let l = &network.layers[layer.0];
                    let residual = residual.map(|r| &v[r.0]);
                    let packed = Some(&self.packed[layer.0]);
                    conv2d_native_into(
                        &v[input.0],
                        &l.weights,
                        &l.spec,
                        residual,
                        &mut out,
                        *offset,
                        &mut self.scratch,
                        self.options,
                        packed,
                    )
                    .map_err(|e| BackendError::Graph(format!("{}: {e}", l.name)))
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
            return Err(BackendError::Graph(format!(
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
            BackendError::Graph(format!("{} (run together): {e}", names.join(", ")))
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
    Tensor::from_vec(map.shape(), data).map_err(|e| BackendError::Graph(e.to_string()))
}

/// A native plan with the model and plan it runs: the backend's [`PreparedPlan`].
pub(super) struct NativePrepared {
    model: Arc<Model>,
    plan: Plan,
    runner: NativePlan,
}

impl NativePrepared {
    pub(super) fn new(model: Arc<Model>, plan: Plan, options: NativeOptions) -> Self {
        let runner = NativePlan::new(model.network(), &plan, options);
        Self { model, plan, runner }
    }
}

impl PreparedPlan for NativePrepared {
    fn run(&mut self, input: &Tensor) -> Result<MapOutputs, BackendError> {
        self.runner.run(self.model.network(), &self.plan, input)
    }

    /// Under [`HeadEvaluation::AtPeaks`] the angle and width heads are skipped here and run at
    /// the requested pixels only ([`super::peak_heads`]).
    fn confidence(
        &mut self,
        input: &Tensor,
        heads: HeadEvaluation,
    ) -> Result<Features<'_>, BackendError> {
        if heads == HeadEvaluation::Dense {
            return Ok(Features::dense(self.run(input)?));
        }
        let network = self.model.network();
        let confidence = self.runner.run_confidence(network, &self.plan, input)?;
        Ok(Features::new(
            confidence,
            PeakHeads { network, plan: &self.plan, runner: &mut self.runner },
        ))
    }

    fn enable_profile(&mut self) -> bool {
        self.runner.enable_profile(&self.plan);
        true
    }

    fn profile(&self) -> Option<&[f64]> {
        self.runner.profile()
    }

    fn profile_clock(&self) -> Result<String, String> {
        Ok("wall clock around each node (a fused block counted on its first layer)".into())
    }
}

/// A batch of `n` run item by item on a batch-1 plan (bf16 on AMX: see `NativeModel::prepare`);
/// every item's answer is its batch-1 answer.
pub(super) struct ItemByItem {
    single: NativePrepared,
    n: usize,
}

impl ItemByItem {
    pub(super) fn new(single: NativePrepared, n: usize) -> Self {
        Self { single, n }
    }

    /// Refuses an input of another batch than the plan's.
    fn check(&self, input: &Tensor) -> Result<(), BackendError> {
        if input.shape().n != self.n {
            return Err(BackendError::Graph(format!(
                "a plan for batches of {} was given the input {}",
                self.n,
                input.shape()
            )));
        }
        Ok(())
    }

    fn item(input: &Tensor, item: usize) -> Result<Tensor, BackendError> {
        input.item(item).map_err(|e| BackendError::Graph(e.to_string()))
    }
}

impl PreparedPlan for ItemByItem {
    fn run(&mut self, input: &Tensor) -> Result<MapOutputs, BackendError> {
        self.check(input)?;
        let mut maps = Vec::with_capacity(self.n);
        for item in 0..self.n {
            maps.push(self.single.run(&Self::item(input, item)?)?);
        }
        let stack = |pick: fn(&MapOutputs) -> &Tensor| {
            Tensor::stack(&maps.iter().map(pick).collect::<Vec<_>>())
                .map_err(|e| BackendError::Graph(e.to_string()))
        };
        Ok(MapOutputs {
            confidence: stack(|m| &m.confidence)?,
            angle: stack(|m| &m.angle)?,
            width: stack(|m| &m.width)?,
        })
    }

    fn grasp_points(
        &mut self,
        input: &Tensor,
        search: &crate::ops::peaks::PeakSearch,
        heads: HeadEvaluation,
    ) -> Result<crate::backend::GraspPoints, BackendError> {
        self.check(input)?;
        let mut points = crate::backend::GraspPoints::default();
        for item in 0..self.n {
            let one = self.single.grasp_points(&Self::item(input, item)?, search, heads)?;
            points.host_search_seconds += one.host_search_seconds;
            points.items.extend(one.items);
        }
        Ok(points)
    }

    fn enable_profile(&mut self) -> bool {
        self.single.enable_profile()
    }

    fn profile(&self) -> Option<&[f64]> {
        self.single.profile()
    }

    fn profile_clock(&self) -> Result<String, String> {
        self.single.profile_clock()
    }
}

/// The heads of one [`NativePrepared::confidence`] run, evaluated at the pixels asked for.
struct PeakHeads<'a> {
    network: &'a Network,
    plan: &'a Plan,
    runner: &'a mut NativePlan,
}

impl HeadSource for PeakHeads<'_> {
    fn heads_at(
        &mut self,
        item: usize,
        points: &[(usize, usize)],
    ) -> Result<Vec<HeadSample>, BackendError> {
        // chain_at refuses items and pixels outside the features.
        self.runner.heads_at(self.network, self.plan, item, points)
    }
}
