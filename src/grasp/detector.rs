//! The whole path from an image to grasps in its own pixels: decode, preprocess, the model
//! engine, map decoding, and the mapping back through the region of interest.

use std::time::Instant;

use image::RgbImage;
use thiserror::Error;

use super::decode::{grasp_at_peak, DecodeConfig, DecodeError};
use super::depth_roi::{roi_from_depth, DepthRoi, DepthRoiConfig, DepthRoiError};
use super::preprocess::{
    decode_image, preprocess, ImageError, ImageLimits, PreprocessConfig, PreprocessError, Roi,
};
use super::spatial::{
    lift, CameraSetup, DepthImage, Feasibility, Grasp3d, Intrinsics, SpatialConfig, SpatialError,
};
use super::triangle::Grasp;
use super::Transform;
use crate::backend::{BackendError, Engine, GraspPoints};
use crate::tensor::{Shape, Tensor};

/// What a caller may ask of one detection.
#[derive(Clone, Debug, PartialEq)]
pub struct DetectOptions {
    /// Region of interest in image pixels; `None` is the centred square.
    pub roi: Option<Roi>,
    /// Most grasps returned.
    pub top_k: usize,
    /// Smallest confidence returned, in [0, 1].
    pub min_confidence: f32,
    /// Base d in image pixels; `None` uses the model's (scaled to the image).
    pub base: Option<f32>,
    /// Multi-scale detection: the region of interest scaled by each factor around its centre
    /// (0.67: a tighter region, objects shown larger), the network run on each, the grasps
    /// merged with non-maximum suppression in the image's pixels. `[1.0]`: one pass.
    pub scales: Vec<f32>,
}

impl Default for DetectOptions {
    fn default() -> Self {
        Self { roi: None, top_k: 5, min_confidence: 0.1, base: None, scales: vec![1.0] }
    }
}

/// Most scales one detection may ask for.
pub const MAX_SCALES: usize = 4;

/// The scales `scales=auto` (`--scales auto`) stands for: the region and its inner 0.67, so
/// objects of a whole frame's default region (0.67 of the training scale) are also seen at the
/// training scale. Chosen by docs/accuracy.md's scale table (the whole frame gains 12-14 strict
/// points with it) against the cost per extra scale in docs/benchmarks.md (one more pass of the
/// network).
pub const AUTO_SCALES: [f32; 2] = [1.0, 0.67];

/// Parses the scales of a detection: `auto` ([`AUTO_SCALES`]) or comma-separated factors, each
/// in [0.25, 4] written as a plain decimal (one integer digit, at most 6 decimals: `1`, `0.67`),
/// 1 to [`MAX_SCALES`] of them. As strict as the OpenAPI pattern of `scales`.
pub fn parse_scales(text: &str) -> Result<Vec<f32>, DetectError> {
    let shown: String = text.chars().take(64).collect();
    let plain = |s: &str| {
        let (int, frac) = s.split_once('.').unwrap_or((s, ""));
        let ok = int.len() == 1
            && int.bytes().all(|b| b.is_ascii_digit())
            && (s.len() == 1 || (1..=6).contains(&frac.len()))
            && frac.bytes().all(|b| b.is_ascii_digit());
        ok.then(|| s.parse::<f32>().ok()).flatten()
    };
    let scales = if text == "auto" {
        AUTO_SCALES.to_vec()
    } else {
        text.split(',').map(plain).collect::<Option<Vec<f32>>>().ok_or_else(|| {
            DetectError::Options(format!(
                "scales must be \"auto\" or comma-separated factors in [0.25, 4] (e.g. 1,0.67), not {shown:?}"
            ))
        })?
    };
    check_scales(&scales)?;
    Ok(scales)
}

