//! The WGSL kernels (wgpu backend): a head chain (the angle or the width head) evaluated only
//! at the peaks the device found, or a whole map read there. Shader: `shaders/peak_heads.wgsl`.
//!
//! The design, per peak (exact, as `backend::native::layers::peak_heads` is on the CPU): a value of the
//! upsampled head map at pixel `(x, y)` is the bilinear mix of the head logits at the
//! upsampling's source taps, rows `y0, y1` and columns `x0, x1` (`y1 <= y0 + 1`), so a 2x2
//! window of logits at `(y0, x0)` holds every logit it needs. A same-size convolution of
//! padding `m` needs `m` more rows and columns of its input on each side, so the chain's
//! convolutions need a window of the decoder features of `2 + 2 M` rows and columns, `M` the
//! sum of their paddings. One gather kernel copies that window (zeros outside the map), then
//! one "valid convolution on windows" dispatch per layer of the chain shrinks it by its padding
//! (bias, activation, and the positions outside the map zeroed: the zero padding the dense
//! layer's next layer reads), whatever the chain's length; the last layer (the 1x1) leaves the
//! 2x2 logits, which a mix kernel blends into the peak's record. Every dispatch covers `k_cap`
//! peak slots per item and a slot past the item's count exits, so one set of dispatches serves
//! any `top_k` up to `k_cap` and reads the count the selection wrote on the device.
//!
//! Work: a layer's window output of `r x r` positions costs `r^2 * C_out * C_in * 9` per peak,
//! e.g. 4 x 4 x 64 x 304 x 9 = 2.8 M multiply-adds for the shipped heads' first layer, against
//! 80 x 80 times that for the dense layer.

use crate::backend::wgpu::ops::conv2d::GpuConv2dWeights;
use crate::backend::wgpu::ops::peaks::PeakRecords;
use crate::backend::wgpu::params::wgsl_params;
use crate::backend::wgpu::{
    words_buffer, zeroed_words, GpuContext, GpuError, GpuTensor, PreparedDispatch, ShaderFamily,
};
use crate::ops::resize::{source_taps, ResizeSpec};
use crate::ops::{to_u32, OpError};

const OP: &str = "heads at peaks";

wgsl_params! {
    /// Mirror of `struct Params` in `shaders/peak_heads.wgsl`.
    struct Params {
        batch: u32,
        k_cap: u32,
        item_len: u32,
        record_len: u32,
        in_c: u32,
        in_h: u32,
        in_w: u32,
        out_c: u32,
        out_h: u32,
        out_w: u32,
        kernel_h: u32,
        kernel_w: u32,
        dil_y: u32,
        dil_x: u32,
        margin_y: u32,
        margin_x: u32,
        map_c: u32,
        map_h: u32,
        map_w: u32,
        activation: u32,
        record_offset: u32,
        blocks: u32,
        _pad: [u32; 2],
    }
}

/// A window of the chain: channels, rows, columns, and its margin (rows and columns it reaches
/// above and left of the logits' top left tap).
#[derive(Clone, Copy)]
struct WindowShape {
    c: usize,
    h: usize,
    w: usize,
    margin: (usize, usize),
}

impl WindowShape {
    fn words(&self, slots: usize) -> usize {
        slots * self.c * self.h * self.w
    }
}

/// The dispatches that write one head's values into the records of the peaks, with the
/// buffers they own (windows, taps tables).
pub struct GpuPeakHeads {
    dispatches: Vec<PreparedDispatch>,
    _buffers: Vec<wgpu::Buffer>,
}

fn spec_error(detail: String) -> GpuError {
    OpError::Spec { op: OP, detail }.into()
}

fn base_params(records: PeakRecords, record_offset: usize) -> Result<Params, GpuError> {
    let u = |v: usize| to_u32(OP, v);
    Ok(Params {
        batch: u(records.batch)?,
        k_cap: u(records.k_cap)?,
        item_len: u(records.item_len())?,
        record_len: u(records.record_len())?,
        in_c: 0,
        in_h: 0,
        in_w: 0,
        out_c: 0,
        out_h: 0,
        out_w: 0,
        kernel_h: 1,
        kernel_w: 1,
        dil_y: 1,
        dil_x: 1,
        margin_y: 0,
        margin_x: 0,
        map_c: 0,
        map_h: 0,
        map_w: 0,
        activation: 0,
        record_offset: u(PeakRecords::PEAK_WORDS + record_offset)?,
        blocks: 0,
        _pad: [0; 2],
    })
}

