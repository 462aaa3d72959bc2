//! From client bytes to the network input, and back: safe PNG/JPEG decoding under a pixel limit,
//! the region of interest, the crop + bilinear resize + normalisation GNAC expects
//! (docs/model.md: `x = (rgb/255 - mean) / std`), and the [`Transform`] that maps grasps found in
//! network-input pixels back to the client's image.
//!
//! Pixel coordinates here are pixel *index* coordinates: the centre of column `c` is `x = c`.

use super::triangle::{direction, normal, Grasp, Point};
use crate::tensor::{Shape, Tensor};
use image::{ImageFormat, ImageReader, RgbImage};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::io::Cursor;
use std::str::FromStr;
use thiserror::Error;

// ---------------------------------------------------------------------------------------------
// Image bytes

/// Limits applied to untrusted image bytes by [`decode_image`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct ImageLimits {
    /// Largest accepted `width * height`, checked from the header before any pixel is decoded.
    pub max_pixels: u64,
}

impl Default for ImageLimits {
    /// 25 megapixels (e.g. 6000 x 4000), about 75 MB once decoded as RGB.
    fn default() -> Self {
        Self { max_pixels: 25_000_000 }
    }
}

/// Why image bytes were refused by [`decode_image`].
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum ImageError {
    /// No bytes at all.
    #[error("the image is empty (0 bytes)")]
    Empty,
    /// Not PNG or JPEG (`detected` names the format when it was recognised).
    #[error("unsupported image format{}; send PNG or JPEG", .detected.as_ref().map(|d| format!(" ({d})")).unwrap_or_default())]
    UnsupportedFormat {
        /// The format recognised, or `None` when the bytes matched no known format.
        detected: Option<String>,
    },
    /// The bytes claim to be PNG/JPEG but cannot be decoded: corrupt or truncated.
    #[error("the image is corrupt or truncated: {reason}")]
    Corrupt {
        /// Why decoding failed, as the decoder (or the truncation check) reported it.
        reason: String,
    },
    /// The header declares more pixels than allowed; nothing was decoded.
    #[error("the image is {width}x{height} = {} pixels, more than the limit of {max_pixels}", *.width as u64 * *.height as u64)]
    TooManyPixels {
        /// Width the header declares, pixels.
        width: u32,
        /// Height the header declares, pixels.
        height: u32,
        /// Most pixels (width * height) allowed.
        max_pixels: u64,
    },
    /// Decoding would need more memory than allowed (e.g. a huge compressed colour profile).
    #[error("decoding the image would need more memory than allowed: {reason}")]
    TooLarge {
        /// The decoder's limit error.
        reason: String,
    },
}

impl ImageError {
    fn corrupt(reason: impl fmt::Display) -> Self {
        ImageError::Corrupt { reason: reason.to_string() }
    }

    fn from_image(err: image::ImageError) -> Self {
        match err {
            image::ImageError::Unsupported(e) => {
                ImageError::UnsupportedFormat { detected: Some(e.to_string()) }
            }
            image::ImageError::Limits(e) => ImageError::TooLarge { reason: e.to_string() },
            other => ImageError::corrupt(other),
        }
    }
}

/// Decodes PNG or JPEG bytes into RGB (grey and alpha are converted, alpha dropped).
///
/// The format is guessed from the content, not from any name or content type. The dimensions
/// are read from the header first and checked against `limits` before anything is decoded, so
/// a decompression bomb costs only its header. Never panics, whatever the bytes (a panic inside
/// a decoder is caught and reported as [`ImageError::Corrupt`]).
pub fn decode_image(bytes: &[u8], limits: &ImageLimits) -> Result<RgbImage, ImageError> {
    if bytes.is_empty() {
        return Err(ImageError::Empty);
    }
    let run = std::panic::catch_unwind(|| decode_checked(bytes, limits));
    run.unwrap_or_else(|_| Err(ImageError::corrupt("the decoder failed on these bytes")))
}

/// Memory a decoder may use for metadata while reading the header (bytes).
const HEADER_ALLOC: u64 = 64 << 20;

fn alloc_limits(max_alloc: u64) -> image::Limits {
    let mut l = image::Limits::default();
    l.max_alloc = Some(max_alloc);
    l
}

fn decode_checked(bytes: &[u8], limits: &ImageLimits) -> Result<RgbImage, ImageError> {
    let guessed =
        ImageReader::new(Cursor::new(bytes)).with_guessed_format().map_err(ImageError::corrupt)?;
    let format = match guessed.format() {
        Some(f @ (ImageFormat::Png | ImageFormat::Jpeg)) => f,
        other => {
            return Err(ImageError::UnsupportedFormat {
                detected: other.map(|f| format!("{f:?}").to_uppercase()),
            })
        }
    };
    // Header only: the decoders read up to the first pixel data and allocate no pixel buffer,
    // but PNG decompresses metadata (an iCCP profile) on the way: bound that (png drops a
    // profile over the budget) and the row buffers it sizes from the header.
    let mut header = ImageReader::with_format(Cursor::new(bytes), format);
    header.limits(alloc_limits(HEADER_ALLOC));
    let (width, height) = header.into_dimensions().map_err(ImageError::from_image)?;
    if width as u64 * height as u64 > limits.max_pixels {
        return Err(ImageError::TooManyPixels { width, height, max_pixels: limits.max_pixels });
    }
    if width == 0 || height == 0 {
        return Err(ImageError::corrupt(format!("the header declares a {width}x{height} image")));
    }
    if format == ImageFormat::Jpeg && !jpeg_is_complete(bytes) {
        // The JPEG decoder fills a missing tail with grey and reports success: a truncated
        // upload must not become grasps on a half-grey picture.
        return Err(ImageError::corrupt(
            "the JPEG is truncated: no end-of-image marker after its last scan",
        ));
    }
    if format == ImageFormat::Png {
        // 8-bit RGB (the camera case) inflates and unfilters on two threads; anything else,
        // and anything that path refuses, is decoded below as always.
        if let Some(image) = super::png_rows::decode_rgb8(bytes) {
            return Ok(image);
        }
    }
    let mut reader = ImageReader::with_format(Cursor::new(bytes), format);
    // Worst case RGBA 16-bit, plus the metadata budget.
    let mut decode_limits =
        alloc_limits(limits.max_pixels.saturating_mul(8).saturating_add(HEADER_ALLOC));
    decode_limits.max_image_width = Some(width);
    decode_limits.max_image_height = Some(height);
    reader.limits(decode_limits);
    let img = reader.decode().map_err(ImageError::from_image)?;
    Ok(img.into_rgb8())
}

