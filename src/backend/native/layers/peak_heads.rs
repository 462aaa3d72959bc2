//! The angle and width heads evaluated only at chosen output pixels (the confidence peaks).
//!
//! Decoding reads the angle and width maps at a handful of peaks, yet computing them densely is
//! two thirds of the heads' cost (each head's first 3x3 convolution reads all 304 decoder
//! channels at stride 4). A map value at output pixel `(x, y)` is a bilinear mix of at most 2x2
//! head logits (the upsampling's source taps), and each logit depends on a small window of the
//! decoder features (the chain's receptive field). So the same value comes from running the
//! head's convolutions, unpadded, on that window alone: after each layer the positions that lie
//! outside the map are zeroed, which is exactly the zero padding the dense layer sees. The
//! results equal the dense maps up to floating-point summation order.

use crate::backend::native::channels_last::ChannelsLast;
use crate::backend::native::{
    conv2d_native_into, ConvCall, ConvScratch, NativeOptions, PackedConv,
};
use crate::backend::BackendError;
use crate::model::graph::{HeadChain, Network};
use crate::ops::resize::{bilinear_sample, source_taps};
use crate::ops::ChannelOffset;
use crate::tensor::{Shape, Tensor};

/// The decoder features the heads read: planar, or the channels-last image the bf16 plan keeps.
#[derive(Clone, Copy)]
pub enum FeatureMap<'a> {
    /// `[N, C, H, W]` f32.
    Planar(&'a Tensor),
    /// One image (batch item 0).
    ChannelsLast(&'a ChannelsLast),
}

impl FeatureMap<'_> {
    fn shape(&self) -> Shape {
        match self {
            Self::Planar(t) => t.shape(),
            Self::ChannelsLast(image) => image.shape(),
        }
    }
}

/// A window of a map: rows `top..top + h`, columns `left..left + w` (may reach outside it).
struct Window {
    top: isize,
    left: isize,
    values: Tensor,
}

/// The network's layers as a plan runs them: their weights, the plan's packed forms, its
/// threads and precision.
#[derive(Clone, Copy)]
pub struct PlanLayers<'a> {
    /// The layers (and their weights).
    pub network: &'a Network,
    /// The plan's packed weights per network layer (may be empty: packed per call).
    pub packed: &'a [PackedConv],
    /// Threads and precision.
    pub options: NativeOptions,
}

/// The values of `chain`'s output map at output pixel `(x, y)` of batch item `item`, computed
/// from the decoder `features` (`[N, C, H, W]`, the map size of the head logits), with the
/// layers as `layers` runs them (its network's weights, packed forms and options).
pub fn chain_at(
    layers: &PlanLayers,
    chain: &HeadChain,
    features: FeatureMap,
    item: usize,
    (x, y): (usize, usize),
    scratch: &mut ConvScratch,
) -> Result<Vec<f32>, BackendError> {
    let PlanLayers { network, packed, options } = *layers;
    let fs = features.shape();
    let up = chain.upsample;
    if item >= fs.n || x >= up.out_w || y >= up.out_h {
        return Err(BackendError::Internal(format!(
            "head sample at item {item}, pixel ({x}, {y}) is outside the {}x{} output",
            up.out_w, up.out_h
        )));
    }
    let (y0, y1, fy) = source_taps(y, fs.h, up.out_h, up.alignment);
    let (x0, x1, fx) = source_taps(x, fs.w, up.out_w, up.alignment);
    let layers: Vec<_> = chain.layers.iter().map(|l| &network.layers[l.0]).collect();
    let mut margin = (0isize, 0isize);
    for l in &layers {
        let s = &l.spec;
        let same_size = s.stride == (1, 1)
            && s.padding.0 * 2 == s.dilation.0 * (s.kernel.0 - 1)
            && s.padding.1 * 2 == s.dilation.1 * (s.kernel.1 - 1);
        if !same_size {
            return Err(BackendError::Internal(format!(
                "{}: heads evaluated at pixels need stride-1, same-size convolutions",
                l.name
            )));
        }
        margin = (margin.0 + s.padding.0 as isize, margin.1 + s.padding.1 as isize);
    }
    let (top, left) = (y0 as isize - margin.0, x0 as isize - margin.1);
    let (h, w) = (y1 - y0 + 1 + 2 * margin.0 as usize, x1 - x0 + 1 + 2 * margin.1 as usize);
    let mut window = Window { top, left, values: Tensor::zeros(Shape::new(1, fs.c, h, w)) };
    window.copy_from(features, item);
    for (l, layer) in layers.into_iter().zip(&chain.layers) {
        let spec = crate::ops::conv2d::Conv2dSpec { padding: (0, 0), ..l.spec };
        let shape = spec
            .output_shape(window.values.shape())
            .map_err(|e| BackendError::Internal(format!("{}: {e}", l.name)))?;
        let mut out = Tensor::zeros(shape);
        let call = ConvCall {
            input: &window.values,
            weights: &l.weights,
            spec: &spec,
            residual: None,
            out: &mut out,
            offset: ChannelOffset(0),
        };
        conv2d_native_into(call, scratch, options, packed.get(layer.0))
            .map_err(|e| BackendError::Internal(format!("{}: {e}", l.name)))?;
        window = Window {
            top: window.top + l.spec.padding.0 as isize,
            left: window.left + l.spec.padding.1 as isize,
            values: out,
        };
        window.zero_outside(fs.h, fs.w);
    }
    // The window now covers exactly rows y0..=y1, columns x0..=x1 of the logits.
    let v = &window.values;
    let (r1, c1) = (y1 - y0, x1 - x0);
    Ok((0..v.shape().c)
        .map(|c| bilinear_sample(v.plane(0, c), c1 + 1, (0, r1, fy), (0, c1, fx)))
        .collect())
}