/// Refuses record offsets whose `values` values do not fit the records' head values.
fn check_offset(records: PeakRecords, record_offset: usize, values: usize) -> Result<(), GpuError> {
    if record_offset + values > records.head_values {
        return Err(spec_error(format!(
            "{values} values at offset {record_offset} do not fit {} head values per record",
            records.head_values
        )));
    }
    Ok(())
}

impl GpuPeakHeads {
    /// Prepares a head chain at the peaks of `result` (laid out by `records`): `layers`, its
    /// convolutions in order (stride 1, same size, ungrouped; the last writes the logits), on
    /// the decoder `features` (`[N, C, h, w]`, the logits' size), upsampled by `upsample` to
    /// the peaks' map; its values go to head value `record_offset..` of every record.
    pub fn at_peaks(
        ctx: &GpuContext,
        layers: &[&GpuConv2dWeights],
        features: &GpuTensor,
        upsample: &ResizeSpec,
        records: PeakRecords,
        record_offset: usize,
        result: &wgpu::Buffer,
    ) -> Result<Self, GpuError> {
        let fs = features.shape;
        let precision = features.precision;
        let last = layers.last().ok_or_else(|| spec_error("a head has no layer".into()))?;
        check_offset(records, record_offset, last.spec().out_channels)?;
        if fs.n != records.batch || fs.plane() == 0 || upsample.out_h == 0 || upsample.out_w == 0 {
            return Err(spec_error(format!(
                "features {fs} for {} items upsampled to {}x{}",
                records.batch, upsample.out_w, upsample.out_h
            )));
        }
        let mut channels = fs.c;
        let mut margin = (0, 0);
        for (i, l) in layers.iter().enumerate() {
            let s = l.spec();
            let same_size = s.stride == (1, 1)
                && s.padding.0 * 2 == s.dilation.0 * (s.kernel.0 - 1)
                && s.padding.1 * 2 == s.dilation.1 * (s.kernel.1 - 1);
            if !same_size || s.groups != 1 || s.in_channels != channels {
                return Err(spec_error(format!(
                    "layer {i} ({s:?}) is not an ungrouped stride-1 same-size convolution of \
                     {channels} channels"
                )));
            }
            channels = s.out_channels;
            margin = (margin.0 + s.padding.0, margin.1 + s.padding.1);
        }

        let taps = |out: usize, len: usize| -> Vec<[f32; 4]> {
            (0..out)
                .map(|d| {
                    let (i0, i1, frac) = source_taps(d, len, out, upsample.alignment);
                    [i0 as f32, i1 as f32, frac, 0.0]
                })
                .collect()
        };
        let taps_y = words_buffer(ctx, "head taps y", &taps(upsample.out_h, fs.h).concat())?;
        let taps_x = words_buffer(ctx, "head taps x", &taps(upsample.out_w, fs.w).concat())?;

        let slots = records.batch * records.k_cap;
        let u = |v: usize| to_u32(OP, v);
        let base = Params {
            map_c: u(fs.c)?,
            map_h: u(fs.h)?,
            map_w: u(fs.w)?,
            ..base_params(records, record_offset)?
        };
        let mut window = WindowShape { c: fs.c, h: 2 + 2 * margin.0, w: 2 + 2 * margin.1, margin };
        let mut input = zeroed_words(ctx, "head window", window.words(slots))?;
        let mut dispatches = vec![PreparedDispatch::new(
            ctx,
            ShaderFamily::PeakHeads,
            precision,
            "window_gather",
            &Params {
                out_c: u(window.c)?,
                out_h: u(window.h)?,
                out_w: u(window.w)?,
                margin_y: u(margin.0)?,
                margin_x: u(margin.1)?,
                ..base
            },
            &[(1, &taps_y), (2, &taps_x), (3, result), (4, &features.buffer), (8, &input)],
            window.words(slots),
        )?];
        let mut buffers = vec![];
        for l in layers {
            let s = l.spec();
            let (ry, rx) = (window.margin.0 - s.padding.0, window.margin.1 - s.padding.1);
            let next = WindowShape {
                c: s.out_channels,
                h: window.h - 2 * s.padding.0,
                w: window.w - 2 * s.padding.1,
                margin: (ry, rx),
            };
            let output = zeroed_words(ctx, "head window", next.words(slots))?;
            let blocks = next.c.div_ceil(4);
            let params = Params {
                in_c: u(window.c)?,
                in_h: u(window.h)?,
                in_w: u(window.w)?,
                out_c: u(next.c)?,
                out_h: u(next.h)?,
                out_w: u(next.w)?,
                kernel_h: u(s.kernel.0)?,
                kernel_w: u(s.kernel.1)?,
                dil_y: u(s.dilation.0)?,
                dil_x: u(s.dilation.1)?,
                margin_y: u(ry)?,
                margin_x: u(rx)?,
                activation: s.activation.code(),
                blocks: u(blocks)?,
                ..base
            };
            dispatches.push(PreparedDispatch::new(
                ctx,
                ShaderFamily::PeakHeads,
                precision,
                "window_conv",
                &params,
                &[
                    (1, &taps_y),
                    (2, &taps_x),
                    (3, result),
                    (5, &input),
                    (6, l.packed()),
                    (7, l.bias()),
                    (8, &output),
                ],
                slots * blocks * next.h * next.w,
            )?);
            buffers.push(std::mem::replace(&mut input, output));
            window = next;
        }
        // The window is now the 2x2 logits at the top left tap.
        dispatches.push(PreparedDispatch::new(
            ctx,
            ShaderFamily::PeakHeads,
            precision,
            "window_mix",
            &Params { in_c: u(window.c)?, in_h: u(window.h)?, in_w: u(window.w)?, ..base },
            &[(1, &taps_y), (2, &taps_x), (3, result), (5, &input)],
            slots * window.c,
        )?);
        buffers.extend([input, taps_y, taps_x]);
        Ok(Self { dispatches, _buffers: buffers })
    }

