//! Sibling convolutions: planar f32 layers that read one input and differ only in their outputs
//! (the three heads' first layers, each 3x3 from the decoder features), run as one Winograd
//! layer ([`crate::backend::native::kernels::winograd::winograd_outputs`]) when a run computes all of them: one product
//! per position over all their outputs reads the transformed input once, where a product per
//! layer read it once each. The detector, which runs only the confidence head densely, runs
//! its first layer alone. The result equals each layer run alone up to the products' order of
//! summation (the same values are summed; the GEMM may block them differently).

use std::sync::OnceLock;

use crate::backend::native::kernels::epilogue::Finish;
use crate::backend::native::kernels::group::GroupInput;
use crate::backend::native::kernels::winograd::{transform_weights, winograd_outputs};
use crate::backend::native::layers::strategy::ConvStrategy;
use crate::backend::native::runtime::scratch::ConvScratch;
use crate::backend::native::NativeOptions;
use crate::model::graph::{ConvLayer, Network, Node, Plan, ValueId};
use crate::ops::conv2d::{check_call, Conv2dSpec};
use crate::ops::{Activation, ChannelOffset, OpError};
use crate::tensor::Tensor;

/// A group of sibling layers: the plan nodes that run them, in plan order (the group runs at
/// the first), and their stacked Winograd weights.
pub(crate) struct SiblingConvs {
    /// The nodes, in plan order.
    pub(crate) nodes: Vec<usize>,
    /// Their weights transformed for F(4x4, 3x3), output after output (made on first use).
    stacked: OnceLock<Vec<f32>>,
}

/// What siblings share: everything of their spec but the outputs and the activation.
fn shared_spec(spec: &Conv2dSpec) -> Conv2dSpec {
    Conv2dSpec { out_channels: 0, activation: Activation::None, ..*spec }
}

/// Per plan node: the sibling group it starts, where it starts one. Members are planar convs
/// run by Winograd under `options` (never a node `channels_last` marks), with no residual,
/// writing channel 0 on of a value only they write, from one input no node writes between the
/// first member and the last; and nothing between the first member and a later one reads or
/// writes that member's output (so running it early changes nothing).
pub(crate) fn find_siblings(
    network: &Network,
    plan: &Plan,
    options: NativeOptions,
    channels_last: &[bool],
) -> Vec<Option<SiblingConvs>> {
    let writers = plan.writers();
    let candidate = |i: usize| -> Option<(ValueId, Conv2dSpec)> {
        let Node::Conv { layer, input, residual: None, output, offset: ChannelOffset(0) } =
            &plan.nodes[i]
        else {
            return None;
        };
        let spec = &network.layers[layer.0].spec;
        let winograd =
            ConvStrategy::of(spec, plan.values[input.0], options) == ConvStrategy::Winograd;
        let alone = writers[output.0].len() == 1 && plan.values[output.0].c == spec.out_channels;
        (winograd && alone && !channels_last.get(i).copied().unwrap_or(false))
            .then(|| (*input, shared_spec(spec)))
    };
    let touches = |node: &Node, v: ValueId| node.output() == v || node.inputs().any(|i| i == v);
    let mut groups: Vec<Option<SiblingConvs>> = plan.nodes.iter().map(|_| None).collect();
    let mut grouped = vec![false; plan.nodes.len()];
    for first in 0..plan.nodes.len() {
        let Some((input, spec)) = candidate(first).filter(|_| !grouped[first]) else {
            continue;
        };
        let mut nodes = vec![first];
        for later in first + 1..plan.nodes.len() {
            if plan.nodes[later].output() == input {
                break;
            }
            let output = plan.nodes[later].output();
            let between_free = plan.nodes[first + 1..later].iter().all(|n| !touches(n, output));
            if candidate(later) == Some((input, spec)) && between_free {
                nodes.push(later);
            }
        }
        if nodes.len() > 1 {
            nodes.iter().for_each(|&n| grouped[n] = true);
            groups[first] = Some(SiblingConvs { nodes, stacked: OnceLock::new() });
        }
    }
    groups
}

