//! From client bytes to the network input, and back: safe PNG/JPEG decoding under a pixel limit,
//! the region of interest, the crop + bilinear resize + normalisation GNAC expects
//! (docs/model.md: `x = (rgb/255 - mean) / std`), and the [`Transform`] that maps grasps found in
//! network-input pixels back to the client's image.
//!
//! Pixel coordinates here are pixel *index* coordinates: the centre of column `c` is `x = c`.
//!
//! One file per concept, each re-exported here:
//! - `image_bytes`: [`decode_image`] under [`ImageLimits`], and why bytes are refused
//!   ([`ImageError`]).
//! - `roi`: the region of interest ([`Roi`]: parsed, checked, scaled, placed) and [`RoiError`].
//! - `transform`: the axis-aligned [`Transform`] between pixel frames, and grasps mapped by it.
//! - `input`: the network input ([`preprocess()`], [`PreprocessConfig`], [`PreprocessError`]):
//!   crop, bilinear resize, normalisation.

mod image_bytes;
mod input;
mod roi;
#[cfg(test)]
mod test_util;
mod transform;

pub use image_bytes::{decode_image, ImageError, ImageLimits};
pub use input::{preprocess, PreprocessConfig, PreprocessError};
pub use roi::{Roi, RoiError};
pub use transform::Transform;
