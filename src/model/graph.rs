//! The model as data: a [`Network`] (configuration plus named convolution layers) and the
//! [`Plan`] of one input size (value shapes and the node sequence that the executors run).
//!
//! Concatenations are free: producers write at a channel offset of a shared value.

use std::collections::HashMap;
use std::ops::Range;

use super::ModelError;
use crate::ops::conv2d::{Conv2dSpec, Conv2dWeights};
use crate::ops::pool::MaxPoolSpec;
use crate::ops::resize::ResizeSpec;
use crate::ops::ChannelOffset;
use crate::tensor::Shape;

/// Index of a value (an intermediate tensor) in a plan.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ValueId(pub usize);

/// Index of a convolution layer in a network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct LayerId(pub usize);

/// A named convolution with its weights.
#[derive(Clone, Debug)]
pub struct ConvLayer {
    /// Tensor path, e.g. `backbone.blocks.3.depthwise`.
    pub name: String,
    /// Shape and epilogue.
    pub spec: Conv2dSpec,
    /// Folded weights.
    pub weights: Conv2dWeights,
}

/// One step of a plan.
#[derive(Clone, Debug)]
pub enum Node {
    /// `output[offset..] = act(conv(input) + bias + residual)`.
    Conv {
        /// The network's layer: spec and weights.
        layer: LayerId,
        /// The value convolved.
        input: ValueId,
        /// A value of the output's shape added before the activation, if any.
        residual: Option<ValueId>,
        /// The value written.
        output: ValueId,
        /// First channel of `output` written.
        offset: ChannelOffset,
    },
    /// Bilinear resize into `output[offset..]`.
    Resize {
        /// Target size and corner alignment.
        spec: ResizeSpec,
        /// The value resized.
        input: ValueId,
        /// The value written.
        output: ValueId,
        /// First channel of `output` written.
        offset: ChannelOffset,
    },
    /// `[N, C, H, W] -> [N, C, 1, 1]`.
    GlobalAvgPool {
        /// The value averaged.
        input: ValueId,
        /// The `[N, C, 1, 1]` value written.
        output: ValueId,
    },
    /// `[N, C, 1, 1]` copied over every pixel of `output[offset..]`.
    Broadcast {
        /// The `[N, C, 1, 1]` value copied.
        input: ValueId,
        /// The value written.
        output: ValueId,
        /// First channel of `output` written.
        offset: ChannelOffset,
    },
    /// Max pooling into `output`.
    MaxPool {
        /// Window, stride and padding.
        spec: MaxPoolSpec,
        /// The value pooled.
        input: ValueId,
        /// The value written.
        output: ValueId,
    },
}

impl Node {
    /// The value the node writes.
    pub fn output(&self) -> ValueId {
        match self {
            Self::Conv { output, .. }
            | Self::Resize { output, .. }
            | Self::GlobalAvgPool { output, .. }
            | Self::Broadcast { output, .. }
            | Self::MaxPool { output, .. } => *output,
        }
    }

    /// The values the node reads (its input, and a convolution's residual).
    pub fn inputs(&self) -> impl Iterator<Item = ValueId> {
        let (input, residual) = match self {
            Self::Conv { input, residual, .. } => (*input, *residual),
            Self::Resize { input, .. }
            | Self::GlobalAvgPool { input, .. }
            | Self::Broadcast { input, .. }
            | Self::MaxPool { input, .. } => (*input, None),
        };
        std::iter::once(input).chain(residual)
    }
}

/// The three output maps of GNAC, in plan values.
#[derive(Clone, Copy, Debug)]
pub struct OutputIds {
    /// Confidence logits, `[N, 2, H, W]`.
    pub confidence: ValueId,
    /// Angle-bin logits, `[N, k, H, W]`.
    pub angle: ValueId,
    /// Width (opening / width_scale), `[N, 1, H, W]`.
    pub width: ValueId,
}

/// One output head as the plan runs it: its convolutions (all stride 1, same-size), the
/// logits value they end in, the upsampling to the input size, and the plan nodes doing it.
#[derive(Clone, Debug)]
pub struct HeadChain {
    /// The head's convolutions, in order; the last one writes `logits`.
    pub layers: Vec<LayerId>,
    /// The head's output before upsampling, at the features' size.
    pub logits: ValueId,
    /// The upsampling of `logits` into the output map.
    pub upsample: ResizeSpec,
    /// The plan nodes of this head (contiguous: its convolutions, then the upsampling).
    pub nodes: Range<usize>,
}