impl SiblingConvs {
    /// The network layer of each member.
    pub(crate) fn layers<'n>(&self, network: &'n Network, plan: &Plan) -> Vec<&'n ConvLayer> {
        self.nodes
            .iter()
            .filter_map(|&i| match &plan.nodes[i] {
                Node::Conv { layer, .. } => Some(&network.layers[layer.0]),
                _ => None,
            })
            .collect()
    }

    /// Runs every member on `input` into its output (`outputs`, in the members' order), each
    /// finished with its own bias and activation.
    pub(crate) fn run_into(
        &self,
        layers: &[&ConvLayer],
        input: &Tensor,
        outputs: &mut [Tensor],
        scratch: &mut ConvScratch,
        options: NativeOptions,
    ) -> Result<(), OpError> {
        let is = input.shape();
        let mut shapes = Vec::with_capacity(layers.len());
        for (layer, out) in layers.iter().zip(outputs.iter()) {
            let os = check_call(
                &layer.spec,
                is,
                Some(&layer.weights),
                None,
                out.shape(),
                ChannelOffset(0),
            )?;
            shapes.push(os);
        }
        let (Some(first), Some(&os)) = (layers.first(), shapes.first()) else {
            return Ok(());
        };
        let agree = layers.len() == outputs.len()
            && layers.iter().all(|l| shared_spec(&l.spec) == shared_spec(&first.spec))
            && shapes.iter().all(|s| (s.h, s.w) == (os.h, os.w));
        if !agree {
            return Err(OpError::Shape {
                op: "sibling convolutions",
                detail: "the layers must share their input, kernel, padding and output size".into(),
            });
        }
        let ipg = first.spec.in_per_group();
        let stacked = self.stacked.get_or_init(|| {
            let weights: Vec<f32> =
                layers.iter().flat_map(|l| l.weights.weight.iter().copied()).collect();
            let outputs = layers.iter().map(|l| l.spec.out_channels).sum();
            transform_weights(&weights, outputs, ipg)
        });
        let plane = os.h * os.w;
        let finishes: Vec<Finish> = layers
            .iter()
            .map(|l| Finish {
                bias: &l.weights.bias,
                residual: None,
                plane,
                activation: l.spec.activation,
            })
            .collect();
        for n in 0..is.n {
            let image = &input.data()[n * is.c * is.h * is.w..][..is.c * is.h * is.w];
            let mut dsts: Vec<&mut [f32]> = outputs
                .iter_mut()
                .zip(layers)
                .map(|(out, l)| {
                    let planes = l.spec.out_channels * plane;
                    &mut out.data_mut()[n * planes..][..planes]
                })
                .collect();
            dsts.iter_mut().zip(&finishes).for_each(|(dst, finish)| finish.seed(dst));
            let group = GroupInput { image, is, os, spec: &first.spec, first_channel: 0 };
            winograd_outputs(group, stacked, &mut dsts, scratch, options.threads);
            dsts.iter_mut().zip(&finishes).for_each(|(dst, finish)| finish.activate(dst));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::native::test_values::values;
    use crate::backend::native::{conv2d_native_into, ConvCall, Precision};
    use crate::model::graph::{LayerId, LayerSource};
    use crate::model::{gnac, Backbone, ModelConfig, ModelError};
    use crate::ops::conv2d::Conv2dWeights;
    use crate::tensor::Shape;

    /// Every layer with deterministic weights.
    #[derive(Default)]
    struct Layers(Network);

    impl LayerSource for Layers {
        fn layer(&mut self, name: &str, spec: Conv2dSpec) -> Result<LayerId, ModelError> {
            if let Some(id) = self.0.find(name) {
                return Ok(id);
            }
            let seed = self.0.layers.len() as u32;
            let scale = 1.0 / (spec.in_per_group() * spec.kernel.0 * spec.kernel.1) as f32;
            let weight = values(spec.weight_len(), seed).iter().map(|v| v * scale).collect();
            let bias = values(spec.out_channels, seed + 1000);
            let weights = Conv2dWeights { weight, bias };
            self.0.push(ConvLayer { name: name.into(), spec, weights })
        }
    }

    /// A small GNAC whose heads' first layers Winograd runs (40 inputs, 16 outputs, 16x16).
    fn small_gnac() -> (Network, Plan) {
        let config = ModelConfig {
            backbone: Backbone::MobilenetV2,
            output_stride: 16,
            aspp_rates: vec![1, 2],
            aspp_channels: 32,
            low_level_channels: 8,
            head_channels: vec![16, 8],
            angle_bins: 6,
            input_size: 64,
            ..ModelConfig::default()
        };
        let mut layers = Layers::default();
        let plan = gnac::build(&config, Shape::new(1, 3, 64, 64), &mut layers).unwrap();
        (layers.0, plan)
    }

    fn f32_options(threads: usize) -> NativeOptions {
        NativeOptions { threads, precision: Precision::F32 }
    }

    fn names(network: &Network, plan: &Plan, group: &SiblingConvs) -> Vec<String> {
        group.layers(network, plan).iter().map(|l| l.name.clone()).collect()
    }

    #[test]
    fn the_heads_first_layers_are_the_only_siblings() {
        let (network, plan) = small_gnac();
        let groups = find_siblings(&network, &plan, f32_options(2), &[]);
        let found: Vec<Vec<String>> =
            groups.iter().flatten().map(|g| names(&network, &plan, g)).collect();
        assert_eq!(found, [["heads.confidence.0", "heads.angle.0", "heads.width.0"]]);
        // Channels-last nodes never join; nor does any layer when Winograd would not run it.
        let all_channels_last = vec![true; plan.nodes.len()];
        assert!(find_siblings(&network, &plan, f32_options(2), &all_channels_last)
            .iter()
            .all(Option::is_none));
    }

    #[test]
    fn another_input_or_a_write_of_the_input_between_them_splits_siblings() {
        let (network, plan) = small_gnac();
        let groups = find_siblings(&network, &plan, f32_options(1), &[]);
        let group = groups.iter().flatten().next().expect("the heads' siblings");
        let (confidence, angle, width) = (group.nodes[0], group.nodes[1], group.nodes[2]);
        let Node::Conv { input: shared, output: confidence_out, .. } = plan.nodes[confidence]
        else {
            panic!("a convolution")
        };
        let found = |plan: &Plan| -> Vec<Vec<String>> {
            let groups = find_siblings(&network, plan, f32_options(1), &[]);
            groups.iter().flatten().map(|g| names(&network, plan, g)).collect()
        };
        // The angle head's first layer reads another value: two siblings are left.
        let mut other_input = plan.clone();
        if let Node::Conv { input, .. } = &mut other_input.nodes[angle] {
            *input = confidence_out;
        }
        assert_eq!(found(&other_input), [["heads.confidence.0", "heads.width.0"]]);
        // The node before the width head's first layer rewrites the shared input: the width
        // head may not run before it.
        let mut rewritten = plan.clone();
        if let Node::Resize { output, .. } = &mut rewritten.nodes[width - 1] {
            *output = shared;
        } else {
            panic!("the angle head's upsampling comes before the width head");
        }
        assert_eq!(found(&rewritten), [["heads.confidence.0", "heads.angle.0"]]);
    }

    #[test]
    fn siblings_equal_each_layer_run_alone() {
        let (network, plan) = small_gnac();
        for threads in [1, 2] {
            let groups = find_siblings(&network, &plan, f32_options(threads), &[]);
            let group = groups.iter().flatten().next().expect("the heads' siblings");
            let layers = group.layers(&network, &plan);
            let Node::Conv { input, .. } = plan.nodes[group.nodes[0]] else {
                panic!("a convolution")
            };
            let shape = Shape { n: 2, ..plan.values[input.0] };
            let input = Tensor::from_vec(shape, values(shape.len(), 7)).unwrap();
            let out_shape = |l: &ConvLayer| l.spec.output_shape(shape).unwrap();
            let mut together: Vec<Tensor> =
                layers.iter().map(|l| Tensor::zeros(out_shape(l))).collect();
            let mut scratch = ConvScratch::default();
            group
                .run_into(&layers, &input, &mut together, &mut scratch, f32_options(threads))
                .unwrap();
            for (layer, got) in layers.iter().zip(&together) {
                let mut alone = Tensor::zeros(out_shape(layer));
                let call = ConvCall {
                    input: &input,
                    weights: &layer.weights,
                    spec: &layer.spec,
                    residual: None,
                    out: &mut alone,
                    offset: ChannelOffset(0),
                };
                conv2d_native_into(call, &mut ConvScratch::default(), f32_options(threads), None)
                    .unwrap();
                let scale = alone.data().iter().fold(1.0f32, |s, v| s.max(v.abs()));
                let worst = got
                    .data()
                    .iter()
                    .zip(alone.data())
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f32::max);
                assert!(worst <= 1e-5 * scale, "{}: differs by {worst}", layer.name);
            }
            // A wrong output shape is refused, and nothing is written.
            let mut wrong: Vec<Tensor> =
                layers.iter().map(|l| Tensor::zeros(Shape { n: 1, ..out_shape(l) })).collect();
            assert!(group
                .run_into(&layers, &input, &mut wrong, &mut scratch, f32_options(threads))
                .is_err());
            assert!(wrong.iter().all(|t| t.data().iter().all(|&v| v == 0.0)));
        }
    }
}
