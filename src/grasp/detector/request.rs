//! One request for [`Detector::run`](super::Detector::run) /
//! [`Detector::run_batch`](super::Detector::run_batch): the image (bytes or pixels), the
//! per-request [`DetectOptions`] (region of interest, scales, top_k, threshold, base), optional
//! depth with its camera, and whether to hand the decoded image back.
//!
//! ```no_run
//! # use trigrasp::grasp::{DetectOptions, DetectRequest, Detector};
//! # fn demo(detector: &mut Detector, png: &[u8]) -> Result<(), trigrasp::grasp::DetectError> {
//! let request = DetectRequest::encoded(png)
//!     .with_options(DetectOptions { top_k: 3, ..DetectOptions::default() })
//!     .with_scales(vec![1.0, 0.67]);
//! for grasp in detector.run(&request)?.grasps {
//!     println!("{grasp:?}");
//! }
//! # Ok(())
//! # }
//! ```

use image::RgbImage;

use super::super::preprocess::Roi;
use super::super::spatial::{CameraSetup, DepthImage};
use super::DetectOptions;

/// The image of a request.
#[derive(Clone, Copy, Debug)]
pub enum DetectImage<'a> {
    /// PNG or JPEG bytes, decoded under the detector's image limits (timed as `decode_ms`).
    Encoded(&'a [u8]),
    /// Pixels already decoded (`decode_ms` is 0).
    Decoded(&'a RgbImage),
}

/// Depth aligned pixel for pixel with the colour image, and the camera it was taken with. With
/// depth, a detection's grasps are lifted to metres ([`Detection::lift`](super::Detection::lift):
/// `spatial` and the gripper checks), and the region of interest may be chosen from it.
#[derive(Clone, Copy, Debug)]
pub struct DepthInput<'a> {
    /// The depth image.
    pub depth: &'a DepthImage,
    /// Intrinsics (they size the region from depth), pose and gripper (the lifting).
    pub camera: &'a CameraSetup,
    /// Choose the region of interest from the depth so that the table lands at the training
    /// scale ([`roi_from_depth`](crate::grasp::depth_roi::roi_from_depth)), centred where
    /// `options.roi` (or the default centred square) is; the choice comes back as
    /// [`Detection::depth_roi`](super::Detection::depth_roi).
    pub roi_from_depth: bool,
    /// Drop the grasps that fail a gripper check (or have no depth reading).
    pub reject_infeasible: bool,
}

impl<'a> DepthInput<'a> {
    /// `depth` taken by `camera`: lift the grasps, keep them all, the region as the options say.
    pub fn new(depth: &'a DepthImage, camera: &'a CameraSetup) -> Self {
        Self { depth, camera, roi_from_depth: false, reject_infeasible: false }
    }
}

/// Everything one detection needs: build it with [`DetectRequest::encoded`] or
/// [`DetectRequest::decoded`] and the `with_*` methods, or as a struct literal.
#[derive(Clone, Debug)]
pub struct DetectRequest<'a> {
    /// The image.
    pub image: DetectImage<'a>,
    /// Region of interest, scales, top_k, threshold and base (checked by the detector).
    pub options: DetectOptions,
    /// Depth and camera, for grasps in metres and the region chosen from depth.
    pub depth: Option<DepthInput<'a>>,
    /// Hand the decoded image back in [`Detection::image`](super::Detection::image) (a decoded
    /// input is copied).
    pub keep_image: bool,
}

impl<'a> DetectRequest<'a> {
    /// PNG or JPEG `bytes` with the default options.
    pub fn encoded(bytes: &'a [u8]) -> Self {
        Self::of(DetectImage::Encoded(bytes))
    }

    /// A decoded `image` with the default options.
    pub fn decoded(image: &'a RgbImage) -> Self {
        Self::of(DetectImage::Decoded(image))
    }

    fn of(image: DetectImage<'a>) -> Self {
        Self { image, options: DetectOptions::default(), depth: None, keep_image: false }
    }

    /// With these options.
    pub fn with_options(self, options: DetectOptions) -> Self {
        Self { options, ..self }
    }

    /// With this region of interest (image pixels).
    pub fn with_roi(mut self, roi: Roi) -> Self {
        self.options.roi = Some(roi);
        self
    }

    /// With these scales (multi-scale detection, [`DetectOptions::scales`]).
    pub fn with_scales(mut self, scales: Vec<f32>) -> Self {
        self.options.scales = scales;
        self
    }

    /// With depth and its camera.
    pub fn with_depth(self, depth: DepthInput<'a>) -> Self {
        Self { depth: Some(depth), ..self }
    }

    /// Handing the decoded image back.
    pub fn keeping_image(self) -> Self {
        Self { keep_image: true, ..self }
    }
}
