//! The WGSL kernels (wgpu backend): peak search (`ops::peaks`: softmax, Gaussian smoothing,
//! local maxima, greedy suppression, top-k) on the confidence logits where the network left
//! them, so that decoding reads back a few records instead of a map. Shader:
//! `shaders/peaks.wgsl` (its header says how each kernel works).
//!
//! [`GpuPeakSearch`] holds what does not depend on the request (the smoothing and candidate
//! buffers, the three map kernels, the per-call [`PeakSearch`] uniform); the selection kernel
//! writes into a result buffer laid out by [`PeakRecords`], which the caller sizes for the
//! largest `top_k` it has seen (and the heads of `peak_heads` fill in).

use crate::backend::wgpu::params::wgsl_params;
use crate::backend::wgpu::{
    zeroed_words, GpuContext, GpuError, GpuPrecision, GpuTensor, PreparedDispatch, ShaderFamily,
    WordReadback, WORKGROUP_SIZE,
};
use crate::ops::peaks::{Peak, PeakSearch};
use crate::ops::{to_u32, OpError};
use crate::tensor::{Shape, Tensor};

const OP: &str = "peak search";

/// Taps of the widest smoothing kernel (sigma [`crate::ops::peaks::MAX_SIGMA`]: `2 * 300 + 1`).
const MAX_TAPS: usize = 601;
/// The vec4s of `struct Search` holding them (`MAX_TAP_VEC4S` in the shader).
const TAP_VEC4S: usize = MAX_TAPS.div_ceil(4);
/// Bytes of `struct Search`: four scalars, then the weights.
const SEARCH_BYTES: usize = 16 + TAP_VEC4S * 16;

wgsl_params! {
    /// Mirror of `struct Params` in `shaders/peaks.wgsl`.
    struct Params {
        batch: u32,
        height: u32,
        width: u32,
        item_len: u32,
        record_len: u32,
        _pad: [u32; 3],
    }
}

/// One item's peaks, best first, each with its head values (words of a result buffer).
pub type ItemPeaks<'w> = Vec<(Peak, &'w [f32])>;

/// The layout of a result buffer: per batch item [`Self::item_len`] f32 words, the number of
/// peaks found, then `k_cap` records of x, y, smoothed probability and `head_values` values
/// (the heads at the peak, where a caller evaluates them).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PeakRecords {
    /// Batch items.
    pub batch: usize,
    /// Most peaks per item the buffer holds.
    pub k_cap: usize,
    /// Words of head values per record.
    pub head_values: usize,
}

impl PeakRecords {
    /// Words of a record before its head values: x, y, smoothed probability.
    pub const PEAK_WORDS: usize = 3;

    /// Words of one record.
    pub fn record_len(&self) -> usize {
        Self::PEAK_WORDS + self.head_values
    }

    /// Words of one item: its count and `k_cap` records.
    pub fn item_len(&self) -> usize {
        1 + self.k_cap * self.record_len()
    }

    /// Words of the whole buffer.
    pub fn words(&self) -> usize {
        self.batch * self.item_len()
    }

    /// Words from the start up to the end of the last item's first `top_k` records: what a
    /// call with `top_k` (at most `k_cap`) reads back.
    pub fn words_for(&self, top_k: usize) -> usize {
        if self.batch == 0 {
            return 0;
        }
        (self.batch - 1) * self.item_len() + 1 + top_k.min(self.k_cap) * self.record_len()
    }

    /// Every item's peaks, best first, each with its head values, from the first
    /// [`Self::words_for`]`(top_k)` words of a result buffer.
    pub fn parse<'w>(
        &self,
        words: &'w [f32],
        top_k: usize,
    ) -> Result<Vec<ItemPeaks<'w>>, GpuError> {
        let bad = |detail: String| GpuError::Readback(format!("peak records: {detail}"));
        if words.len() < self.words_for(top_k) {
            return Err(bad(format!("{} words, expected {}", words.len(), self.words_for(top_k))));
        }
        (0..self.batch)
            .map(|item| {
                let base = item * self.item_len();
                let count = words[base];
                if !(0.0..=top_k.min(self.k_cap) as f32).contains(&count) {
                    return Err(bad(format!("item {item} has {count} peaks, at most {top_k}")));
                }
                Ok((0..count as usize)
                    .map(|j| {
                        let at = base + 1 + j * self.record_len();
                        let record = &words[at..at + self.record_len()];
                        let peak = Peak {
                            x: record[0] as usize,
                            y: record[1] as usize,
                            confidence: record[2],
                        };
                        (peak, &record[Self::PEAK_WORDS..])
                    })
                    .collect())
            })
            .collect()
    }
}