    /// Prepares the read of a whole output `map` (`[N, C, H, W]`, the peaks' map size) at the
    /// peaks of `result`, into head value `record_offset..` of every record (dense heads).
    pub fn from_map(
        ctx: &GpuContext,
        map: &GpuTensor,
        records: PeakRecords,
        record_offset: usize,
        result: &wgpu::Buffer,
    ) -> Result<Self, GpuError> {
        let s = map.shape;
        let precision = map.precision;
        check_offset(records, record_offset, s.c)?;
        if s.n != records.batch {
            return Err(spec_error(format!("a map {s} for {} items", records.batch)));
        }
        let u = |v: usize| to_u32(OP, v);
        let params = Params {
            map_c: u(s.c)?,
            map_h: u(s.h)?,
            map_w: u(s.w)?,
            ..base_params(records, record_offset)?
        };
        let gather = PreparedDispatch::new(
            ctx,
            ShaderFamily::PeakHeads,
            precision,
            "map_gather",
            &params,
            &[(3, result), (4, &map.buffer)],
            records.batch * records.k_cap * s.c,
        )?;
        Ok(Self { dispatches: vec![gather], _buffers: Vec::new() })
    }

    /// Records the dispatches, after the selection that wrote the peaks.
    pub fn record(&self, pass: &mut wgpu::ComputePass<'_>) {
        for d in &self.dispatches {
            d.record(pass);
        }
    }

    /// The dispatches [`Self::record`] records.
    pub fn dispatch_count(&self) -> usize {
        self.dispatches.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn params_match_the_wgsl_struct() {
        crate::backend::wgpu::params::assert_matches_wgsl(
            ShaderFamily::PeakHeads,
            &Params::layout(),
            std::mem::size_of::<Params>(),
        );
    }
}