/// Whether a JPEG ends its last scan: an end-of-image marker (FF D9) after the last
/// start-of-scan (FF DA). Neither can appear inside entropy-coded data (an FF there is followed
/// by 00 or a restart marker), and an embedded thumbnail's markers come before the main image's
/// scans, so a file cut anywhere after its first scan starts fails this.
fn jpeg_is_complete(bytes: &[u8]) -> bool {
    let last_scan = bytes.windows(2).rposition(|w| w == [0xFF, 0xDA]);
    let last_end = bytes.windows(2).rposition(|w| w == [0xFF, 0xD9]);
    matches!((last_scan, last_end), (Some(scan), Some(end)) if end > scan)
}

// ---------------------------------------------------------------------------------------------
// Region of interest

/// A region of interest of an image, in pixels: top-left corner (x, y), size w x h.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Roi {
    /// Left column.
    pub x: u32,
    /// Top row.
    pub y: u32,
    /// Width in pixels.
    pub w: u32,
    /// Height in pixels.
    pub h: u32,
}

/// Why a region of interest was refused.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum RoiError {
    /// Not of the form `x,y,w,h` with four non-negative integers.
    #[error("region of interest {input:?} is not four non-negative integers \"x,y,w,h\"")]
    Syntax {
        /// The text given.
        input: String,
    },
    /// Width or height is 0.
    #[error("region of interest {roi} has zero width or height")]
    ZeroSize {
        /// The region given.
        roi: Roi,
    },
    /// The region does not lie wholly inside the image.
    #[error("region of interest {roi} (x,y,w,h) does not fit inside the {width}x{height} image")]
    OutsideImage {
        /// The region given.
        roi: Roi,
        /// Image width, pixels.
        width: u32,
        /// Image height, pixels.
        height: u32,
    },
}

impl Roi {
    /// The whole `width x height` image.
    pub const fn full(width: u32, height: u32) -> Self {
        Self { x: 0, y: 0, w: width, h: height }
    }

    /// The default region: the centred square of side `min(width, height)`.
    pub const fn centered_square(width: u32, height: u32) -> Self {
        let side = if width < height { width } else { height };
        Self { x: (width - side) / 2, y: (height - side) / 2, w: side, h: side }
    }

    /// The region `scale` times this one's size around its centre, keeping its aspect ratio
    /// (the network input is square: a region squashed on one side squashes the objects). Where
    /// the scaled region is larger than the `width x height` image on a side, it shrinks, both
    /// sides by the same factor, to the largest that fits; it is then moved (not cut) to lie
    /// inside the image. At least 1 pixel a side.
    pub fn scaled(&self, scale: f32, width: u32, height: u32) -> Self {
        let centre_x = self.x as f32 + self.w as f32 / 2.0;
        let centre_y = self.y as f32 + self.h as f32 / 2.0;
        let (w, h) = (self.w as f32 * scale, self.h as f32 * scale);
        Self::around(centre_x, centre_y, w, h, width, height)
    }

    /// The region of (about) `w x h` pixels centred on `(centre_x, centre_y)` (continuous
    /// coordinates: the image spans `0..width`), kept inside a `width x height` image: shrunk
    /// keeping its aspect ratio where it is larger than the image, then moved inside. Used by
    /// [`Roi::scaled`] and the region chosen from depth (`grasp::depth_roi`).
    pub fn around(centre_x: f32, centre_y: f32, w: f32, h: f32, width: u32, height: u32) -> Self {
        let (width, height) = (width.max(1), height.max(1));
        let (w, h) = (w.max(1.0), h.max(1.0));
        let fit = (width as f32 / w).min(height as f32 / h).min(1.0);
        let side = |len: f32, limit: u32| ((len * fit).round() as u32).clamp(1, limit);
        let (w, h) = (side(w, width), side(h, height));
        let place = |centre: f32, len: u32, limit: u32| {
            let start = (centre - len as f32 / 2.0).floor().max(0.0) as u32;
            start.min(limit - len)
        };
        Self { x: place(centre_x, w, width), y: place(centre_y, h, height), w, h }
    }

    /// Checks that the region is non-empty and lies inside a `width x height` image.
    pub fn check(&self, width: u32, height: u32) -> Result<(), RoiError> {
        if self.w == 0 || self.h == 0 {
            return Err(RoiError::ZeroSize { roi: *self });
        }
        let fits = |start: u32, len: u32, limit: u32| start as u64 + len as u64 <= limit as u64;
        if !fits(self.x, self.w, width) || !fits(self.y, self.h, height) {
            return Err(RoiError::OutsideImage { roi: *self, width, height });
        }
        Ok(())
    }
}

impl fmt::Display for Roi {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{},{},{},{}", self.x, self.y, self.w, self.h)
    }
}