/// The heads that can run apart from the rest of the plan: they read `features` only.
#[derive(Clone, Debug)]
pub struct HeadChains {
    /// The decoder features the heads read.
    pub features: ValueId,
    /// The angle head.
    pub angle: HeadChain,
    /// The width head.
    pub width: HeadChain,
}

/// The executable form of the network for one input shape.
#[derive(Clone, Debug)]
pub struct Plan {
    /// Shape of every value.
    pub values: Vec<Shape>,
    /// Steps, in execution order.
    pub nodes: Vec<Node>,
    /// The network input.
    pub input: ValueId,
    /// The three maps.
    pub outputs: OutputIds,
    /// The angle and width heads, which a backend may skip and evaluate at chosen pixels.
    pub heads: HeadChains,
}

impl Plan {
    /// The nodes without the angle and width heads: what produces the confidence map (and
    /// the features the skipped heads read).
    /// Each with its index in `nodes`.
    pub fn nodes_without_angle_width(&self) -> impl Iterator<Item = (usize, &Node)> {
        let (a, w) = (self.heads.angle.nodes.clone(), self.heads.width.nodes.clone());
        self.nodes.iter().enumerate().filter(move |(i, _)| !a.contains(i) && !w.contains(i))
    }

    /// Per value, the nodes that write it, in plan order (several for a concatenation, none
    /// for the input).
    pub fn writers(&self) -> Vec<Vec<usize>> {
        let mut writers = vec![Vec::new(); self.values.len()];
        self.nodes.iter().enumerate().for_each(|(i, n)| writers[n.output().0].push(i));
        writers
    }

    /// Multiply-accumulates of one forward pass.
    pub fn macs(&self, network: &Network) -> u64 {
        self.nodes
            .iter()
            .filter_map(|n| match n {
                Node::Conv { layer, input, .. } => {
                    network.layers[layer.0].spec.macs(self.values[input.0]).ok()
                }
                _ => None,
            })
            .sum()
    }
}

/// Where the builder gets convolution layers from.
pub trait LayerSource {
    /// The layer called `name` with `spec`.
    fn layer(&mut self, name: &str, spec: Conv2dSpec) -> Result<LayerId, ModelError>;
}

/// Configuration-independent part of the model: its convolution layers by name.
#[derive(Clone, Debug, Default)]
pub struct Network {
    /// Every convolution, in the order the builder first met it.
    pub layers: Vec<ConvLayer>,
    by_name: HashMap<String, LayerId>,
}

impl Network {
    /// Adds a layer (a name may be added once).
    pub fn push(&mut self, layer: ConvLayer) -> Result<LayerId, ModelError> {
        if self.by_name.contains_key(&layer.name) {
            return Err(ModelError::Graph(format!("layer {} defined twice", layer.name)));
        }
        let id = LayerId(self.layers.len());
        self.by_name.insert(layer.name.clone(), id);
        self.layers.push(layer);
        Ok(id)
    }

    /// Looks up a layer by name.
    pub fn find(&self, name: &str) -> Option<LayerId> {
        self.by_name.get(name).copied()
    }

    /// Number of weight and bias values.
    pub fn parameters(&self) -> usize {
        self.layers.iter().map(|l| l.weights.weight.len() + l.weights.bias.len()).sum()
    }
}

/// Lookup of already-loaded layers, for planning further input sizes.
impl LayerSource for &Network {
    fn layer(&mut self, name: &str, spec: Conv2dSpec) -> Result<LayerId, ModelError> {
        let id =
            self.find(name).ok_or_else(|| ModelError::MissingTensor(format!("{name}.weight")))?;
        if self.layers[id.0].spec != spec {
            return Err(ModelError::Graph(format!(
                "layer {name} is used with two different shapes"
            )));
        }
        Ok(id)
    }
}

/// Records values and nodes while the architecture code walks the network.
pub struct PlanBuilder<'s, S: LayerSource> {
    source: &'s mut S,
    values: Vec<Shape>,
    nodes: Vec<Node>,
}

impl<'s, S: LayerSource> PlanBuilder<'s, S> {
    /// A builder drawing layers from `source`.
    pub fn new(source: &'s mut S) -> Self {
        Self { source, values: Vec::new(), nodes: Vec::new() }
    }

    /// A new value of `shape`.
    pub fn value(&mut self, shape: Shape) -> ValueId {
        self.values.push(shape);
        ValueId(self.values.len() - 1)
    }

