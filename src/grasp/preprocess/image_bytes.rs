//! Image bytes: safe PNG/JPEG decoding of untrusted client bytes under a pixel limit
//! ([`decode_image`], [`ImageLimits`]), and why bytes are refused ([`ImageError`]).

use image::{ImageFormat, ImageReader, RgbImage};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::io::Cursor;
use thiserror::Error;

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
        if let Some(image) = crate::grasp::png_rows::decode_rgb8(bytes) {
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

#[cfg(test)]
mod tests {
    use super::super::test_util::{ramp, Rng};
    use super::*;
    use image::codecs::jpeg::JpegEncoder;
    use image::codecs::png::PngEncoder;
    use image::{ExtendedColorType, GrayImage, ImageEncoder, Rgb, RgbaImage};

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
}