/// The peak search of one confidence map on the device: its buffers and map kernels, made
/// once; the request's settings are written per call ([`Self::write_search`]).
pub struct GpuPeakSearch {
    shape: Shape,
    /// The storage precision of the confidence map (the kernels' `elem`).
    precision: GpuPrecision,
    params: Params,
    search: wgpu::Buffer,
    smooth: wgpu::Buffer,
    counters: wgpu::Buffer,
    candidates: wgpu::Buffer,
    maps: [PreparedDispatch; 3],
}

impl GpuPeakSearch {
    /// Prepares the search of `confidence` (logits `[N, 2, H, W]`, class 1 graspable).
    pub fn new(ctx: &GpuContext, confidence: &GpuTensor) -> Result<Self, GpuError> {
        let s = confidence.shape;
        if s.c != 2 || s.plane() == 0 || s.n == 0 {
            return Err(OpError::Shape {
                op: OP,
                detail: format!("the confidence map is {s}, expected [N >= 1, 2, H >= 1, W >= 1]"),
            }
            .into());
        }
        let pixels = s.n * s.plane();
        let params = Params {
            batch: to_u32(OP, s.n)?,
            height: to_u32(OP, s.h)?,
            width: to_u32(OP, s.w)?,
            item_len: 0,
            record_len: 0,
            _pad: [0; 3],
        };
        let search = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("peak search settings"),
            size: SEARCH_BYTES as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let rows = zeroed_words(ctx, "peak rows", pixels)?;
        let smooth = zeroed_words(ctx, "peak smooth", pixels)?;
        let counters = zeroed_words(ctx, "peak counters", s.n)?;
        // A constant map makes every pixel a local maximum: room for all of them.
        let candidates = zeroed_words(ctx, "peak candidates", pixels)?;
        let prepare = |entry, buffers: &[(u32, &wgpu::Buffer)]| {
            PreparedDispatch::new(
                ctx,
                ShaderFamily::Peaks,
                confidence.precision,
                entry,
                &params,
                buffers,
                pixels,
            )
        };
        let maps = [
            prepare(
                "peak_blur_rows",
                &[(1, &search), (2, &confidence.buffer), (3, &rows), (5, &counters)],
            )?,
            prepare("peak_blur_cols", &[(1, &search), (3, &rows), (4, &smooth)])?,
            prepare(
                "peak_candidates",
                &[(1, &search), (4, &smooth), (5, &counters), (6, &candidates)],
            )?,
        ];
        Ok(Self {
            shape: s,
            precision: confidence.precision,
            params,
            search,
            smooth,
            counters,
            candidates,
            maps,
        })
    }

    /// The confidence map's shape.
    pub fn shape(&self) -> Shape {
        self.shape
    }

    /// Prepares the selection kernel, writing every item's peaks into `result` (laid out by
    /// `records`, `records.batch` the map's batch).
    pub fn select(
        &self,
        ctx: &GpuContext,
        records: PeakRecords,
        result: &wgpu::Buffer,
    ) -> Result<PreparedDispatch, GpuError> {
        if records.batch != self.shape.n || records.k_cap == 0 {
            return Err(OpError::Shape {
                op: OP,
                detail: format!(
                    "records for {} items of {} peaks, the map holds {} items",
                    records.batch, records.k_cap, self.shape.n
                ),
            }
            .into());
        }
        let params = Params {
            item_len: to_u32(OP, records.item_len())?,
            record_len: to_u32(OP, records.record_len())?,
            ..self.params
        };
        PreparedDispatch::new(
            ctx,
            ShaderFamily::Peaks,
            self.precision,
            "peak_select",
            &params,
            &[
                (1, &self.search),
                (4, &self.smooth),
                (5, &self.counters),
                (6, &self.candidates),
                (7, result),
            ],
            // One workgroup per item.
            self.shape.n * WORKGROUP_SIZE as usize,
        )
    }

    /// Writes the settings of the next search: `search`, returning at most `top_k` peaks per
    /// item (the caller's records must hold them).
    pub fn write_search(
        &self,
        ctx: &GpuContext,
        search: &PeakSearch,
        top_k: usize,
    ) -> Result<(), GpuError> {
        search.validate()?;
        let kernel = search.gaussian_kernel();
        if kernel.len() > MAX_TAPS {
            return Err(OpError::Spec {
                op: OP,
                detail: format!("{} smoothing taps exceed the shader's {MAX_TAPS}", kernel.len()),
            }
            .into());
        }
        let (h, w) = (self.shape.h as f32, self.shape.w as f32);
        // Bounded so the shader sees finite numbers; no distance or probability compares
        // differently: every squared distance is below h^2 + w^2, every probability in [0, 1].
        let min_distance2 = (search.min_distance * search.min_distance).min(h * h + w * w + 1.0);
        let min_confidence = search.min_confidence.clamp(-1.0, 2.0);
        let mut words = vec![0u32; SEARCH_BYTES / 4];
        words[0] = to_u32(OP, top_k.min(self.shape.plane()))?;
        words[1] = to_u32(OP, kernel.len() / 2)?;
        words[2] = min_confidence.to_bits();
        words[3] = min_distance2.to_bits();
        for (word, tap) in words[4..].iter_mut().zip(&kernel) {
            *word = tap.to_bits();
        }
        ctx.queue.write_buffer(&self.search, 0, bytemuck::cast_slice(&words));
        Ok(())
    }

