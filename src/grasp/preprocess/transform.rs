//! The axis-aligned affine [`Transform`] between two pixel frames (network input -> the client's
//! image), and grasps mapped by it ([`Transform::map_grasp`], [`Grasp::mapped`]).

use super::roi::Roi;
use crate::grasp::triangle::{direction, normal, Grasp, Point};
use serde::{Deserialize, Serialize};

/// An axis-aligned affine map between two pixel frames: `out = offset + scale * in`, per axis.
/// [`preprocess`](super::preprocess) returns the one from network-input pixels to the original
/// image's pixels.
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
    /// the client's image with the transform [`preprocess`](super::preprocess) returned.
    pub fn mapped(&self, t: &Transform) -> Grasp {
        t.map_grasp(self)
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::close;
    use super::*;
    use std::f32::consts::PI;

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
