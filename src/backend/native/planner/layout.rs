//! What a plan decides once, when it is prepared: which values run channels-last
//! ([`ChannelsLastLayout`]), which layers fuse into inverted-residual blocks, which maps are
//! handed to the caller rather than copied.

use crate::backend::native::channels_last::{self, ChannelsLast, ChannelsLastKind};
use crate::backend::native::layers::block::{is_inverted_residual, BlockLayer, InvertedResidual};
use crate::backend::native::{kernels::amx, NativeOptions, PackedConv, Precision};
use crate::model::graph::{LayerId, Network, Node, Plan, ValueId};
use crate::ops::ChannelOffset;

/// Per value: whether it is a map `plan` returns whose only writer is a planar resize of all
/// its channels (`channels_last` nodes never write those maps).
pub(super) fn handed_out_maps(plan: &Plan, channels_last: &[bool]) -> Vec<bool> {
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
pub(super) struct ChannelsLastLayout {
    /// Per plan node: whether it runs channels-last.
    pub(super) nodes: Vec<bool>,
    /// Per value: its channels-last image, where channels-last nodes write it.
    pub(super) images: Vec<Option<ChannelsLast>>,
    /// Per value: whether other nodes read it planar (converted after its last writer).
    pub(super) planar: Vec<bool>,
    /// Per value: the plan node that writes it last.
    pub(super) last_writer: Vec<Option<usize>>,
}

impl ChannelsLastLayout {
    pub(super) fn new(network: &Network, plan: &Plan, options: NativeOptions) -> Self {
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
pub(super) fn find_blocks(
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
pub(super) fn layer<'a>(
    network: &'a Network,
    id: LayerId,
    packed: Option<&'a PackedConv>,
) -> BlockLayer<'a> {
    let l = &network.layers[id.0];
    BlockLayer { weights: &l.weights, spec: &l.spec, packed }
}