impl Window {
    /// Fills the window from batch item `item` of `map`; positions outside the map stay 0.
    fn copy_from(&mut self, map: FeatureMap, item: usize) {
        let map = match map {
            FeatureMap::Planar(t) => t,
            FeatureMap::ChannelsLast(image) => return self.copy_from_image(image),
        };
        let ms = map.shape();
        let ws = self.values.shape();
        for c in 0..ws.c {
            let plane = map.plane(item, c);
            for r in 0..ws.h {
                let my = self.top + r as isize;
                if my < 0 || my >= ms.h as isize {
                    continue;
                }
                let (lo, hi) = (self.left.max(0), (self.left + ws.w as isize).min(ms.w as isize));
                if lo >= hi {
                    continue;
                }
                let src =
                    &plane[my as usize * ms.w + lo as usize..my as usize * ms.w + hi as usize];
                let dst = ws.index(0, c, r, (lo - self.left) as usize);
                self.values.data_mut()[dst..dst + src.len()].copy_from_slice(src);
            }
        }
    }

    /// Fills the window from a channels-last image; positions outside it stay 0.
    fn copy_from_image(&mut self, image: &ChannelsLast) {
        let ms = image.shape();
        let ws = self.values.shape();
        let plane = ws.h * ws.w;
        for r in 0..ws.h {
            let my = self.top + r as isize;
            for col in 0..ws.w {
                let mx = self.left + col as isize;
                if my < 0 || my >= ms.h as isize || mx < 0 || mx >= ms.w as isize {
                    continue;
                }
                let pixel = image.pixel(my as usize, mx as usize);
                let values = self.values.data_mut();
                for (c, v) in pixel.enumerate() {
                    values[c * plane + r * ws.w + col] = v;
                }
            }
        }
    }

    /// Zeroes the positions outside an `h x w` map.
    fn zero_outside(&mut self, h: usize, w: usize) {
        let ws = self.values.shape();
        let (top, left) = (self.top, self.left);
        for c in 0..ws.c {
            for r in 0..ws.h {
                let my = top + r as isize;
                let start = ws.index(0, c, r, 0);
                let row = &mut self.values.data_mut()[start..start + ws.w];
                for (i, v) in row.iter_mut().enumerate() {
                    let mx = left + i as isize;
                    if my < 0 || my >= h as isize || mx < 0 || mx >= w as isize {
                        *v = 0.0;
                    }
                }
            }
        }
    }
}
