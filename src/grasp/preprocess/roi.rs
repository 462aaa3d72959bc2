//! The region of interest of an image ([`Roi`]): parsed from `x,y,w,h`, checked against the
//! image, scaled around its centre and placed inside the image; and why one is refused
//! ([`RoiError`]).

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;
use thiserror::Error;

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

#[cfg(test)]
mod tests {
    use super::super::test_util::Rng;
    use super::*;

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
}
