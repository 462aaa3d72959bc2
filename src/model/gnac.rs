//! The GNAC architecture of docs/model.md, written once against [`PlanBuilder`]: backbone
//! (MobileNetV2, ResNet, plain), ASPP, decoder and the three heads.

use super::graph::{HeadChain, HeadChains, LayerSource, OutputIds, Plan, PlanBuilder, ValueId};
use super::{Backbone, ModelConfig, ModelError};
use crate::ops::conv2d::Conv2dSpec;
use crate::ops::pool::MaxPoolSpec;
use crate::ops::resize::{CornerAlignment, ResizeSpec};
use crate::ops::{Activation, ChannelOffset};
use crate::tensor::Shape;

/// Stride bookkeeping shared by every backbone: where a stride 2 would take the features past
/// the output stride, that layer gets stride 1 and keeps its dilation; later layers get the
/// dilation doubled (torchvision's `replace_stride_with_dilation`).
struct StrideTracker {
    output_stride: usize,
    stride: usize,
    dilation: usize,
}

impl StrideTracker {
    /// The (stride, dilation) a layer asking for `stride` gets.
    fn next(&mut self, stride: usize) -> (usize, usize) {
        let dilation = self.dilation;
        if stride == 1 {
            return (1, dilation);
        }
        if self.stride * stride > self.output_stride {
            self.dilation *= stride;
            (1, dilation)
        } else {
            self.stride *= stride;
            (stride, dilation)
        }
    }

    /// The dilation for layers after the strided one of the same stage.
    fn dilation(&self) -> usize {
        self.dilation
    }
}

/// Backbone outputs: low-level features (stride 4) and high-level features.
struct Features {
    low: ValueId,
    high: ValueId,
}

fn conv3x3(cin: usize, cout: usize, stride: usize, dilation: usize, act: Activation) -> Conv2dSpec {
    Conv2dSpec::new(cin, cout, 3)
        .stride(stride)
        .dilation(dilation)
        .padding(dilation)
        .activation(act)
}

fn conv1x1(cin: usize, cout: usize, act: Activation) -> Conv2dSpec {
    Conv2dSpec::new(cin, cout, 1).activation(act)
}

/// MobileNetV2 inverted-residual settings (t, c, n, s).
const MOBILENET_V2: [(usize, usize, usize, usize); 7] = [
    (1, 16, 1, 1),
    (6, 24, 2, 2),
    (6, 32, 3, 2),
    (6, 64, 4, 2),
    (6, 96, 3, 1),
    (6, 160, 3, 2),
    (6, 320, 1, 1),
];

fn mobilenet_v2<S: LayerSource>(
    b: &mut PlanBuilder<S>,
    x: ValueId,
    strides: &mut StrideTracker,
) -> Result<Features, ModelError> {
    let relu6 = Activation::Relu6;
    let mut x = b.conv("backbone.stem", conv3x3(3, 32, 2, 1, relu6), x, None)?;
    strides.stride = 2;
    let (mut cin, mut block, mut low) = (32, 0, None);
    for (t, c, n, s) in MOBILENET_V2 {
        for i in 0..n {
            let (stride, dilation) = strides.next(if i == 0 { s } else { 1 });
            let hidden = cin * t;
            let prefix = format!("backbone.blocks.{block}");
            let h = if t == 1 {
                x
            } else {
                b.conv(&format!("{prefix}.expand"), conv1x1(cin, hidden, relu6), x, None)?
            };
            let h = b.conv(
                &format!("{prefix}.depthwise"),
                conv3x3(hidden, hidden, stride, dilation, relu6).groups(hidden),
                h,
                None,
            )?;
            let residual = (stride == 1 && cin == c).then_some(x);
            x = b.conv(
                &format!("{prefix}.project"),
                conv1x1(hidden, c, Activation::None),
                h,
                residual,
            )?;
            if block == 2 {
                low = Some(x);
            }
            cin = c;
            block += 1;
        }
    }
    Ok(Features { low: low.expect("MobileNetV2 has a block 2"), high: x })
}

