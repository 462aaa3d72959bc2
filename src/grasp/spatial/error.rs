//! Why a depth image, camera or gripper description cannot be used ([`SpatialError`]).

use thiserror::Error;

/// Why a depth image, camera or gripper description cannot be used.
#[derive(Debug, Error, PartialEq)]
pub enum SpatialError {
    /// The depth bytes are neither PNG nor TIFF, fail to decode, or the depth scale is not
    /// positive.
    #[error("the depth image is not a decodable 16-bit PNG or float TIFF: {0}")]
    DepthFormat(String),
    /// The depth image decodes but its channels or sample type are not one 16-bit unsigned or
    /// one float channel; holds what it has.
    #[error("the depth image has {0}; depth must be one 16-bit channel (PNG or TIFF, millimetres, ROS 16UC1) or one 32-bit float channel (TIFF, metres)")]
    DepthBitDepth(String),
    /// Raw float depth whose length is not `width * height` values (or is empty).
    #[error("a raw float depth image of {width}x{height} needs {expected} bytes, not {actual}")]
    DepthLength {
        /// Width given, pixels.
        width: u32,
        /// Height given, pixels.
        height: u32,
        /// Bytes needed: width * height * 4 (f32).
        expected: usize,
        /// Bytes given (4 per value given).
        actual: usize,
    },
    /// The depth image's size differs from the colour image's.
    #[error("the depth image is {depth_w}x{depth_h} but the colour image is {image_w}x{image_h}: they must be aligned pixel for pixel")]
    DepthSize {
        /// Depth image width, pixels.
        depth_w: u32,
        /// Depth image height, pixels.
        depth_h: u32,
        /// Colour image width, pixels.
        image_w: u32,
        /// Colour image height, pixels.
        image_h: u32,
    },
    /// Every depth value is zero or not finite.
    #[error("the depth image has no valid reading (all zero or not finite)")]
    DepthEmpty,
    /// The camera JSON does not parse, or its depth scale is not positive.
    #[error("invalid camera description: {0}")]
    Camera(String),
    /// fx or fy is not a positive pixel count under 100,000, or cx or cy is not finite.
    #[error("invalid camera intrinsics: {0}")]
    Intrinsics(String),
    /// The camera's pose is not rigid: non-finite entries, a last row other than 0 0 0 1, a
    /// rotation that is not orthonormal with determinant +1, or a quaternion far from unit.
    #[error("invalid camera pose: {0}")]
    Pose(String),
    /// The gripper's base, opening or clearance is not positive and under 2 m, or the opening
    /// range is empty.
    #[error("invalid gripper geometry: {0}")]
    Gripper(String),
}
