//! The whole path from an image to grasps in its own pixels: decode, preprocess, the model
//! engine, map decoding, and the mapping back through the region of interest. One way in:
//! [`Detector::run`] for a [`DetectRequest`], [`Detector::run_batch`] for several at once.
//!
//! - [`request`]: the request (image bytes or pixels, options, depth and camera);
//! - [`options`]: the per-request [`DetectOptions`], their limits and [`parse_scales`];
//! - [`detection`]: the answer ([`Detection`], [`StageTimings`]) and [`DetectError`];
//! - [`run_sizes`](mod@run_sizes): how a batch is split into runs of the network;
//! - [`merge`]: the grasps of several scales merged in the image's pixels.

use std::time::Instant;

use image::RgbImage;

use super::decode::{grasp_at_peak, DecodeConfig, DecodeError};
use super::depth_roi::{roi_from_depth, DepthRoi, DepthRoiConfig, DepthRoiError};
use super::preprocess::{
    decode_image, preprocess, ImageLimits, PreprocessConfig, PreprocessError, Roi,
};
use super::triangle::Grasp;
use super::Transform;
use crate::backend::{BackendError, Engine, GraspPoints};
use crate::tensor::{Shape, Tensor};

pub mod detection;
pub mod merge;
pub mod options;
pub mod request;
pub mod run_sizes;

pub use detection::{DetectError, Detection, StageTimings};
pub use merge::merge_across_scales;
pub use options::{
    parse_scales, DetectOptions, AUTO_SCALES, MAX_BASE_PX, MAX_SCALES, MAX_TOP_K, MIN_BASE_PX,
};
pub use request::{DepthInput, DetectImage, DetectRequest};
pub use run_sizes::{run_size_count, run_sizes};

fn ms_since(start: Instant) -> f64 {
    start.elapsed().as_secs_f64() * 1e3
}

/// A model engine with the image conventions of its configuration.
pub struct Detector {
    engine: Engine,
    preprocess: PreprocessConfig,
    decode: DecodeConfig,
    /// Limits applied to image bytes.
    pub limits: ImageLimits,
    max_batch: usize,
}

impl Detector {
    /// Wraps `engine`, taking input size, normalisation, angle bins, width scale and base from
    /// its model's configuration.
    pub fn new(engine: Engine, limits: ImageLimits) -> Self {
        let c = &engine.model().config;
        let preprocess =
            PreprocessConfig { input_size: c.input_size as u32, mean: c.mean, std: c.std };
        let decode = DecodeConfig {
            angle_bins: c.angle_bins,
            width_scale: c.width_scale,
            base: c.base,
            ..DecodeConfig::default()
        };
        Self { engine, preprocess, decode, limits, max_batch: 1 }
    }

    /// The engine (model and backend).
    pub fn engine(&self) -> &Engine {
        &self.engine
    }

    /// The largest batch one run of the network takes ([`Self::run_batch`]); 1 unless
    /// [`Self::set_max_batch`] raised it.
    pub fn max_batch(&self) -> usize {
        self.max_batch
    }

    /// Lets [`Self::run_batch`] (and the passes of one multi-scale detection) run up to
    /// `max_batch` inputs as one batch of the network, in runs of power-of-two sizes
    /// ([`run_sizes()`]); the engine keeps a prepared plan per run size. 1 (the default) runs
    /// every pass alone.
    pub fn set_max_batch(&mut self, max_batch: usize) {
        self.max_batch = max_batch.max(1);
        let sizes = run_size_count(self.max_batch);
        if self.engine.plan_capacity() < sizes {
            self.engine.set_plan_capacity(sizes);
        }
    }

    /// Detects grasps for one request: checks its options, decodes its image (bytes, under
    /// [`Self::limits`]), chooses the region (from depth where asked), preprocesses a
    /// `[1, 3, S, S]` input per scale, runs the network and the peak search, decodes and maps
    /// the grasps back to the image's pixels, merges the scales, and with depth lifts the
    /// grasps to metres. Every failure is a [`DetectError`].
    pub fn run(&mut self, request: &DetectRequest) -> Result<Detection, DetectError> {
        let prepared = self.prepare(request)?;
        let detection = self
            .detect_prepared(&[&prepared.input])
            .pop()
            .unwrap_or_else(|| Err(DetectError::Options("no input was given".into())))?;
        prepared.complete(request, detection)
    }