    /// Records the probability, smoothing and candidate kernels (the selection is the
    /// caller's [`Self::select`] dispatch, recorded after them).
    pub fn record(&self, pass: &mut wgpu::ComputePass<'_>) {
        for d in &self.maps {
            d.record(pass);
        }
    }

    /// The dispatches [`Self::record`] records.
    pub fn dispatch_count(&self) -> usize {
        self.maps.len()
    }
}

/// Searches the peaks of every item of `confidence` on the device, one submission: the peaks
/// of each item, best first (the same as `backend::reference::peaks::find_peaks`).
pub fn find_peaks_gpu(
    ctx: &GpuContext,
    confidence: &Tensor,
    search: &PeakSearch,
) -> Result<Vec<Vec<Peak>>, GpuError> {
    search.validate()?;
    let map = GpuTensor::upload(ctx, confidence, GpuPrecision::F32)?;
    let peaks = GpuPeakSearch::new(ctx, &map)?;
    let top_k = search.top_k.min(confidence.shape().plane());
    let records = PeakRecords { batch: confidence.shape().n, k_cap: top_k.max(1), head_values: 0 };
    let result = zeroed_words(ctx, "peak records", records.words())?;
    let select = peaks.select(ctx, records, &result)?;
    peaks.write_search(ctx, search, top_k)?;
    let readback = WordReadback::new(ctx, records.words());
    let mut encoder =
        ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("peaks") });
    {
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("peaks"),
            timestamp_writes: None,
        });
        peaks.record(&mut pass);
        select.record(&mut pass);
    }
    let words = records.words_for(top_k);
    readback.record_copy(&mut encoder, &result, words)?;
    ctx.queue.submit([encoder.finish()]);
    let data = readback.read(ctx, words)?;
    Ok(records
        .parse(&data, top_k)?
        .into_iter()
        .map(|item| item.into_iter().map(|(peak, _)| peak).collect())
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn params_match_the_wgsl_struct() {
        crate::backend::wgpu::params::assert_matches_wgsl(
            ShaderFamily::Peaks,
            &Params::layout(),
            std::mem::size_of::<Params>(),
        );
    }

    #[test]
    fn the_search_uniform_holds_the_widest_kernel() {
        let widest = PeakSearch {
            top_k: 1,
            min_confidence: 0.0,
            min_distance: 0.0,
            sigma: crate::ops::peaks::MAX_SIGMA,
        };
        assert_eq!(widest.gaussian_kernel().len(), MAX_TAPS);
        let source = ShaderFamily::Peaks.source(GpuPrecision::F32);
        assert!(source.contains(&format!("const MAX_TAP_VEC4S: u32 = {TAP_VEC4S}u;")));
        let fields = ["top_k: u32", "radius: u32", "min_confidence: f32", "min_distance2: f32"];
        let start = source.find("struct Search {").expect("struct Search");
        let body = &source[start..start + source[start..].find('}').unwrap()];
        let mut at = 0;
        for field in fields.iter().chain(&["weights: array<vec4<f32>, MAX_TAP_VEC4S>"]) {
            let found = body[at..].find(field).unwrap_or_else(|| panic!("{field} in order"));
            at += found + field.len();
        }
    }

    #[test]
    fn records_lay_out_items_and_parse_back() {
        let records = PeakRecords { batch: 2, k_cap: 3, head_values: 2 };
        assert_eq!((records.record_len(), records.item_len(), records.words()), (5, 16, 32));
        assert_eq!(records.words_for(1), 16 + 1 + 5);
        let mut words = vec![0.0f32; records.words()];
        words[0] = 1.0;
        words[1..6].copy_from_slice(&[4.0, 7.0, 0.9, -1.0, 2.0]);
        words[16] = 0.0;
        let parsed = records.parse(&words, 3).unwrap();
        assert_eq!(parsed.len(), 2);
        assert_eq!(parsed[0], vec![(Peak { x: 4, y: 7, confidence: 0.9 }, &[-1.0f32, 2.0][..])]);
        assert!(parsed[1].is_empty());
        words[16] = 4.0;
        assert!(records.parse(&words, 3).is_err(), "more peaks than the records hold");
        assert!(records.parse(&words[..10], 3).is_err(), "too few words");
    }
}