impl FromStr for Roi {
    type Err = RoiError;

    /// Parses `"x,y,w,h"`: each a decimal integer of 1 to 9 digits without a sign or leading
    /// zeros (spaces around the numbers allowed; the OpenAPI pattern says the same). Checks the
    /// size is non-zero; use [`Roi::check`] against the image.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let syntax = || RoiError::Syntax { input: s.chars().take(64).collect() };
        let number = |p: &str| {
            let digits = p.trim_matches(' ');
            let plain = (1..=9).contains(&digits.len())
                && digits.bytes().all(|b| b.is_ascii_digit())
                && (digits == "0" || !digits.starts_with('0'));
            if plain {
                digits.parse::<u32>().ok()
            } else {
                None
            }
        };
        let parts: Vec<u32> = s.split(',').map(number).collect::<Option<_>>().ok_or_else(syntax)?;
        let [x, y, w, h] = parts[..] else { return Err(syntax()) };
        let roi = Roi { x, y, w, h };
        if w == 0 || h == 0 {
            return Err(RoiError::ZeroSize { roi });
        }
        Ok(roi)
    }
}

// ---------------------------------------------------------------------------------------------
// Transform

/// An axis-aligned affine map between two pixel frames: `out = offset + scale * in`, per axis.
/// [`preprocess`] returns the one from network-input pixels to the original image's pixels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    /// Scale along x (output pixels per input pixel).
    pub scale_x: f32,
    /// Scale along y.
    pub scale_y: f32,
    /// Output x of input x = 0.
    pub offset_x: f32,
    /// Output y of input y = 0.
    pub offset_y: f32,
}

impl Transform {
    /// The identity map.
    pub const IDENTITY: Transform =
        Transform { scale_x: 1.0, scale_y: 1.0, offset_x: 0.0, offset_y: 0.0 };

    /// The map from the pixels of a `width x height` resample of `roi` (bilinear,
    /// `align_corners = False` semantics: pixel centres map as `src = (dst + 0.5) * in/out - 0.5`)
    /// to the pixels of the image `roi` was taken from.
    pub fn from_roi(roi: &Roi, width: u32, height: u32) -> Self {
        let scale_x = roi.w as f32 / width as f32;
        let scale_y = roi.h as f32 / height as f32;
        Transform {
            scale_x,
            scale_y,
            offset_x: roi.x as f32 + 0.5 * scale_x - 0.5,
            offset_y: roi.y as f32 + 0.5 * scale_y - 0.5,
        }
    }

    /// The inverse map (scales must be non-zero).
    pub fn inverse(&self) -> Transform {
        Transform {
            scale_x: 1.0 / self.scale_x,
            scale_y: 1.0 / self.scale_y,
            offset_x: -self.offset_x / self.scale_x,
            offset_y: -self.offset_y / self.scale_y,
        }
    }

    /// Maps a point.
    pub fn apply(&self, p: Point) -> Point {
        Point::new(self.offset_x + self.scale_x * p.x, self.offset_y + self.scale_y * p.y)
    }

    /// Maps a vector (no offset).
    fn apply_vector(&self, v: Point) -> Point {
        Point::new(self.scale_x * v.x, self.scale_y * v.y)
    }

    /// Maps a grasp: the centre by [`Transform::apply`]; theta and the opening follow the mapped
    /// direction u, so the apex and the base midpoint map exactly; the base is scaled by the
    /// length of the mapped n. With equal scales (the default square ROI) the whole triangle maps
    /// exactly. Confidence is kept.
    pub fn map_grasp(&self, g: &Grasp) -> Grasp {
        let c = self.apply(g.center());
        let u = self.apply_vector(direction(g.theta));
        let n = self.apply_vector(normal(g.theta));
        let u_len = u.x.hypot(u.y);
        Grasp::new(
            c.x,
            c.y,
            (-u.y).atan2(u.x),
            g.width * u_len,
            g.base * n.x.hypot(n.y),
            g.confidence,
        )
    }
}

impl Grasp {
    /// This grasp mapped by `t` (see [`Transform::map_grasp`]), e.g. from network-input pixels to
    /// the client's image with the transform [`preprocess`] returned.
    pub fn mapped(&self, t: &Transform) -> Grasp {
        t.map_grasp(self)
    }
}

// ---------------------------------------------------------------------------------------------
// Network input

/// How an image becomes the network input (the model config's `input_size`, `mean`, `std`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PreprocessConfig {
    /// Side S of the square network input.
    pub input_size: u32,
    /// Per-channel (RGB) mean subtracted after scaling to `[0, 1]`.
    pub mean: [f32; 3],
    /// Per-channel (RGB) standard deviation divided by.
    pub std: [f32; 3],
}

impl Default for PreprocessConfig {
    /// The model defaults of docs/model.md: 224, ImageNet mean and std.
    fn default() -> Self {
        Self { input_size: 224, mean: [0.485, 0.456, 0.406], std: [0.229, 0.224, 0.225] }
    }
}

/// Why [`preprocess`] refused its input.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum PreprocessError {
    /// The region of interest is invalid for this image.
    #[error(transparent)]
    Roi(#[from] RoiError),
    /// `input_size` is 0.
    #[error("the network input size must be at least 1 pixel")]
    InputSize,
    /// A standard deviation is zero or not finite.
    #[error("normalisation std must be finite and non-zero, got {0:?}")]
    Std([f32; 3]),
}

/// One output sample of a 1-D linear resample: `(1 - frac) * in[i0] + frac * in[i1]`.
#[derive(Clone, Copy, Debug)]
struct Tap {
    i0: usize,
    i1: usize,
    frac: f32,
}