    /// Detects grasps for several requests at once, one result per request, in order, each
    /// the same as [`Self::run`] of that request alone gives (up to the backend's batch
    /// tolerance; tests/batching.rs) but for
    /// [`Detection::batch_size`] and the timings. Each request is prepared on its own (a
    /// request that fails there gets its own error); the passes of all of them with the same
    /// input shape are stacked and run through the network in batches of up to
    /// [`Self::max_batch`] ([`run_sizes()`]), then each is decoded with its own options.
    ///
    /// The peak search of a run uses the loosest settings of its inputs (the largest `top_k`,
    /// the lowest `min_confidence`; the distance and smoothing are the model's, the same for
    /// all) and each input keeps the peaks its own settings would have found: the search ranks
    /// peaks best first and suppresses only by better ones, so its first `top_k` peaks at or
    /// above a threshold do not depend on the peaks below it or past them. A run that fails is
    /// retried input by input, so each input gets its own error. Each input's `inference_ms`
    /// is the whole run it was part of.
    pub fn run_batch(&mut self, requests: &[DetectRequest]) -> Vec<Result<Detection, DetectError>> {
        let prepared: Vec<Result<Prepared, DetectError>> =
            requests.iter().map(|r| self.prepare(r)).collect();
        let inputs: Vec<&PreparedInput> =
            prepared.iter().filter_map(|p| p.as_ref().ok()).map(|p| &p.input).collect();
        let mut detections = self.detect_prepared(&inputs).into_iter();
        requests
            .iter()
            .zip(prepared)
            .map(|(request, prepared)| {
                let prepared = prepared?;
                let detection = detections.next().unwrap_or_else(|| {
                    Err(DetectError::Model(BackendError::Internal("an input did not run".into())))
                })?;
                prepared.complete(request, detection)
            })
            .collect()
    }

    /// The first half of a detection, everything before the network: checks the options,
    /// decodes the image, chooses the region (from depth where asked) and each scale's region,
    /// and preprocesses it into a `[1, 3, S, S]` input.
    fn prepare(&self, request: &DetectRequest) -> Result<Prepared, DetectError> {
        request.options.validate()?;
        match request.image {
            DetectImage::Encoded(bytes) => {
                let start = Instant::now();
                let image = decode_image(bytes, &self.limits)?;
                let decode_ms = ms_since(start);
                let (input, depth_roi) = self.prepare_pixels(&image, request, decode_ms)?;
                let image = request.keep_image.then_some(image);
                Ok(Prepared { input, depth_roi, image })
            }
            DetectImage::Decoded(image) => {
                let (input, depth_roi) = self.prepare_pixels(image, request, 0.0)?;
                let image = request.keep_image.then(|| image.clone());
                Ok(Prepared { input, depth_roi, image })
            }
        }
    }

    /// [`Self::prepare`] of decoded pixels, its timings saying decoding took `decode_ms`.
    fn prepare_pixels(
        &self,
        image: &RgbImage,
        request: &DetectRequest,
        decode_ms: f64,
    ) -> Result<(PreparedInput, Option<DepthRoi>), DetectError> {
        let Some(depth) = request.depth.filter(|d| d.roi_from_depth) else {
            return Ok((self.prepare_passes(image, &request.options, decode_ms)?, None));
        };
        let (width, height) = image.dimensions();
        depth.depth.check_aligned(width, height).map_err(DepthRoiError::from)?;
        let around = request.options.roi.unwrap_or_else(|| Roi::centered_square(width, height));
        around.check(width, height).map_err(PreprocessError::from)?;
        let start = Instant::now();
        let chosen = roi_from_depth(
            depth.depth,
            &depth.camera.intrinsics,
            &around,
            &DepthRoiConfig::default(),
        )?;
        let choosing_ms = ms_since(start);
        let options = DetectOptions { roi: Some(chosen.roi), ..request.options.clone() };
        let mut input = self.prepare_passes(image, &options, decode_ms)?;
        // Choosing the region is part of the preprocessing.
        input.timings.preprocess_ms += choosing_ms;
        Ok((input, Some(chosen)))
    }