fn resnet<S: LayerSource>(
    b: &mut PlanBuilder<S>,
    x: ValueId,
    layers: [usize; 4],
    strides: &mut StrideTracker,
) -> Result<Features, ModelError> {
    let relu = Activation::Relu;
    let x = b.conv(
        "backbone.stem",
        Conv2dSpec::new(3, 64, 7).stride(2).padding(3).activation(relu),
        x,
        None,
    )?;
    let mut x = b.max_pool(x, MaxPoolSpec { kernel: 3, stride: 2, padding: 1 })?;
    strides.stride = 4;
    let (mut cin, mut low) = (64, x);
    for (l, &blocks) in layers.iter().enumerate() {
        let width = 64 << l;
        let cout = width * 4;
        for block in 0..blocks {
            let prefix = format!("backbone.layer{}.{block}", l + 1);
            let (stride, dilation) = if block == 0 {
                strides.next(if l == 0 { 1 } else { 2 })
            } else {
                (1, strides.dilation())
            };
            let h = b.conv(&format!("{prefix}.conv1"), conv1x1(cin, width, relu), x, None)?;
            let h = b.conv(
                &format!("{prefix}.conv2"),
                conv3x3(width, width, stride, dilation, relu),
                h,
                None,
            )?;
            let shortcut = if block == 0 {
                b.conv(
                    &format!("{prefix}.downsample"),
                    Conv2dSpec::new(cin, cout, 1).stride(stride),
                    x,
                    None,
                )?
            } else {
                x
            };
            x =
                b.conv(&format!("{prefix}.conv3"), conv1x1(width, cout, relu), h, Some(shortcut))?;
            cin = cout;
        }
        if l == 0 {
            low = x;
        }
    }
    Ok(Features { low, high: x })
}

fn plain<S: LayerSource>(
    b: &mut PlanBuilder<S>,
    mut x: ValueId,
    channels: [usize; 4],
    strides: &mut StrideTracker,
) -> Result<Features, ModelError> {
    let relu = Activation::Relu;
    let (mut cin, mut low) = (3, x);
    strides.stride = 1;
    for (g, &c) in channels.iter().enumerate() {
        let (stride, dilation) = strides.next(2);
        x = b.conv(
            &format!("backbone.group{}.0", g + 1),
            conv3x3(cin, c, stride, dilation, relu),
            x,
            None,
        )?;
        x = b.conv(
            &format!("backbone.group{}.1", g + 1),
            conv3x3(c, c, 1, strides.dilation(), relu),
            x,
            None,
        )?;
        cin = c;
        if g == 1 {
            low = x;
        }
    }
    Ok(Features { low, high: x })
}

fn aspp<S: LayerSource>(
    b: &mut PlanBuilder<S>,
    config: &ModelConfig,
    x: ValueId,
) -> Result<ValueId, ModelError> {
    let relu = Activation::Relu;
    let s = b.shape(x);
    let a = config.aspp_channels;
    let rates = &config.aspp_rates;
    if rates.is_empty() {
        return b.conv("aspp.project", conv1x1(s.c, a, relu), x, None);
    }
    let concat = b.value(Shape::new(s.n, (rates.len() + 1) * a, s.h, s.w));
    for (i, &rate) in rates.iter().enumerate() {
        let spec = if i == 0 { conv1x1(s.c, a, relu) } else { conv3x3(s.c, a, 1, rate, relu) };
        b.conv_into(&format!("aspp.branches.{i}"), spec, x, None, concat, ChannelOffset(i * a))?;
    }
    let pooled = b.global_avg_pool(x);
    let pooled = b.conv("aspp.pool", conv1x1(s.c, a, relu), pooled, None)?;
    b.broadcast_into(pooled, concat, ChannelOffset(rates.len() * a));
    b.conv("aspp.project", conv1x1((rates.len() + 1) * a, a, relu), concat, None)
}