fn check_scales(scales: &[f32]) -> Result<(), DetectError> {
    if scales.is_empty() || scales.len() > MAX_SCALES {
        return Err(DetectError::Options(format!(
            "scales takes 1 to {MAX_SCALES} factors, not {}",
            scales.len()
        )));
    }
    if let Some(bad) = scales.iter().find(|s| !(s.is_finite() && (0.25..=4.0).contains(*s))) {
        return Err(DetectError::Options(format!("a scale must be in [0.25, 4], not {bad}")));
    }
    Ok(())
}

/// Most grasps one request may ask for.
pub const MAX_TOP_K: usize = 100;
/// Smallest base d a request may ask for, pixels (a hundredth of a pixel: below it the
/// triangle is a line).
pub const MIN_BASE_PX: f32 = 0.01;
/// Largest base d a request may ask for, pixels.
pub const MAX_BASE_PX: f32 = 100_000.0;

/// Milliseconds spent in each stage.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimings {
    /// Image bytes to pixels.
    pub decode_ms: f64,
    /// ROI crop, resize, normalisation.
    pub preprocess_ms: f64,
    /// The network.
    pub inference_ms: f64,
    /// Maps to grasps, mapping back.
    pub postprocess_ms: f64,
}

impl StageTimings {
    /// Sum of the stages.
    pub fn total_ms(&self) -> f64 {
        self.decode_ms + self.preprocess_ms + self.inference_ms + self.postprocess_ms
    }
}

/// The grasps of one image.
#[derive(Clone, Debug)]
pub struct Detection {
    /// Grasps in the image's pixels, best first.
    pub grasps: Vec<Grasp>,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// The region of interest used.
    pub roi: Roi,
    /// The scale (of [`DetectOptions::scales`]) each grasp came from, in the grasps' order;
    /// empty for a one-scale detection.
    pub scales: Vec<f32>,
    /// Each grasp in metres, in the grasps' order, when depth was given ([`Detection::lift`]);
    /// `None` for a grasp with no depth reading at its point.
    pub spatial: Option<Vec<Option<Grasp3d>>>,
    /// Where the time went.
    pub timings: StageTimings,
    /// Inputs in the largest batch of the network this detection ran in (1: alone;
    /// [`Detector::detect_batch`]).
    pub batch_size: usize,
}

impl Detection {
    /// The gripper checks of each grasp, in order, when depth was given (a grasp with no depth
    /// reading fails `no_valid_depth`); `None` for a colour-only detection.
    pub fn feasibility(&self) -> Option<Vec<Feasibility>> {
        let spatial = self.spatial.as_ref()?;
        let no_depth = Feasibility { no_valid_depth: true, ..Feasibility::default() };
        Some(spatial.iter().map(|s| s.as_ref().map_or(no_depth, |s| s.feasibility)).collect())
    }

    /// Lifts every grasp to metres with `depth` (aligned with the image) and `setup`: each
    /// grasp's base d becomes the gripper's base projected at its depth ("base-fixed" in metres),
    /// and with `reject_infeasible` the grasps that fail a check (or have no depth) are dropped.
    pub fn lift(
        &mut self,
        depth: &DepthImage,
        setup: &CameraSetup,
        reject_infeasible: bool,
    ) -> Result<(), SpatialError> {
        setup.validate()?;
        depth.check_aligned(self.width, self.height)?;
        let pose = setup.pose()?;
        let config = SpatialConfig::default();
        let mut kept = Vec::with_capacity(self.grasps.len());
        let mut lifted = Vec::with_capacity(self.grasps.len());
        let mut scales = Vec::with_capacity(self.scales.len());
        for (i, g) in self.grasps.iter().enumerate() {
            let result = lift(g, depth, &setup.intrinsics, &setup.gripper, pose.as_ref(), &config);
            let feasible = result.as_ref().is_some_and(|(s, _)| !s.feasibility.any());
            if reject_infeasible && !feasible {
                continue;
            }
            kept.push(result.as_ref().map_or(*g, |(_, based)| *based));
            lifted.push(result.map(|(s, _)| s));
            scales.extend(self.scales.get(i));
        }
        self.grasps = kept;
        self.scales = scales;
        self.spatial = Some(lifted);
        Ok(())
    }
}