/// Taps of a linear resample from `in_len` to `out_len` samples with PyTorch's
/// `align_corners=False` rule (computed in f32 as PyTorch does): `src = (dst + 0.5) * in/out -
/// 0.5`, clamped at 0; the upper neighbour clamped to the last sample.
fn linear_taps(in_len: u32, out_len: u32) -> Vec<Tap> {
    let scale = in_len as f32 / out_len as f32;
    let last = in_len as usize - 1;
    (0..out_len)
        .map(|o| {
            let src = (scale * (o as f32 + 0.5) - 0.5).max(0.0);
            let i0 = (src as usize).min(last);
            Tap { i0, i1: (i0 + 1).min(last), frac: src - i0 as f32 }
        })
        .collect()
}

/// Crops `roi` (default: [`Roi::centered_square`]) from `img`, resizes it bilinearly to S x S
/// (S = `cfg.input_size`, PyTorch `F.interpolate(mode="bilinear", align_corners=False)`
/// semantics, edges clamped inside the ROI), scales to `[0, 1]` and normalises per channel.
///
/// Returns the `[1, 3, S, S]` tensor and the [`Transform`] from its pixels to `img`'s.
pub fn preprocess(
    img: &RgbImage,
    roi: Option<Roi>,
    cfg: &PreprocessConfig,
) -> Result<(Tensor, Transform), PreprocessError> {
    let roi = roi.unwrap_or_else(|| Roi::centered_square(img.width(), img.height()));
    roi.check(img.width(), img.height())?;
    if cfg.input_size == 0 {
        return Err(PreprocessError::InputSize);
    }
    if cfg.std.iter().any(|s| *s == 0.0 || !s.is_finite()) {
        return Err(PreprocessError::Std(cfg.std));
    }
    let s = cfg.input_size;
    let (xs, ys) = (linear_taps(roi.w, s), linear_taps(roi.h, s));
    let shape = Shape::new(1, 3, s as usize, s as usize);
    let mut out = Tensor::zeros(shape);
    let data = out.data_mut();
    let pixel = |x: usize, y: usize| img.get_pixel(roi.x + x as u32, roi.y + y as u32).0;
    for (oy, ty) in ys.iter().enumerate() {
        for (ox, tx) in xs.iter().enumerate() {
            let (p00, p01) = (pixel(tx.i0, ty.i0), pixel(tx.i1, ty.i0));
            let (p10, p11) = (pixel(tx.i0, ty.i1), pixel(tx.i1, ty.i1));
            for c in 0..3 {
                let top = (1.0 - tx.frac) * p00[c] as f32 + tx.frac * p01[c] as f32;
                let bottom = (1.0 - tx.frac) * p10[c] as f32 + tx.frac * p11[c] as f32;
                let v = (1.0 - ty.frac) * top + ty.frac * bottom;
                data[shape.index(0, c, oy, ox)] = (v / 255.0 - cfg.mean[c]) / cfg.std[c];
            }
        }
    }
    Ok((out, Transform::from_roi(&roi, s, s)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::codecs::jpeg::JpegEncoder;
    use image::codecs::png::PngEncoder;
    use image::{ExtendedColorType, GrayImage, ImageEncoder, Rgb, RgbaImage};
    use std::f32::consts::PI;

    fn close(a: f32, b: f32, tol: f32) -> bool {
        (a - b).abs() <= tol
    }

    /// A test image whose pixel (x, y) has channels (x, y, x + y) (mod 256).
    fn ramp(w: u32, h: u32) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| Rgb([x as u8, y as u8, (x + y) as u8]))
    }

    fn png_bytes(img: &RgbImage) -> Vec<u8> {
        let mut out = Vec::new();
        PngEncoder::new(&mut out)
            .write_image(img.as_raw(), img.width(), img.height(), ExtendedColorType::Rgb8)
            .unwrap();
        out
    }

    fn jpeg_bytes(img: &RgbImage) -> Vec<u8> {
        let mut out = Vec::new();
        JpegEncoder::new_with_quality(&mut out, 95)
            .write_image(img.as_raw(), img.width(), img.height(), ExtendedColorType::Rgb8)
            .unwrap();
        out
    }

    fn crc32(bytes: &[u8]) -> u32 {
        let mut crc = 0xFFFF_FFFFu32;
        for &b in bytes {
            crc ^= b as u32;
            for _ in 0..8 {
                crc = if crc & 1 != 0 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
            }
        }
        !crc
    }

    /// A valid small PNG whose IHDR is rewritten to claim `width x height` (CRC fixed up).
    fn png_claiming(width: u32, height: u32) -> Vec<u8> {
        let mut b = png_bytes(&ramp(2, 2));
        assert_eq!(&b[12..16], b"IHDR");
        b[16..20].copy_from_slice(&width.to_be_bytes());
        b[20..24].copy_from_slice(&height.to_be_bytes());
        let crc = crc32(&b[12..29]);
        b[29..33].copy_from_slice(&crc.to_be_bytes());
        b
    }

    /// xorshift64*, for reproducible random bytes.
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
        }
    }

    // --- decode_image ---

    #[test]
    fn decodes_png_exactly_and_jpeg_approximately() {
        let img = ramp(17, 9);
        assert_eq!(decode_image(&png_bytes(&img), &ImageLimits::default()).unwrap(), img);
        let flat = RgbImage::from_pixel(16, 8, Rgb([200, 100, 50]));
        let back = decode_image(&jpeg_bytes(&flat), &ImageLimits::default()).unwrap();
        assert_eq!(back.dimensions(), (16, 8));
        let p = back.get_pixel(5, 5).0;
        assert!(
            p.iter().zip([200u8, 100, 50]).all(|(a, b)| (*a as i32 - b as i32).abs() <= 3),
            "{p:?}"
        );
    }

    #[test]
    fn converts_grey_and_rgba_to_rgb() {
        let grey = GrayImage::from_pixel(3, 2, image::Luma([77]));
        let mut bytes = Vec::new();
        PngEncoder::new(&mut bytes)
            .write_image(grey.as_raw(), 3, 2, ExtendedColorType::L8)
            .unwrap();
        assert_eq!(
            decode_image(&bytes, &ImageLimits::default()).unwrap().get_pixel(2, 1).0,
            [77, 77, 77]
        );
        let rgba = RgbaImage::from_pixel(2, 2, image::Rgba([1, 2, 3, 0]));
        let mut bytes = Vec::new();
        PngEncoder::new(&mut bytes)
            .write_image(rgba.as_raw(), 2, 2, ExtendedColorType::Rgba8)
            .unwrap();
        assert_eq!(
            decode_image(&bytes, &ImageLimits::default()).unwrap().get_pixel(0, 0).0,
            [1, 2, 3]
        );
    }

    #[test]
    fn empty_and_unknown_bytes_are_refused() {
        assert_eq!(decode_image(&[], &ImageLimits::default()), Err(ImageError::Empty));
        assert_eq!(
            decode_image(b"hello, this is not an image", &ImageLimits::default()),
            Err(ImageError::UnsupportedFormat { detected: None })
        );
        let gif = decode_image(b"GIF89a\x01\x00\x01\x00\x00\x00\x00;", &ImageLimits::default())
            .unwrap_err();
        assert_eq!(gif, ImageError::UnsupportedFormat { detected: Some("GIF".into()) });
        assert_eq!(gif.to_string(), "unsupported image format (GIF); send PNG or JPEG");
    }

    #[test]
    fn png_bomb_refused_from_header() {
        let bomb = png_claiming(100_000, 100_000);
        let err = decode_image(&bomb, &ImageLimits::default()).unwrap_err();
        assert_eq!(
            err,
            ImageError::TooManyPixels { width: 100_000, height: 100_000, max_pixels: 25_000_000 }
        );
        assert_eq!(
            err.to_string(),
            "the image is 100000x100000 = 10000000000 pixels, more than the limit of 25000000"
        );
        // Only signature + IHDR, nothing after: refused too (cannot be read past the header).
        assert!(decode_image(&bomb[..33], &ImageLimits::default()).is_err());
        // The limit is the caller's.
        let small = png_bytes(&ramp(4, 4));
        assert_eq!(
            decode_image(&small, &ImageLimits { max_pixels: 15 }),
            Err(ImageError::TooManyPixels { width: 4, height: 4, max_pixels: 15 })
        );
        assert!(decode_image(&small, &ImageLimits { max_pixels: 16 }).is_ok());
        // Extreme sides (PNG allows up to 2^31 - 1) are refused too. A very wide one trips the
        // header's memory budget (png sizes a row buffer) before its dimensions are reported.
        assert_eq!(
            decode_image(&png_claiming(1, i32::MAX as u32), &ImageLimits::default()),
            Err(ImageError::TooManyPixels {
                width: 1,
                height: i32::MAX as u32,
                max_pixels: 25_000_000
            })
        );
        let wide =
            decode_image(&png_claiming(i32::MAX as u32, 1), &ImageLimits::default()).unwrap_err();
        assert!(
            matches!(wide, ImageError::TooManyPixels { .. } | ImageError::TooLarge { .. }),
            "{wide:?}"
        );
    }

    #[test]
    fn png_metadata_bomb_is_bounded() {
        // A 2x2 PNG carrying an 80 MiB ICC profile (compressed: ~80 KiB). Reading the header
        // decompresses it only up to the header budget (64 MiB); png then drops the profile and
        // the pixels decode.
        let img = ramp(2, 2);
        let mut bytes = Vec::new();
        let mut enc = PngEncoder::new(&mut bytes);
        enc.set_icc_profile(vec![0u8; 80 << 20]).unwrap();
        enc.write_image(img.as_raw(), 2, 2, ExtendedColorType::Rgb8).unwrap();
        assert!(bytes.len() < 1 << 20, "{}", bytes.len());
        assert_eq!(decode_image(&bytes, &ImageLimits::default()), Ok(img));
    }

    #[test]
    fn jpeg_bomb_refused_from_header() {
        let mut b = jpeg_bytes(&ramp(8, 8));
        let sof = b.windows(2).position(|w| w == [0xFF, 0xC0]).expect("baseline SOF0");
        // FFC0, length (2), precision (1), height (2), width (2).
        b[sof + 5..sof + 7].copy_from_slice(&60_000u16.to_be_bytes());
        b[sof + 7..sof + 9].copy_from_slice(&60_000u16.to_be_bytes());
        assert_eq!(
            decode_image(&b, &ImageLimits::default()),
            Err(ImageError::TooManyPixels {
                width: 60_000,
                height: 60_000,
                max_pixels: 25_000_000
            })
        );
    }

    #[test]
    fn truncated_images_error_without_panic() {
        let png = png_bytes(&ramp(20, 20));
        // Every cut before the end of the pixel data fails; a cut inside the IEND trailer leaves
        // a complete image, which may decode.
        let iend = png.windows(4).rposition(|w| w == b"IEND").unwrap() - 4;
        for len in 1..png.len() {
            let res = decode_image(&png[..len], &ImageLimits::default());
            if len < iend {
                assert!(res.is_err(), "png prefix {len} of {} decoded", png.len());
            } else if let Ok(img) = res {
                assert_eq!(img, ramp(20, 20));
            }
        }
        assert!(matches!(
            decode_image(&png[..png.len() / 2], &ImageLimits::default()),
            Err(ImageError::Corrupt { .. })
        ));
        // A JPEG cut anywhere is refused as corrupt (the decoder alone would fill the tail with
        // grey and succeed); the whole file decodes.
        let jpeg = jpeg_bytes(&ramp(20, 20));
        for len in 1..jpeg.len() {
            let res = decode_image(&jpeg[..len], &ImageLimits::default());
            assert!(res.is_err(), "jpeg prefix {len} of {} decoded", jpeg.len());
        }
        assert!(matches!(
            decode_image(&jpeg[..jpeg.len() * 2 / 3], &ImageLimits::default()),
            Err(ImageError::Corrupt { .. })
        ));
        assert!(decode_image(&jpeg, &ImageLimits::default()).is_ok());
    }

    #[test]
    fn random_and_mutated_bytes_never_panic() {
        let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
        for len in [1usize, 2, 7, 8, 16, 100, 1000] {
            for _ in 0..20 {
                let bytes: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
                assert!(decode_image(&bytes, &ImageLimits::default()).is_err());
            }
        }
        for valid in [png_bytes(&ramp(12, 10)), jpeg_bytes(&ramp(12, 10))] {
            for _ in 0..300 {
                let mut b = valid.clone();
                for _ in 0..1 + rng.next() % 4 {
                    let i = (rng.next() % b.len() as u64) as usize;
                    b[i] = rng.next() as u8;
                }
                if let Ok(img) = decode_image(&b, &ImageLimits::default()) {
                    assert!(img.width() as u64 * img.height() as u64 <= 25_000_000);
                }
            }
        }
    }

    // --- Roi ---

    #[test]
    fn roi_parse() {
        assert_eq!("10,20,30,40".parse::<Roi>(), Ok(Roi { x: 10, y: 20, w: 30, h: 40 }));
        assert_eq!(" 1 , 2,3 ,4 ".parse::<Roi>(), Ok(Roi { x: 1, y: 2, w: 3, h: 4 }));
        for bad in [
            "",
            "1,2,3",
            "1,2,3,4,5",
            "a,b,c,d",
            "-1,0,5,5",
            "1.5,0,5,5",
            "1;2;3;4",
            "99999999999,0,1,1",
            "+1,0,5,5",
            "01,0,5,5",
            "1,0,5,\t5",
        ] {
            assert!(matches!(bad.parse::<Roi>(), Err(RoiError::Syntax { .. })), "{bad:?}");
        }
        assert_eq!(
            "0,0,0,5".parse::<Roi>(),
            Err(RoiError::ZeroSize { roi: Roi { x: 0, y: 0, w: 0, h: 5 } })
        );
        assert_eq!(
            "1,2,3".parse::<Roi>().unwrap_err().to_string(),
            "region of interest \"1,2,3\" is not four non-negative integers \"x,y,w,h\""
        );
        let long = "9".repeat(1000);
        let msg = long.parse::<Roi>().unwrap_err().to_string();
        assert!(msg.len() < 150, "input echoed in full: {}", msg.len());
        let r = Roi { x: 3, y: 4, w: 5, h: 6 };
        assert_eq!(r.to_string().parse::<Roi>(), Ok(r));
    }

    #[test]
    fn roi_defaults_and_checks() {
        assert_eq!(Roi::centered_square(640, 480), Roi { x: 80, y: 0, w: 480, h: 480 });
        assert_eq!(Roi::centered_square(300, 501), Roi { x: 0, y: 100, w: 300, h: 300 });
        assert!(Roi::full(640, 480).check(640, 480).is_ok());
        let r = Roi { x: 600, y: 0, w: 41, h: 10 };
        let err = r.check(640, 480).unwrap_err();
        assert_eq!(err, RoiError::OutsideImage { roi: r, width: 640, height: 480 });
        assert_eq!(
            err.to_string(),
            "region of interest 600,0,41,10 (x,y,w,h) does not fit inside the 640x480 image"
        );
        assert!(Roi { x: 600, y: 0, w: 40, h: 480 }.check(640, 480).is_ok());
        assert!(Roi { x: u32::MAX, y: 0, w: 10, h: 10 }.check(640, 480).is_err(), "no overflow");
        assert!(matches!(
            Roi { x: 0, y: 0, w: 5, h: 0 }.check(640, 480),
            Err(RoiError::ZeroSize { .. })
        ));
    }

    #[test]
    fn scaled_roi_keeps_its_aspect_and_stays_inside() {
        let mut rng = Rng(0x5EED_0F5C_A1ED);
        let (mut shrunk, mut moved) = (0, 0);
        for (width, height) in [(640u32, 480u32), (480, 640), (300, 300), (1920, 1080), (7, 5)] {
            for _ in 0..200 {
                let w = 1 + (rng.next() % width as u64) as u32;
                let h = 1 + (rng.next() % height as u64) as u32;
                let x = (rng.next() % (width - w + 1) as u64) as u32;
                let y = (rng.next() % (height - h + 1) as u64) as u32;
                let roi = Roi { x, y, w, h };
                for scale in [0.25f32, 0.5, 0.67, 0.9, 1.0, 1.1, 1.5, 2.0, 4.0] {
                    let s = roi.scaled(scale, width, height);
                    assert!(
                        s.check(width, height).is_ok(),
                        "{roi} x{scale} -> {s} in {width}x{height}"
                    );
                    // The aspect ratio is kept to the rounding of one pixel on a side.
                    let aspect = (s.w as f32 * roi.h as f32 - s.h as f32 * roi.w as f32).abs();
                    let slack = (roi.w.max(roi.h)) as f32;
                    assert!(aspect <= slack, "{roi} x{scale} -> {s}: aspect changed");
                    let want_w = roi.w as f32 * scale;
                    let want_h = roi.h as f32 * scale;
                    if want_w <= width as f32 && want_h <= height as f32 {
                        // It fits: the size asked for (rounded; at least 1 pixel).
                        assert!(
                            (s.w as f32 - want_w.max(1.0)).abs() <= 1.0,
                            "{roi} x{scale} -> {s}"
                        );
                        assert!(
                            (s.h as f32 - want_h.max(1.0)).abs() <= 1.0,
                            "{roi} x{scale} -> {s}"
                        );
                    } else {
                        // Too large: one side spans the image.
                        assert!(s.w == width || s.h == height, "{roi} x{scale} -> {s}");
                        shrunk += 1;
                    }
                    // The centre stays put unless the region had to move to stay inside.
                    let dx = (2 * s.x + s.w) as i64 - (2 * roi.x + roi.w) as i64;
                    let dy = (2 * s.y + s.h) as i64 - (2 * roi.y + roi.h) as i64;
                    let at_edge =
                        |start: u32, len: u32, limit: u32| start == 0 || start + len == limit;
                    if dx.abs() > 2 || dy.abs() > 2 {
                        assert!(
                            at_edge(s.x, s.w, width) || at_edge(s.y, s.h, height),
                            "{roi} x{scale} -> {s}: moved but not against an edge"
                        );
                        moved += 1;
                    }
                }
            }
        }
        assert!(shrunk > 100 && moved > 100, "the edges were exercised: {shrunk} {moved}");
    }

    #[test]
    fn scaled_roi_examples() {
        // Near the right edge of a 640x480 frame, x1.5: the same square, moved left.
        let edge = Roi { x: 560, y: 200, w: 80, h: 80 };
        assert_eq!(edge.scaled(1.5, 640, 480), Roi { x: 520, y: 180, w: 120, h: 120 });
        // A square larger than the frame's height: the 480 square, not a 480-high rectangle.
        let square = Roi { x: 160, y: 80, w: 321, h: 321 };
        assert_eq!(square.scaled(1.6, 640, 480), Roi { x: 80, y: 0, w: 480, h: 480 });
        // A wide region too wide for the frame: shrunk on both sides by the same factor.
        let wide = Roi { x: 0, y: 100, w: 600, h: 200 };
        assert_eq!(wide.scaled(2.0, 640, 480), Roi { x: 0, y: 93, w: 640, h: 213 });
        assert_eq!(square.scaled(1.0, 640, 480), square);
        assert_eq!(Roi::around(0.0, 0.0, 0.0, 0.0, 10, 10), Roi { x: 0, y: 0, w: 1, h: 1 });
    }

    // --- resize and normalisation ---

    /// Resamples one row through `preprocess` (height 1) and returns the red channel in [0, 255].
    fn resample_row(values: &[u8], out: u32) -> Vec<f32> {
        let img = RgbImage::from_fn(values.len() as u32, 1, |x, _| Rgb([values[x as usize], 0, 0]));
        let cfg = PreprocessConfig { input_size: out, mean: [0.0; 3], std: [1.0; 3] };
        let (t, _) = preprocess(&img, Some(Roi::full(values.len() as u32, 1)), &cfg).unwrap();
        // Every row is the same (height 1 input), take row 0.
        t.plane(0, 0)[..out as usize].iter().map(|v| v * 255.0).collect()
    }

    fn assert_row(got: &[f32], want: &[f32]) {
        assert_eq!(got.len(), want.len());
        assert!(got.iter().zip(want).all(|(a, b)| close(*a, *b, 1e-3)), "{got:?} != {want:?}");
    }

    #[test]
    fn resize_matches_pytorch_align_corners_false() {
        // F.interpolate(tensor([[[0., 10.]]]), size=4, mode="linear", align_corners=False)
        assert_row(&resample_row(&[0, 10], 4), &[0.0, 2.5, 7.5, 10.0]);
        // ... [0, 10, 20] -> size 5: [0, 4, 10, 16, 20]
        assert_row(&resample_row(&[0, 10, 20], 5), &[0.0, 4.0, 10.0, 16.0, 20.0]);
        // Downsampling by 2 averages pairs (no antialias).
        assert_row(&resample_row(&[0, 10, 20, 40], 2), &[5.0, 30.0]);
        // Downsampling by 3: src = 1, 4 -> exact samples.
        assert_row(&resample_row(&[0, 10, 20, 30, 40, 50], 2), &[10.0, 40.0]);
        // Same size: copy.
        assert_row(&resample_row(&[3, 1, 4, 1, 5], 5), &[3.0, 1.0, 4.0, 1.0, 5.0]);
    }

    #[test]
    fn resize_is_separable_in_2d() {
        // 2x2 -> 4x4 bilinear: the value at (1, 2) is the product-weight mix of the corners.
        let img = RgbImage::from_fn(2, 2, |x, y| {
            Rgb([[[0u8, 100], [40, 200]][y as usize][x as usize], 0, 0])
        });
        let cfg = PreprocessConfig { input_size: 4, mean: [0.0; 3], std: [1.0; 3] };
        let (t, tf) = preprocess(&img, Some(Roi::full(2, 2)), &cfg).unwrap();
        // Row 1 weights (0.75, 0.25) on rows 0, 1; column 2 weights (0.25, 0.75) on columns 0, 1.
        let want = 0.75 * (0.25 * 0.0 + 0.75 * 100.0) + 0.25 * (0.25 * 40.0 + 0.75 * 200.0);
        assert!(close(t.at(0, 0, 1, 2) * 255.0, want, 1e-3), "{}", t.at(0, 0, 1, 2) * 255.0);
        assert!(close(t.at(0, 0, 3, 3) * 255.0, 200.0, 1e-3));
        assert_eq!(tf.scale_x, 0.5);
    }

    #[test]
    fn roi_crop_and_normalisation() {
        let img = ramp(50, 40);
        let roi = Roi { x: 7, y: 5, w: 20, h: 20 };
        let cfg = PreprocessConfig { input_size: 20, ..PreprocessConfig::default() };
        let (t, tf) = preprocess(&img, Some(roi), &cfg).unwrap();
        assert_eq!(t.shape(), Shape::new(1, 3, 20, 20));
        for (c, (m, s)) in cfg.mean.iter().zip(cfg.std).enumerate() {
            let raw = img.get_pixel(7 + 3, 5 + 11).0[c] as f32;
            assert!(close(t.at(0, c, 11, 3), (raw / 255.0 - m) / s, 1e-5));
        }
        assert_eq!(tf.apply(Point::new(3.0, 11.0)), Point::new(10.0, 16.0));
    }

    #[test]
    fn default_roi_is_centred_square() {
        let img = ramp(64, 48);
        let cfg = PreprocessConfig { input_size: 48, mean: [0.0; 3], std: [1.0; 3] };
        let (t, tf) = preprocess(&img, None, &cfg).unwrap();
        // Column 0 of the input is image column 8.
        assert!(close(t.at(0, 0, 0, 0) * 255.0, 8.0, 1e-3));
        assert_eq!(tf, Transform { scale_x: 1.0, scale_y: 1.0, offset_x: 8.0, offset_y: 0.0 });
    }

    #[test]
    fn preprocess_errors() {
        let img = ramp(10, 10);
        let cfg = PreprocessConfig::default();
        assert!(matches!(
            preprocess(&img, Some(Roi { x: 5, y: 5, w: 6, h: 5 }), &cfg),
            Err(PreprocessError::Roi(RoiError::OutsideImage { .. }))
        ));
        let zero = PreprocessConfig { input_size: 0, ..cfg.clone() };
        assert_eq!(preprocess(&img, None, &zero).unwrap_err(), PreprocessError::InputSize);
        let bad_std = PreprocessConfig { std: [1.0, 0.0, 1.0], ..cfg };
        assert!(matches!(preprocess(&img, None, &bad_std), Err(PreprocessError::Std(_))));
    }

    // --- Transform ---

    #[test]
    fn transform_from_roi_follows_pixel_centres() {
        // A 100-wide ROI at x = 20 resampled to 50: input pixel 0 samples src 0.5 of the ROI.
        let tf = Transform::from_roi(&Roi { x: 20, y: 10, w: 100, h: 100 }, 50, 50);
        assert_eq!(tf.apply(Point::new(0.0, 0.0)), Point::new(20.5, 10.5));
        assert_eq!(tf.apply(Point::new(49.0, 49.0)), Point::new(118.5, 108.5));
        // Consistent with the taps: input pixel o samples src = (o + 0.5) * 2 - 0.5 of the ROI.
        let taps = linear_taps(100, 50);
        assert!(close(
            taps[7].i0 as f32 + taps[7].frac + 20.0,
            tf.apply(Point::new(7.0, 0.0)).x,
            1e-5
        ));
        let back = tf.inverse().apply(tf.apply(Point::new(12.25, -3.5)));
        assert!(close(back.x, 12.25, 1e-4) && close(back.y, -3.5, 1e-4));
    }

    #[test]
    fn mapped_grasp_isotropic_maps_every_vertex() {
        let tf = Transform { scale_x: 2.0, scale_y: 2.0, offset_x: 10.0, offset_y: -4.0 };
        let g = Grasp::new(30.0, 40.0, 2.5, 20.0, 10.0, 0.8);
        let m = g.mapped(&tf);
        assert!(close(m.theta, 2.5, 1e-5));
        assert!(close(m.width, 40.0, 1e-4) && close(m.base, 20.0, 1e-4));
        assert_eq!(m.confidence, 0.8);
        for (a, b) in g.vertices().iter().zip(m.vertices()) {
            let p = tf.apply(*a);
            assert!(close(p.x, b.x, 1e-3) && close(p.y, b.y, 1e-3), "{p:?} vs {b:?}");
        }
    }

    #[test]
    fn mapped_grasp_anisotropic_keeps_apex_and_base_midpoint() {
        let tf = Transform { scale_x: 3.0, scale_y: 1.0, offset_x: 0.0, offset_y: 0.0 };
        let g = Grasp::new(10.0, 10.0, PI / 4.0, 8.0, 4.0, 1.0);
        let m = g.mapped(&tf);
        for (a, b) in [(g.apex(), m.apex()), (g.base_midpoint(), m.base_midpoint())] {
            let p = tf.apply(a);
            assert!(close(p.x, b.x, 1e-3) && close(p.y, b.y, 1e-3), "{p:?} vs {b:?}");
        }
        // Stretching x flattens the angle towards 0: tan theta' = tan(theta) / 3.
        assert!(close(m.theta, (1.0f32 / 3.0).atan(), 1e-5));
        assert!(close(m.width, 8.0 * (4.5f32 + 0.5).sqrt(), 1e-3));
        // A downward direction stays downward (theta in (pi, 2 pi)).
        let down = Grasp::new(0.0, 0.0, 1.5 * PI, 8.0, 4.0, 1.0).mapped(&tf);
        assert!(
            close(down.theta, 1.5 * PI, 1e-5)
                && close(down.width, 8.0, 1e-4)
                && close(down.base, 12.0, 1e-4)
        );
    }
}