fn alignment(config: &ModelConfig) -> CornerAlignment {
    if config.align_corners {
        CornerAlignment::Corners
    } else {
        CornerAlignment::HalfPixel
    }
}

/// Builds the plan of `config` for an input of `input` shape, drawing layers from `source`.
pub fn build<S: LayerSource>(
    config: &ModelConfig,
    input: Shape,
    source: &mut S,
) -> Result<Plan, ModelError> {
    config.validate()?;
    if input.c != 3 {
        return Err(ModelError::Graph(format!("the network takes RGB input, not {input}")));
    }
    let mut b = PlanBuilder::new(source);
    let x = b.value(input);
    let mut strides = StrideTracker { output_stride: config.output_stride, stride: 1, dilation: 1 };
    let features = match config.backbone {
        Backbone::MobilenetV2 => mobilenet_v2(&mut b, x, &mut strides)?,
        Backbone::Resnet { layers } => resnet(&mut b, x, layers, &mut strides)?,
        Backbone::Plain { channels } => plain(&mut b, x, channels, &mut strides)?,
    };
    let context = aspp(&mut b, config, features.high)?;

    let low = b.shape(features.low);
    let a = config.aspp_channels;
    let decoder = b.value(Shape::new(low.n, a + config.low_level_channels, low.h, low.w));
    let align = alignment(config);
    b.resize_into(
        context,
        ResizeSpec { out_h: low.h, out_w: low.w, alignment: align },
        decoder,
        ChannelOffset(0),
    );
    let low_spec = conv1x1(low.c, config.low_level_channels, Activation::Relu);
    b.conv_into("decoder.low_level", low_spec, features.low, None, decoder, ChannelOffset(a))?;

    let mut head = |name: &str, outputs: usize| -> Result<(ValueId, HeadChain), ModelError> {
        let first = b.node_count();
        let mut h = decoder;
        for (j, &width) in config.head_channels.iter().enumerate() {
            let cin = b.shape(h).c;
            h = b.conv(
                &format!("heads.{name}.{j}"),
                conv3x3(cin, width, 1, 1, Activation::Relu),
                h,
                None,
            )?;
        }
        let cin = b.shape(h).c;
        let logits =
            b.conv(&format!("heads.{name}.out"), conv1x1(cin, outputs, Activation::None), h, None)?;
        let layers = (first..b.node_count()).filter_map(|i| b.conv_layer_at(i)).collect();
        let full = b.value(Shape::new(input.n, outputs, input.h, input.w));
        let upsample = ResizeSpec { out_h: input.h, out_w: input.w, alignment: align };
        b.resize_into(logits, upsample, full, ChannelOffset(0));
        Ok((full, HeadChain { layers, logits, upsample, nodes: first..b.node_count() }))
    };
    let (confidence, _) = head("confidence", 2)?;
    let (angle, angle_chain) = head("angle", config.angle_bins)?;
    let (width, width_chain) = head("width", 1)?;
    let heads = HeadChains { features: decoder, angle: angle_chain, width: width_chain };
    Ok(b.finish(x, OutputIds { confidence, angle, width }, heads))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strides_become_dilations_past_the_output_stride() {
        let mut t = StrideTracker { output_stride: 16, stride: 2, dilation: 1 };
        assert_eq!(t.next(2), (2, 1)); // /4
        assert_eq!(t.next(2), (2, 1)); // /8
        assert_eq!(t.next(2), (2, 1)); // /16
        assert_eq!(t.next(2), (1, 1)); // would be /32: stride 1, keeps dilation 1
        assert_eq!(t.next(1), (1, 2)); // later blocks: dilation 2
        let mut t = StrideTracker { output_stride: 8, stride: 2, dilation: 1 };
        t.next(2);
        t.next(2);
        assert_eq!(t.next(2), (1, 1));
        assert_eq!(t.next(1), (1, 2));
        assert_eq!(t.next(2), (1, 2));
        assert_eq!(t.next(1), (1, 4));
    }
}