/// Why a detection failed. Image, Preprocess, Options and DepthRoi are the caller's fault (bad
/// request), the rest not.
#[derive(Debug, Error)]
pub enum DetectError {
    /// The image bytes could not be decoded (empty, unsupported, corrupt, too large).
    #[error(transparent)]
    Image(#[from] ImageError),
    /// The image could not be prepared for the network: a bad region of interest, input size or
    /// normalisation.
    #[error(transparent)]
    Preprocess(#[from] PreprocessError),
    /// A detection option the client set is malformed or out of range (e.g. top_k,
    /// min_confidence, scales).
    #[error("invalid option: {0}")]
    Options(String),
    /// The backend failed to run the network.
    #[error("model failure: {0}")]
    Model(#[from] BackendError),
    /// The network's maps could not be turned into grasps.
    #[error("decoding the network's maps failed: {0}")]
    Decode(#[from] DecodeError),
    /// The region of interest could not be chosen from depth.
    #[error(transparent)]
    DepthRoi(#[from] DepthRoiError),
}

impl DetectError {
    /// True when the request, not the service, is at fault.
    pub fn is_client_error(&self) -> bool {
        matches!(self, Self::Image(_) | Self::Preprocess(_) | Self::Options(_) | Self::DepthRoi(_))
    }
}

impl DetectOptions {
    /// Checks the values a client controls.
    pub fn validate(&self) -> Result<(), DetectError> {
        if self.top_k == 0 || self.top_k > MAX_TOP_K {
            return Err(DetectError::Options(format!(
                "top_k must be between 1 and {MAX_TOP_K}, not {}",
                self.top_k
            )));
        }
        if !(0.0..=1.0).contains(&self.min_confidence) {
            return Err(DetectError::Options(format!(
                "min_confidence must be in [0, 1], not {}",
                self.min_confidence
            )));
        }
        check_scales(&self.scales)?;
        if let Some(base) = self.base {
            if !(MIN_BASE_PX..=MAX_BASE_PX).contains(&base) {
                return Err(DetectError::Options(format!(
                    "base must be from {MIN_BASE_PX} to {MAX_BASE_PX} pixels, not {base}"
                )));
            }
        }
        Ok(())
    }
}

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

    /// Decodes PNG or JPEG bytes and detects grasps in them.
    pub fn detect_bytes(
        &mut self,
        bytes: &[u8],
        options: &DetectOptions,
    ) -> Result<Detection, DetectError> {
        self.detect_decoded(bytes, options).map(|(detection, _)| detection)
    }

    /// Decodes PNG or JPEG bytes and detects grasps in them; returns the decoded image too (to
    /// draw on). The timings include the decoding.
    pub fn detect_decoded(
        &mut self,
        bytes: &[u8],
        options: &DetectOptions,
    ) -> Result<(Detection, RgbImage), DetectError> {
        let (prepared, image) = self.prepare_decoded(bytes, options)?;
        Ok((self.detect_prepared(&prepared)?, image))
    }

    /// [`Self::detect_decoded`] with the region of interest chosen from `depth` (aligned with
    /// the image) and the camera's `intrinsics` ([`roi_from_depth`]), centred where
    /// `options.roi` (or the default centred square) is; returns that choice too.
    pub fn detect_decoded_depth_roi(
        &mut self,
        bytes: &[u8],
        options: &DetectOptions,
        depth: &DepthImage,
        intrinsics: &Intrinsics,
    ) -> Result<(Detection, RgbImage, DepthRoi), DetectError> {
        options.validate()?;
        let start = Instant::now();
        let image = decode_image(bytes, &self.limits)?;
        let decode_ms = ms_since(start);
        let (detection, chosen) =
            self.detect_depth_roi_timed(&image, options, depth, intrinsics, decode_ms)?;
        Ok((detection, image, chosen))
    }

    /// [`Self::detect`] with the region of interest chosen from depth (see
    /// [`Self::detect_decoded_depth_roi`]).
    pub fn detect_depth_roi(
        &mut self,
        image: &RgbImage,
        options: &DetectOptions,
        depth: &DepthImage,
        intrinsics: &Intrinsics,
    ) -> Result<(Detection, DepthRoi), DetectError> {
        self.detect_depth_roi_timed(image, options, depth, intrinsics, 0.0)
    }

    fn detect_depth_roi_timed(
        &mut self,
        image: &RgbImage,
        options: &DetectOptions,
        depth: &DepthImage,
        intrinsics: &Intrinsics,
        decode_ms: f64,
    ) -> Result<(Detection, DepthRoi), DetectError> {
        let (width, height) = image.dimensions();
        depth.check_aligned(width, height).map_err(DepthRoiError::from)?;
        let around = options.roi.unwrap_or_else(|| Roi::centered_square(width, height));
        around.check(width, height).map_err(PreprocessError::from)?;
        let start = Instant::now();
        let chosen = roi_from_depth(depth, intrinsics, &around, &DepthRoiConfig::default())?;
        let choosing_ms = ms_since(start);
        let options = DetectOptions { roi: Some(chosen.roi), ..options.clone() };
        let mut detection = self.detect_timed(image, &options, decode_ms)?;
        // Choosing the region is part of the preprocessing.
        detection.timings.preprocess_ms += choosing_ms;
        Ok((detection, chosen))
    }

    /// Detects grasps in a decoded image.
    pub fn detect(
        &mut self,
        image: &RgbImage,
        options: &DetectOptions,
    ) -> Result<Detection, DetectError> {
        self.detect_timed(image, options, 0.0)
    }

    /// [`Self::detect`], its timings saying decoding took `decode_ms`.
    fn detect_timed(
        &mut self,
        image: &RgbImage,
        options: &DetectOptions,
        decode_ms: f64,
    ) -> Result<Detection, DetectError> {
        let prepared = self.prepare_timed(image, options, decode_ms)?;
        self.detect_prepared(&prepared)
    }

    /// The largest batch one run of the network takes ([`Self::detect_batch`]); 1 unless
    /// [`Self::set_max_batch`] raised it.
    pub fn max_batch(&self) -> usize {
        self.max_batch
    }

    /// Lets [`Self::detect_batch`] (and the passes of one multi-scale detection) run up to
    /// `max_batch` inputs as one batch of the network, in runs of power-of-two sizes
    /// ([`run_sizes`]); the engine keeps a prepared plan per run size. 1 (the default) runs
    /// every pass alone.
    pub fn set_max_batch(&mut self, max_batch: usize) {
        self.max_batch = max_batch.max(1);
        let sizes = run_size_count(self.max_batch);
        if self.engine.plan_capacity() < sizes {
            self.engine.set_plan_capacity(sizes);
        }
    }

    /// The first half of a detection, everything before the network: checks the options,
    /// chooses each scale's region and preprocesses it into a `[1, 3, S, S]` input.
    pub fn prepare(
        &self,
        image: &RgbImage,
        options: &DetectOptions,
    ) -> Result<PreparedInput, DetectError> {
        self.prepare_timed(image, options, 0.0)
    }

    /// Decodes PNG or JPEG bytes (under the detector's image limits) and [`Self::prepare`]s
    /// them; returns the decoded image too (to draw on). The timings include the decoding.
    pub fn prepare_decoded(
        &self,
        bytes: &[u8],
        options: &DetectOptions,
    ) -> Result<(PreparedInput, RgbImage), DetectError> {
        options.validate()?;
        let start = Instant::now();
        let image = decode_image(bytes, &self.limits)?;
        let decode_ms = ms_since(start);
        let prepared = self.prepare_timed(&image, options, decode_ms)?;
        Ok((prepared, image))
    }

    fn prepare_timed(
        &self,
        image: &RgbImage,
        options: &DetectOptions,
        decode_ms: f64,
    ) -> Result<PreparedInput, DetectError> {
        options.validate()?;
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

    /// The second half of a detection: the network, the peaks and the grasps of one prepared
    /// input ([`Self::detect_batch`] of one).
    pub fn detect_prepared(&mut self, prepared: &PreparedInput) -> Result<Detection, DetectError> {
        self.detect_batch(std::slice::from_ref(prepared))
            .pop()
            .unwrap_or_else(|| Err(DetectError::Options("no input was given".into())))
    }

    /// Detects grasps in several prepared inputs at once: their passes of the same input shape
    /// are stacked and run through the network in batches of up to [`Self::max_batch`]
    /// ([`run_sizes`]), then each is decoded with its own options. One result per input, in
    /// order, each the same as [`Self::detect_prepared`] of that input alone gives (up to the
    /// backend's batch tolerance; tests/batching.rs). The peak search of a run uses the loosest
    /// settings of its inputs (the largest `top_k`, the lowest `min_confidence`; the distance and
    /// smoothing are the model's, the same for all) and each input keeps the peaks its own
    /// settings would have found: the search ranks peaks best first and suppresses only by
    /// better ones, so its first `top_k` peaks at or above a threshold do not depend on the
    /// peaks below it or past them. A run that fails is retried input by input, so each input
    /// gets its own error. Each input's `inference_ms` is the whole run it was part of.
    pub fn detect_batch(
        &mut self,
        inputs: &[PreparedInput],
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
        inputs: &[PreparedInput],
        items: &[(usize, usize)],
        slots: &mut [Slot],
    ) {
        if items.is_empty() {
            return;
        }
        let pass = |(i, k): (usize, usize)| &inputs[i].passes[k];
        // The loosest search of the run (see detect_batch).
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
                    .map_err(|e| DetectError::Model(BackendError::Graph(e.to_string())))?;
                &stacked
            };
            let start = Instant::now();
            let points = detector.engine.grasp_points(input, &loosest.peak_search())?;
            if points.items.len() != items.len() {
                return Err(DetectError::Model(BackendError::Graph(format!(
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
                DetectError::Model(BackendError::Graph("a pass of the input did not run".into()))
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
        Ok(Detection { grasps, scales, spatial: None, width, height, roi, timings, batch_size })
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
pub struct PreparedInput {
    options: DetectOptions,
    width: u32,
    height: u32,
    roi: Roi,
    passes: Vec<Pass>,
    timings: StageTimings,
}

impl PreparedInput {
    /// The options it was prepared with.
    pub fn options(&self) -> &DetectOptions {
        &self.options
    }

    /// The network input shape of its passes (`[1, 3, S, S]`).
    pub fn input_shape(&self) -> Option<Shape> {
        self.passes.first().map(|p| p.input.shape())
    }

    /// Its passes through the network (one per scale).
    pub fn passes(&self) -> usize {
        self.passes.len()
    }
}

/// What [`Detector::detect_batch`] gathers of one input while its runs go.
struct Slot {
    passes: Vec<Option<Vec<Grasp>>>,
    error: Option<DetectError>,
    batch_size: usize,
    timings: StageTimings,
}

/// The run sizes [`Detector::detect_batch`] splits `count` inputs into: powers of two, largest
/// first, each at most `max_batch` (e.g. 5 at most 8: 4 and 1; 6 at most 2: 2, 2, 2), so that an
/// engine prepares few plans (one per size, [`run_size_count`]).
pub fn run_sizes(count: usize, max_batch: usize) -> Vec<usize> {
    let cap = 1usize << (usize::BITS - 1 - max_batch.max(1).leading_zeros());
    let mut sizes = Vec::new();
    let mut left = count;
    while left > 0 {
        let size = cap.min(1 << (usize::BITS - 1 - left.leading_zeros()));
        sizes.push(size);
        left -= size;
    }
    sizes
}

/// The different run sizes up to `max_batch` (1, 2, 4, ...): the plans a batching engine keeps.
pub fn run_size_count(max_batch: usize) -> usize {
    (usize::BITS - max_batch.max(1).leading_zeros()) as usize
}

/// The grasps of several scales as one list: best confidence first, each kept only when no
/// better one lies within `radius` image pixels of it, at most `top_k`.
pub fn merge_across_scales(
    mut found: Vec<(Grasp, f32)>,
    radius: f32,
    top_k: usize,
) -> Vec<(Grasp, f32)> {
    found.sort_by(|a, b| b.0.confidence.total_cmp(&a.0.confidence));
    let mut kept: Vec<(Grasp, f32)> = Vec::with_capacity(top_k);
    for (g, scale) in found {
        if kept.len() == top_k {
            break;
        }
        if kept.iter().all(|(k, _)| k.center().distance(g.center()) > radius) {
            kept.push((g, scale));
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grasp(x: f32, y: f32, confidence: f32) -> Grasp {
        Grasp::new(x, y, 0.0, 30.0, 20.0, confidence)
    }

    #[test]
    fn scales_merge_best_first_without_near_duplicates() {
        let found = vec![
            (grasp(10.0, 10.0, 0.5), 1.0),
            (grasp(12.0, 10.0, 0.9), 0.67), // the same place, better: it wins
            (grasp(80.0, 10.0, 0.7), 1.0),
            (grasp(200.0, 10.0, 0.2), 0.67),
        ];
        let merged = merge_across_scales(found.clone(), 5.0, 10);
        let got: Vec<(f32, f32)> = merged.iter().map(|(g, s)| (g.confidence, *s)).collect();
        assert_eq!(got, vec![(0.9, 0.67), (0.7, 1.0), (0.2, 0.67)]);
        assert_eq!(merge_across_scales(found, 5.0, 2).len(), 2);
    }

    #[test]
    fn runs_are_powers_of_two_within_the_largest_batch() {
        assert_eq!(run_sizes(0, 8), Vec::<usize>::new());
        assert_eq!(run_sizes(5, 8), vec![4, 1]);
        assert_eq!(run_sizes(7, 8), vec![4, 2, 1]);
        assert_eq!(run_sizes(8, 8), vec![8]);
        assert_eq!(run_sizes(9, 8), vec![8, 1]);
        assert_eq!(run_sizes(6, 2), vec![2, 2, 2]);
        assert_eq!(run_sizes(3, 1), vec![1, 1, 1]);
        assert_eq!(run_sizes(20, 6), vec![4, 4, 4, 4, 4]);
        assert_eq!(run_sizes(3, 0), vec![1, 1, 1]);
        assert_eq!(run_size_count(1), 1);
        assert_eq!(run_size_count(8), 4);
        assert_eq!(run_size_count(32), 6);
        assert_eq!(run_size_count(31), 5);
    }

    #[test]
    fn scales_are_checked() {
        let with = |scales: Vec<f32>| DetectOptions { scales, ..DetectOptions::default() };
        assert!(with(vec![1.0, 0.67]).validate().is_ok());
        for bad in [vec![], vec![1.0; 5], vec![0.1], vec![f32::NAN], vec![1.0, 9.0]] {
            assert!(
                matches!(with(bad.clone()).validate(), Err(DetectError::Options(_))),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn a_scaled_region_keeps_its_centre_inside_the_image() {
        let roi = Roi { x: 80, y: 0, w: 480, h: 480 };
        assert_eq!(roi.scaled(0.5, 640, 480), Roi { x: 200, y: 120, w: 240, h: 240 });
        assert_eq!(roi.scaled(1.0, 640, 480), roi);
        // Larger than the image: the largest square that fits, centred (before the aspect was
        // kept this was the whole 640x480 frame, which squashed objects by 3/4 across).
        assert_eq!(roi.scaled(2.0, 640, 480), Roi { x: 80, y: 0, w: 480, h: 480 });
        let corner = Roi { x: 0, y: 0, w: 100, h: 100 };
        assert_eq!(corner.scaled(1.5, 640, 480), Roi { x: 0, y: 0, w: 150, h: 150 });
    }
}
