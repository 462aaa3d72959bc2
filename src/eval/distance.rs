//! Raw frames as a camera farther from (or nearer to) the table would see them
//! (`trigrasp eval --set raw --camera-distance K`): every frame of the data copy was taken from
//! one place, so the regions chosen from depth can only be tried at other heights by making
//! them. A pinhole camera `K` times as far away, same intrinsics, sees the scene shrunk by `K`
//! about its principal point and every depth `K` times larger (exact for a scene of one depth,
//! close for a table seen from about a metre). The image is resampled bilinearly (no
//! anti-aliasing: a shrink by 1.5 skips no more than every third pixel), the depth by the
//! nearest reading; pixels that fall outside the frame repeat its edge. Labels map with the
//! pixels.

use image::{Rgb, RgbImage};

use crate::grasp::spatial::{DepthImage, Intrinsics, SpatialError};
use crate::grasp::GraspRectangle;

/// Smallest and largest distance factor.
pub const DISTANCE_RANGE: (f32, f32) = (0.5, 3.0);

/// A camera `factor` times as far from the scene as the one that took the frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FartherCamera {
    /// Distance over the original distance (2: twice as far, the scene half the size).
    pub factor: f32,
    /// Principal point, pixels.
    pub cx: f32,
    /// Principal point, pixels.
    pub cy: f32,
}

impl FartherCamera {
    /// `factor` times as far, about the principal point of `intrinsics`; `None` outside
    /// [`DISTANCE_RANGE`].
    pub fn new(factor: f32, intrinsics: &Intrinsics) -> Option<Self> {
        let (lo, hi) = DISTANCE_RANGE;
        (factor.is_finite() && (lo..=hi).contains(&factor)).then_some(Self {
            factor,
            cx: intrinsics.cx,
            cy: intrinsics.cy,
        })
    }

    /// Where output pixel `(u, v)` comes from in the original frame.
    fn source(&self, u: f32, v: f32) -> (f32, f32) {
        (self.cx + (u - self.cx) * self.factor, self.cy + (v - self.cy) * self.factor)
    }

    /// The frame as this camera sees it (same size).
    pub fn image(&self, img: &RgbImage) -> RgbImage {
        let (w, h) = img.dimensions();
        let clamp = |v: f32, n: u32| v.clamp(0.0, (n - 1) as f32);
        RgbImage::from_fn(w, h, |u, v| {
            let (x, y) = self.source(u as f32, v as f32);
            let (x, y) = (clamp(x, w), clamp(y, h));
            let (x0, y0) = (x.floor() as u32, y.floor() as u32);
            let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
            let (fx, fy) = (x - x0 as f32, y - y0 as f32);
            let mut out = [0u8; 3];
            for (c, o) in out.iter_mut().enumerate() {
                let p = |x, y| f32::from(img.get_pixel(x, y).0[c]);
                let top = p(x0, y0) * (1.0 - fx) + p(x1, y0) * fx;
                let bottom = p(x0, y1) * (1.0 - fx) + p(x1, y1) * fx;
                *o = (top * (1.0 - fy) + bottom * fy).round().clamp(0.0, 255.0) as u8;
            }
            Rgb(out)
        })
    }

    /// The depth as this camera sees it: resampled like the image, every reading times the
    /// factor.
    pub fn depth(&self, depth: &DepthImage) -> Result<DepthImage, SpatialError> {
        let (w, h) = depth.size();
        let mut metres = Vec::with_capacity(w as usize * h as usize);
        for v in 0..h {
            for u in 0..w {
                let (x, y) = self.source(u as f32, v as f32);
                let x = x.round().clamp(0.0, (w - 1) as f32) as i64;
                let y = y.round().clamp(0.0, (h - 1) as f32) as i64;
                metres.push(depth.at(x, y).map_or(0.0, |z| z * self.factor));
            }
        }
        DepthImage::new(w, h, metres)
    }

    /// A label as this camera sees it.
    pub fn rectangle(&self, r: &GraspRectangle) -> GraspRectangle {
        let k = self.factor;
        GraspRectangle {
            x: self.cx + (r.x - self.cx) / k,
            y: self.cy + (r.y - self.cy) / k,
            theta: r.theta,
            opening: r.opening / k,
            jaw: r.jaw / k,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const K: Intrinsics = Intrinsics { fx: 525.0, fy: 525.0, cx: 319.5, cy: 239.5 };

    #[test]
    fn twice_as_far_halves_the_scene_about_the_principal_point() {
        let cam = FartherCamera::new(2.0, &K).unwrap();
        // A bright square 40 px wide centred on (419.5, 239.5) -> 20 px wide at (369.5, 239.5).
        let img = RgbImage::from_fn(640, 480, |u, v| {
            let inside = (400..440).contains(&u) && (220..260).contains(&v);
            Rgb(if inside { [255, 255, 255] } else { [0, 0, 0] })
        });
        let far = cam.image(&img);
        assert_eq!(far.get_pixel(370, 240).0, [255; 3]);
        assert_eq!(far.get_pixel(385, 240).0, [0; 3]);
        assert_eq!(far.get_pixel(355, 240).0, [0; 3]);
        let r = GraspRectangle { x: 419.5, y: 239.5, theta: 0.3, opening: 40.0, jaw: 10.0 };
        let m = cam.rectangle(&r);
        assert_eq!((m.x, m.y, m.theta, m.opening, m.jaw), (369.5, 239.5, 0.3, 20.0, 5.0));
        let depth = DepthImage::new(640, 480, vec![1.0; 640 * 480]).unwrap();
        assert_eq!(cam.depth(&depth).unwrap().at(10, 10), Some(2.0));
        assert!(
            FartherCamera::new(0.1, &K).is_none() && FartherCamera::new(f32::NAN, &K).is_none()
        );
    }
}
