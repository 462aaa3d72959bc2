//! What a detection gives back ([`Detection`], its [`StageTimings`]) and why one fails
//! ([`DetectError`]).

use image::RgbImage;
use thiserror::Error;

use super::super::decode::DecodeError;
use super::super::depth_roi::{DepthRoi, DepthRoiError};
use super::super::preprocess::{ImageError, PreprocessError, Roi};
use super::super::spatial::{
    lift, CameraSetup, DepthImage, Feasibility, Grasp3d, SpatialConfig, SpatialError,
};
use super::super::triangle::Grasp;
use crate::backend::BackendError;

/// Milliseconds spent in each stage.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimings {
    /// Image bytes to pixels.
    pub decode_ms: f64,
    /// ROI crop, resize, normalisation (and choosing the region from depth, where asked).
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
    /// The scale (of [`DetectOptions::scales`](super::DetectOptions::scales)) each grasp came
    /// from, in the grasps' order; empty for a one-scale detection.
    pub scales: Vec<f32>,
    /// Each grasp in metres, in the grasps' order, when depth was given ([`Detection::lift`]);
    /// `None` for a grasp with no depth reading at its point.
    pub spatial: Option<Vec<Option<Grasp3d>>>,
    /// Where the time went.
    pub timings: StageTimings,
    /// Inputs in the largest batch of the network this detection ran in (1: alone;
    /// [`Detector::run_batch`](super::Detector::run_batch)).
    pub batch_size: usize,
    /// How the region was chosen from depth, when the request asked for it
    /// ([`DepthInput::roi_from_depth`](super::DepthInput::roi_from_depth)): `roi` is its region.
    pub depth_roi: Option<DepthRoi>,
    /// The decoded image, when the request asked to keep it
    /// ([`DetectRequest::keep_image`](super::DetectRequest::keep_image)), e.g. to draw on.
    pub image: Option<RgbImage>,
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
    /// [`Detector::run`](super::Detector::run) does this for a request with depth.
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

/// Why a detection failed. Image, Preprocess, Options, DepthRoi and Spatial are the caller's
/// fault (bad request), the rest not.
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
    /// The grasps could not be lifted to metres: the depth or the camera of the request
    /// ([`Detection::lift`]).
    #[error(transparent)]
    Spatial(#[from] SpatialError),
}

impl DetectError {
    /// True when the request, not the service, is at fault.
    pub fn is_client_error(&self) -> bool {
        matches!(
            self,
            Self::Image(_)
                | Self::Preprocess(_)
                | Self::Options(_)
                | Self::DepthRoi(_)
                | Self::Spatial(_)
        )
    }
}
