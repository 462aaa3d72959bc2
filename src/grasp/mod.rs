//! Grasps: from a client's image to the network input, and from GNAC's output maps to ranked
//! three-finger grasps in the client's pixels (SPEC sections 1, 3, 4).
//!
//! - [`triangle`]: the oriented base-fixed triangle [`Grasp`] {x, y, theta, w, d}, the Cornell
//!   [`GraspRectangle`], exact convex-polygon IoU, angle distances and the paper's match test.
//! - [`mod@preprocess`]: safe PNG/JPEG decoding under a pixel limit ([`decode_image`]), the region of
//!   interest ([`Roi`]), crop + bilinear resize + normalisation ([`preprocess()`]) and the
//!   [`Transform`] back to image pixels.
//! - [`mod@decode`]: output maps to grasps ([`find_grasp_peaks`], then [`grasp_at_peak`]): softmax, smoothing, peaks
//!   with non-maximum suppression, angle bins with sub-bin refinement, width.
//! - [`overlay`]: grasps drawn on an image ([`draw_grasps`]; with depth [`draw_checked`]: the
//!   grasps that fail a gripper check dashed, with their flags; the letters come from a small
//!   bitmap font, `glyphs`).
//! - [`spatial`]: grasps in metres from an aligned depth image and the camera's intrinsics
//!   ([`spatial::lift`]): finger positions, surface normal, 6-DoF pose, gripper checks.
//! - [`depth_roi`]: the region of interest chosen from depth, so that the table lands at the
//!   training scale ([`depth_roi::roi_from_depth`]).
//! - [`detector`]: the whole path, bytes -> grasps in the image's pixels ([`Detector`]), with
//!   per-stage timings: [`Detector::run`] for one [`DetectRequest`], [`Detector::run_batch`] for
//!   several run through the network as one batch.
//!
//! Units: pixels (f32), x right, y down; angles in radians, counter-clockwise on screen.

pub mod decode;
pub mod depth_roi;
pub mod detector;
mod glyphs;
pub mod overlay;
mod png_rows;
pub mod preprocess;
pub mod spatial;
pub mod triangle;

pub use decode::{find_grasp_peaks, grasp_at_peak, DecodeConfig, DecodeError, Peak};
pub use detector::{
    parse_scales, run_size_count, run_sizes, DepthInput, DetectError, DetectImage, DetectOptions,
    DetectRequest, Detection, Detector, StageTimings, AUTO_SCALES, MAX_TOP_K,
};
pub use overlay::{
    check_letters, draw_checked, draw_grasp, draw_grasps, grasp_colour, ColourBy, OverlayStyle,
    CHECK_LEGEND, INFEASIBLE_COLOUR, RANK_PALETTE,
};
pub use preprocess::{
    decode_image, preprocess, ImageError, ImageLimits, PreprocessConfig, PreprocessError, Roi,
    RoiError, Transform,
};
pub use triangle::{
    angle_distance, axis_distance, convex_intersection, convex_iou, normalize_angle, polygon_area,
    Grasp, GraspRectangle, MatchCriteria, Point,
};