    /// Each scale's region of `image` preprocessed into a network input (`options` checked).
    fn prepare_passes(
        &self,
        image: &RgbImage,
        options: &DetectOptions,
        decode_ms: f64,
    ) -> Result<PreparedInput, DetectError> {
        let (width, height) = image.dimensions();
        let roi = options.roi.unwrap_or_else(|| Roi::centered_square(width, height));
        let start = Instant::now();
        let passes = options
            .scales
            .iter()
            .map(|&scale| {
                let region = if scale == 1.0 { roi } else { roi.scaled(scale, width, height) };
                let (input, transform) = preprocess(image, Some(region), &self.preprocess)?;
                Ok(Pass { input, transform, scale })
            })
            .collect::<Result<Vec<_>, PreprocessError>>()?;
        let timings =
            StageTimings { decode_ms, preprocess_ms: ms_since(start), ..StageTimings::default() };
        Ok(PreparedInput { options: options.clone(), width, height, roi, passes, timings })
    }

    /// The second half of several detections (see [`Self::run_batch`]): their passes of the
    /// same input shape stacked and run in batches of up to [`Self::max_batch`], then each
    /// decoded with its own options and merged across its scales. One result per input.
    fn detect_prepared(
        &mut self,
        inputs: &[&PreparedInput],
    ) -> Vec<Result<Detection, DetectError>> {
        let mut slots: Vec<Slot> = inputs
            .iter()
            .map(|p| Slot {
                passes: vec![None; p.passes.len()],
                error: None,
                batch_size: 1,
                timings: p.timings,
            })
            .collect();
        // Every pass of every input, grouped by input shape (the detector's inputs are all the
        // model's input size, so one group unless a caller mixes sizes).
        let mut groups: Vec<(Shape, Vec<(usize, usize)>)> = Vec::new();
        for (i, p) in inputs.iter().enumerate() {
            for (k, pass) in p.passes.iter().enumerate() {
                let shape = pass.input.shape();
                match groups.iter_mut().find(|(s, _)| *s == shape) {
                    Some((_, items)) => items.push((i, k)),
                    None => groups.push((shape, vec![(i, k)])),
                }
            }
        }
        for (_, items) in &groups {
            let mut start = 0;
            for size in run_sizes(items.len(), self.max_batch) {
                self.run_items(inputs, &items[start..start + size], &mut slots);
                start += size;
            }
        }
        inputs.iter().zip(slots).map(|(p, slot)| self.finish(p, slot)).collect()
    }

    /// One run of the network over `items` (input, pass) as one batch; each item's grasps or
    /// error into its slot. A failed run of several is retried item by item.
    fn run_items(
        &mut self,
        inputs: &[&PreparedInput],
        items: &[(usize, usize)],
        slots: &mut [Slot],
    ) {
        if items.is_empty() {
            return;
        }
        let pass = |(i, k): (usize, usize)| &inputs[i].passes[k];
        // The loosest search of the run (see run_batch).
        let options = items.iter().map(|&(i, _)| &inputs[i].options);
        let loosest = DecodeConfig {
            top_k: options.clone().map(|o| o.top_k).max().unwrap_or(1),
            min_confidence: options.map(|o| o.min_confidence).fold(f32::INFINITY, f32::min),
            ..self.decode.clone()
        };
        let run = |detector: &mut Self| -> Result<(GraspPoints, f64), DetectError> {
            loosest.validate()?;
            let stacked;
            let input = if items.len() == 1 {
                &pass(items[0]).input
            } else {
                let tensors: Vec<&Tensor> = items.iter().map(|&it| &pass(it).input).collect();
                stacked = Tensor::stack(&tensors)
                    .map_err(|e| DetectError::Model(BackendError::Internal(e.to_string())))?;
                &stacked
            };
            let start = Instant::now();
            let points = detector.engine.grasp_points(input, &loosest.peak_search())?;
            if points.items.len() != items.len() {
                return Err(DetectError::Model(BackendError::Internal(format!(
                    "a run of {} inputs gave the grasp points of {}",
                    items.len(),
                    points.items.len()
                ))));
            }
            Ok((points, ms_since(start)))
        };
        let (points, run_ms) = match run(self) {
            Ok(done) => done,
            Err(e) if items.len() == 1 => {
                slots[items[0].0].error.get_or_insert(e);
                return;
            }
            Err(_) => {
                for item in items {
                    self.run_items(inputs, std::slice::from_ref(item), slots);
                }
                return;
            }
        };
        // Inference is the network up to the confidence map, the peak search, then the angle
        // and width heads at the peaks (computed there alone where the backend can: see
        // backend::native::layers::peak_heads); searching peaks on the host counts as postprocessing.
        let host_search_ms = points.host_search_seconds * 1e3;
        for (&(i, k), found) in items.iter().zip(points.items) {
            let start = Instant::now();
            let input = &inputs[i];
            let options = &input.options;
            let config = DecodeConfig {
                top_k: options.top_k,
                min_confidence: options.min_confidence,
                ..self.decode.clone()
            };
            let transform = &input.passes[k].transform;
            let grasps = found
                .iter()
                .filter(|point| point.peak.confidence >= options.min_confidence)
                .take(options.top_k)
                .map(|point| {
                    let (peak, heads) = (&point.peak, &point.heads);
                    let mut mapped =
                        grasp_at_peak(peak, &heads.angle, heads.width, &config)?.mapped(transform);
                    if let Some(base) = options.base {
                        mapped.base = base;
                    }
                    Ok(mapped)
                })
                .collect::<Result<Vec<_>, DecodeError>>();
            let slot = &mut slots[i];
            slot.timings.inference_ms += run_ms - host_search_ms;
            slot.timings.postprocess_ms += host_search_ms + ms_since(start);
            slot.batch_size = slot.batch_size.max(items.len());
            match grasps {
                Ok(grasps) => slot.passes[k] = Some(grasps),
                Err(e) => {
                    slot.error.get_or_insert(e.into());
                }
            }
        }
    }

