//! The depth image aligned with the colour image ([`DepthImage`]): decoded from a 16-bit PNG, a
//! TIFF or raw f32 metres, checked, and read at a pixel or over a disc.

use super::error::SpatialError;
use crate::grasp::triangle::Point;

/// A depth image aligned pixel for pixel with the colour image, in metres along the camera axis
/// (0 or non-finite: no reading).
#[derive(Clone, Debug, PartialEq)]
pub struct DepthImage {
    width: u32,
    height: u32,
    metres: Vec<f32>,
}

/// The first bytes of a PNG file.
const PNG_MAGIC: &[u8] = b"\x89PNG\r\n\x1a\n";

/// Whether `bytes` start like a TIFF file (little- or big-endian, classic or BigTIFF).
fn is_tiff(bytes: &[u8]) -> bool {
    [b"II*\0", b"MM\0*", b"II+\0", b"MM\0+"].iter().any(|m| bytes.starts_with(*m))
}

impl DepthImage {
    /// A depth file of either format, told by its first bytes: a 16-bit PNG ([`Self::from_png`])
    /// or a TIFF ([`Self::from_tiff`]); anything else is refused.
    pub fn from_file_bytes(bytes: &[u8], scale: f32) -> Result<Self, SpatialError> {
        if bytes.starts_with(PNG_MAGIC) {
            Self::from_png(bytes, scale)
        } else if is_tiff(bytes) {
            Self::from_tiff(bytes, scale)
        } else {
            Err(SpatialError::DepthFormat(
                "the bytes start like neither a PNG nor a TIFF file".into(),
            ))
        }
    }

    /// A single-channel TIFF: 32- or 64-bit float in metres (the Cornell `pcdXXXXd.tiff`
    /// convention), or 16-bit unsigned in units of `scale` metres, uncompressed, LZW or Deflate.
    pub fn from_tiff(bytes: &[u8], scale: f32) -> Result<Self, SpatialError> {
        use tiff::decoder::{Decoder, DecodingResult};
        use tiff::ColorType;
        let format = |e: tiff::TiffError| SpatialError::DepthFormat(e.to_string());
        let mut decoder = Decoder::new(std::io::Cursor::new(bytes)).map_err(format)?;
        let (width, height) = decoder.dimensions().map_err(format)?;
        let colour = decoder.colortype().map_err(format)?;
        if !matches!(colour, ColorType::Gray(16 | 32 | 64)) {
            return Err(SpatialError::DepthBitDepth(format!("TIFF colour type {colour:?}")));
        }
        let metres = match decoder.read_image().map_err(format)? {
            DecodingResult::F32(v) => v,
            DecodingResult::F64(v) => v.into_iter().map(|z| z as f32).collect(),
            DecodingResult::U16(v) => {
                if !(scale.is_finite() && scale > 0.0) {
                    return Err(SpatialError::DepthFormat(format!(
                        "depth scale {scale} is not positive"
                    )));
                }
                v.into_iter().map(|z| f32::from(z) * scale).collect()
            }
            _ => {
                return Err(SpatialError::DepthBitDepth(format!(
                    "TIFF {colour:?} samples that are neither float nor unsigned 16-bit"
                )))
            }
        };
        Self::new(width, height, metres)
    }

    /// A 16-bit single-channel PNG, `scale` metres per unit (0.001: millimetres).
    pub fn from_png(bytes: &[u8], scale: f32) -> Result<Self, SpatialError> {
        if !(scale.is_finite() && scale > 0.0) {
            return Err(SpatialError::DepthFormat(format!("depth scale {scale} is not positive")));
        }
        let image = image::load_from_memory_with_format(bytes, image::ImageFormat::Png)
            .map_err(|e| SpatialError::DepthFormat(e.to_string()))?;
        let image::DynamicImage::ImageLuma16(luma) = image else {
            return Err(SpatialError::DepthBitDepth(format!("colour type {:?}", image.color())));
        };
        let (width, height) = luma.dimensions();
        let metres = luma.into_raw().into_iter().map(|v| f32::from(v) * scale).collect();
        Self::new(width, height, metres)
    }

    /// Little-endian f32 metres, row by row.
    pub fn from_f32_le(bytes: &[u8], width: u32, height: u32) -> Result<Self, SpatialError> {
        let expected = width as usize * height as usize * 4;
        if bytes.len() != expected || expected == 0 {
            return Err(SpatialError::DepthLength { width, height, expected, actual: bytes.len() });
        }
        let metres =
            bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        Self::new(width, height, metres)
    }

    /// Depth values in metres, row by row; at least one must be a valid reading.
    pub fn new(width: u32, height: u32, metres: Vec<f32>) -> Result<Self, SpatialError> {
        if metres.len() != width as usize * height as usize || metres.is_empty() {
            return Err(SpatialError::DepthLength {
                width,
                height,
                expected: width as usize * height as usize * 4,
                actual: metres.len() * 4,
            });
        }
        if !metres.iter().any(|&z| valid(z)) {
            return Err(SpatialError::DepthEmpty);
        }
        Ok(Self { width, height, metres })
    }

    /// Width and height.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Checks that the depth is aligned with a colour image of `width x height`.
    pub fn check_aligned(&self, width: u32, height: u32) -> Result<(), SpatialError> {
        if (self.width, self.height) != (width, height) {
            return Err(SpatialError::DepthSize {
                depth_w: self.width,
                depth_h: self.height,
                image_w: width,
                image_h: height,
            });
        }
        Ok(())
    }

    /// The reading at pixel `(x, y)`, if there is a valid one.
    pub fn at(&self, x: i64, y: i64) -> Option<f32> {
        if x < 0 || y < 0 || x >= i64::from(self.width) || y >= i64::from(self.height) {
            return None;
        }
        let z = self.metres[y as usize * self.width as usize + x as usize];
        valid(z).then_some(z)
    }

    /// The valid readings of the disc of `radius` pixels around `p`, with their pixels, and the
    /// number of pixels looked at.
    pub(super) fn disc(
        &self,
        p: Point,
        radius: f32,
        max_points: usize,
    ) -> (Vec<(f32, f32, f32)>, usize) {
        let r = radius.max(0.5);
        let step =
            ((std::f32::consts::PI * r * r / max_points as f32).sqrt().floor() as i64).max(1);
        let (x0, y0, ri) = (p.x.round() as i64, p.y.round() as i64, r.ceil() as i64);
        let (mut points, mut looked) = (Vec::new(), 0);
        for dy in (-ri..=ri).step_by(step as usize) {
            for dx in (-ri..=ri).step_by(step as usize) {
                if ((dx * dx + dy * dy) as f32) > r * r {
                    continue;
                }
                looked += 1;
                if let Some(z) = self.at(x0 + dx, y0 + dy) {
                    points.push(((x0 + dx) as f32, (y0 + dy) as f32, z));
                }
            }
        }
        (points, looked)
    }
}

fn valid(z: f32) -> bool {
    z.is_finite() && z > 0.0
}