    /// Number of nodes recorded so far (the index the next node gets).
    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    /// Shape of a value.
    pub fn shape(&self, v: ValueId) -> Shape {
        self.values[v.0]
    }

    /// A convolution into a new value.
    pub fn conv(
        &mut self,
        name: &str,
        spec: Conv2dSpec,
        input: ValueId,
        residual: Option<ValueId>,
    ) -> Result<ValueId, ModelError> {
        let out_shape = spec
            .output_shape(self.shape(input))
            .map_err(|e| ModelError::Graph(format!("{name}: {e}")))?;
        let output = self.value(out_shape);
        self.conv_into(name, spec, input, residual, output, ChannelOffset(0))?;
        Ok(output)
    }

    /// A convolution written at `offset` of an existing value.
    pub fn conv_into(
        &mut self,
        name: &str,
        spec: Conv2dSpec,
        input: ValueId,
        residual: Option<ValueId>,
        output: ValueId,
        offset: ChannelOffset,
    ) -> Result<(), ModelError> {
        spec.output_shape(self.shape(input))
            .map_err(|e| ModelError::Graph(format!("{name}: {e}")))?;
        let layer = self.source.layer(name, spec)?;
        self.nodes.push(Node::Conv { layer, input, residual, output, offset });
        Ok(())
    }

    /// Bilinear resize of `input` to `h x w`, into `output[offset..]`.
    pub fn resize_into(
        &mut self,
        input: ValueId,
        spec: ResizeSpec,
        output: ValueId,
        offset: ChannelOffset,
    ) {
        self.nodes.push(Node::Resize { spec, input, output, offset });
    }

    /// Global average pooling into a new `[N, C, 1, 1]` value.
    pub fn global_avg_pool(&mut self, input: ValueId) -> ValueId {
        let s = self.shape(input);
        let output = self.value(Shape::new(s.n, s.c, 1, 1));
        self.nodes.push(Node::GlobalAvgPool { input, output });
        output
    }

    /// Broadcast of a `[N, C, 1, 1]` value over `output[offset..]`.
    pub fn broadcast_into(&mut self, input: ValueId, output: ValueId, offset: ChannelOffset) {
        self.nodes.push(Node::Broadcast { input, output, offset });
    }

    /// Max pooling into a new value.
    pub fn max_pool(&mut self, input: ValueId, spec: MaxPoolSpec) -> Result<ValueId, ModelError> {
        let out_shape =
            spec.output_shape(self.shape(input)).map_err(|e| ModelError::Graph(e.to_string()))?;
        let output = self.value(out_shape);
        self.nodes.push(Node::MaxPool { spec, input, output });
        Ok(output)
    }

    /// Finishes the plan.
    pub fn finish(self, input: ValueId, outputs: OutputIds, heads: HeadChains) -> Plan {
        Plan { values: self.values, nodes: self.nodes, input, outputs, heads }
    }

    /// The layer id of the convolution node at `index`.
    pub fn conv_layer_at(&self, index: usize) -> Option<LayerId> {
        match self.nodes.get(index) {
            Some(Node::Conv { layer, .. }) => Some(*layer),
            _ => None,
        }
    }
}

/// Loads layers from a weights file, remembering which tensors were used.
pub struct FileLayers<'f> {
    file: &'f super::WeightsFile,
    /// The layers loaded so far.
    pub network: Network,
}

impl<'f> FileLayers<'f> {
    /// A source reading `file`.
    pub fn new(file: &'f super::WeightsFile) -> Self {
        Self { file, network: Network::default() }
    }

    /// Fails when the file holds tensors that no layer used.
    pub fn check_all_used(&self) -> Result<(), ModelError> {
        let extra: Vec<&str> = self
            .file
            .names()
            .filter(|n| {
                let path = n.strip_suffix(".weight").or_else(|| n.strip_suffix(".bias"));
                path.is_none_or(|p| self.network.find(p).is_none())
            })
            .collect();
        if extra.is_empty() {
            Ok(())
        } else {
            Err(ModelError::ExtraTensors(extra.iter().map(|s| s.to_string()).collect()))
        }
    }
}

impl LayerSource for FileLayers<'_> {
    fn layer(&mut self, name: &str, spec: Conv2dSpec) -> Result<LayerId, ModelError> {
        if let Some(id) = self.network.find(name) {
            return (&self.network).layer(name, spec).map(|_| id);
        }
        let weights = self.file.conv(name, &spec)?;
        self.network.push(ConvLayer { name: name.to_string(), spec, weights })
    }
}