    /// An input's detection from its passes' grasps: merged across scales, best first.
    fn finish(&self, input: &PreparedInput, slot: Slot) -> Result<Detection, DetectError> {
        if let Some(e) = slot.error {
            return Err(e);
        }
        let Slot { passes, mut timings, batch_size, .. } = slot;
        let options = &input.options;
        let start = Instant::now();
        let mut found = Vec::new();
        for (pass, grasps) in input.passes.iter().zip(passes) {
            let grasps = grasps.ok_or_else(|| {
                DetectError::Model(BackendError::Internal("a pass of the input did not run".into()))
            })?;
            found.extend(grasps.into_iter().map(|g| (g, pass.scale)));
        }
        let roi = input.roi;
        if options.scales.len() > 1 {
            // The decoder's peak distance, in the image pixels of the requested region.
            let radius =
                self.decode.min_distance * roi.w as f32 / self.preprocess.input_size as f32;
            found = merge_across_scales(found, radius, options.top_k);
        }
        let (grasps, mut scales): (Vec<Grasp>, Vec<f32>) = found.into_iter().unzip();
        if options.scales.len() == 1 {
            scales.clear();
        }
        timings.postprocess_ms += ms_since(start);
        let (width, height) = (input.width, input.height);
        Ok(Detection {
            grasps,
            scales,
            spatial: None,
            width,
            height,
            roi,
            timings,
            batch_size,
            depth_roi: None,
            image: None,
        })
    }
}

/// One region pass of a prepared input: the network input and the map back to image pixels.
#[derive(Clone, Debug)]
struct Pass {
    input: Tensor,
    transform: Transform,
    scale: f32,
}

/// A detection made ready for the network ([`Detector::prepare`]): its options, the image's
/// size, the region, one `[1, 3, S, S]` input per scale, and the decode and preprocess times.
#[derive(Clone, Debug)]
struct PreparedInput {
    options: DetectOptions,
    width: u32,
    height: u32,
    roi: Roi,
    passes: Vec<Pass>,
    timings: StageTimings,
}

/// A prepared request: its network input, and what comes back with its detection.
struct Prepared {
    input: PreparedInput,
    /// The region's choice from depth, where the request asked for it.
    depth_roi: Option<DepthRoi>,
    /// The decoded image, where the request asked to keep it.
    image: Option<RgbImage>,
}

impl Prepared {
    /// The request's detection, with depth lifted to metres, the region's choice and the image.
    fn complete(
        self,
        request: &DetectRequest,
        mut detection: Detection,
    ) -> Result<Detection, DetectError> {
        if let Some(d) = &request.depth {
            detection.lift(d.depth, d.camera, d.reject_infeasible)?;
        }
        detection.depth_roi = self.depth_roi;
        detection.image = self.image;
        Ok(detection)
    }
}

/// What [`Detector::detect_prepared`] gathers of one input while its runs go.
struct Slot {
    passes: Vec<Option<Vec<Grasp>>>,
    error: Option<DetectError>,
    batch_size: usize,
    timings: StageTimings,
}
