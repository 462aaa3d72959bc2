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
use crate::backend::{BackendError, Engine};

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
    #[error(transparent)]
    Image(#[from] ImageError),
    #[error(transparent)]
    Preprocess(#[from] PreprocessError),
    #[error("invalid option: {0}")]
    Options(String),
    #[error("model failure: {0}")]
    Model(#[from] BackendError),
    #[error("decoding the network's maps failed: {0}")]
    Decode(#[from] DecodeError),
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
        Self { engine, preprocess, decode, limits }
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
        options.validate()?;
        let start = Instant::now();
        let image = decode_image(bytes, &self.limits)?;
        let decode_ms = ms_since(start);
        let detection = self.detect_timed(&image, options, decode_ms)?;
        Ok((detection, image))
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
        options.validate()?;
        let (width, height) = image.dimensions();
        let roi = options.roi.unwrap_or_else(|| Roi::centered_square(width, height));
        let mut timings = StageTimings { decode_ms, ..StageTimings::default() };
        let mut found = Vec::new();
        for &scale in &options.scales {
            let region = if scale == 1.0 { roi } else { roi.scaled(scale, width, height) };
            let grasps = self.detect_in(image, region, options, &mut timings)?;
            found.extend(grasps.into_iter().map(|g| (g, scale)));
        }
        let start = Instant::now();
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
        Ok(Detection { grasps, scales, spatial: None, width, height, roi, timings })
    }

    /// One pass of the network over `roi`: the grasps in the image's pixels, best first; the
    /// stages' times added to `timings`.
    fn detect_in(
        &mut self,
        image: &RgbImage,
        roi: Roi,
        options: &DetectOptions,
        timings: &mut StageTimings,
    ) -> Result<Vec<Grasp>, DetectError> {
        let start = Instant::now();
        let (input, transform) = preprocess(image, Some(roi), &self.preprocess)?;
        timings.preprocess_ms += ms_since(start);

        // Inference is the network up to the confidence map, the peak search, then the angle
        // and width heads at the peaks (computed there alone where the backend can: see
        // backend::native::peak_heads); searching peaks on the host counts as postprocessing.
        let config = DecodeConfig {
            top_k: options.top_k,
            min_confidence: options.min_confidence,
            ..self.decode.clone()
        };
        config.validate()?;
        let start = Instant::now();
        let points = self.engine.grasp_points(&input, &config.peak_search())?;
        let host_search_ms = points.host_search_seconds * 1e3;
        timings.inference_ms += ms_since(start) - host_search_ms;
        timings.postprocess_ms += host_search_ms;
        let points = points.items.into_iter().next().unwrap_or_default();

        let start = Instant::now();
        let grasps = points
            .iter()
            .map(|point| {
                let (peak, heads) = (&point.peak, &point.heads);
                let mut mapped =
                    grasp_at_peak(peak, &heads.angle, heads.width, &config)?.mapped(&transform);
                if let Some(base) = options.base {
                    mapped.base = base;
                }
                Ok(mapped)
            })
            .collect::<Result<Vec<_>, DecodeError>>()?;
        timings.postprocess_ms += ms_since(start);
        Ok(grasps)
    }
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
