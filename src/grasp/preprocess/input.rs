//! The network input: crop the region of interest, resize it bilinearly to S x S (PyTorch's
//! `align_corners=False` taps), scale to `[0, 1]` and normalise per channel ([`preprocess()`],
//! [`PreprocessConfig`], [`PreprocessError`]).

use super::roi::{Roi, RoiError};
use super::transform::Transform;
use crate::tensor::{Shape, Tensor};
use image::RgbImage;
use serde::{Deserialize, Serialize};
use thiserror::Error;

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
    use super::super::test_util::{close, ramp};
    use super::*;
    use crate::grasp::triangle::Point;
    use image::Rgb;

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
}
