//! The region of interest chosen from depth (`roi=auto-depth`, `predict --roi auto-depth`,
//! `eval --roi-policy depth`): with an aligned depth image and the camera's intrinsics, the
//! region is sized so that the table lands in the network at the scale it was trained on,
//! wherever the camera hangs.
//!
//! The training crops show a 321-pixel window of Cornell's 640x480 frames ([`TRAINING_WINDOW_PX`]).
//! At Cornell's table depth ([`CORNELL_TABLE_DEPTH_M`], measured on the raw frames' depth with
//! [`fit_table_plane`]) and the Kinect v1's nominal focal length ([`CORNELL_FX`]) that window is
//! [`TRAINING_WINDOW_M`] metres across. A camera of focal length `fx` whose table lies `Z` metres
//! away shows the same metres in `TRAINING_WINDOW_M * fx / Z` pixels: that is the region's side
//! (and `.. * fy / Z` its height), centred where the caller's region (or the default centred
//! square) is centred, shrunk to fit the image and moved inside it ([`Roi::around`]).
//!
//! The table depth is that of a plane fitted to the depth readings of the caller's region: a
//! plane is linear in inverse depth (`1/z = a u + b v + c` under a pinhole camera). Starting from
//! the median depth of a grid of samples, it is fitted by least squares to the samples within 2.5
//! robust standard deviations (median absolute deviation) of the last fit, a few times, so the
//! objects standing on the table (and a wall behind it) drop out. Its depth at the region's centre is the table's.

use thiserror::Error;

use super::preprocess::Roi;
use super::spatial::{DepthImage, Intrinsics, SpatialError};

/// The side of the window of a raw Cornell frame the training crops show (the crops' 321x321
/// window resized to 224: the dataset's README).
pub const TRAINING_WINDOW_PX: f32 = 321.0;

/// The Kinect v1's nominal focal length at 640x480 (the Cornell README's nominal intrinsics:
/// fx = fy = 525, cx = 319.5, cy = 239.5).
pub const CORNELL_FX: f32 = 525.0;

/// The table depth at the centre of Cornell's default region (the centred 480x480 square of a
/// 640x480 frame) by [`fit_table_plane`] with the default [`DepthRoiConfig`]: the median over
/// the 65 raw frames' depth (`raw/pcdXXXXd.png`) of the data copy, 1.141 m (all of them between
/// 1.119 and 1.142 m; the copy's frames share one table geometry). `tests/depth_roi.rs` (`cornell_frames_give_the_training_window`) measures
/// it again and checks the regions come out at the window's 321 pixels.
pub const CORNELL_TABLE_DEPTH_M: f32 = 1.141;

/// The training window's width on the table, metres: `321 * 1.141 / 525` = 0.698 m.
pub const TRAINING_WINDOW_M: f32 = TRAINING_WINDOW_PX * CORNELL_TABLE_DEPTH_M / CORNELL_FX;

/// How the table plane is fitted and the region sized.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthRoiConfig {
    /// The region's width on the table, metres (default [`TRAINING_WINDOW_M`]).
    pub window_m: f32,
    /// Samples per side of the grid the plane is fitted on.
    pub grid: u32,
    /// Refits on the samples near the plane.
    pub refits: u32,
    /// Fewest valid samples a fit needs.
    pub min_samples: usize,
}

impl Default for DepthRoiConfig {
    /// The training window, a 48x48 grid, 6 refits, 32 samples.
    fn default() -> Self {
        Self { window_m: TRAINING_WINDOW_M, grid: 48, refits: 6, min_samples: 32 }
    }
}

/// Why no region could be chosen from the depth.
#[derive(Debug, Error, PartialEq)]
pub enum DepthRoiError {
    /// The depth, the camera or the region cannot be used (wrong size, bad intrinsics).
    #[error(transparent)]
    Camera(#[from] SpatialError),
    /// Too few valid readings in the region to fit the table.
    #[error("choosing the region from depth: only {valid} of the {looked} depth samples of the region {roi} are valid readings, {needed} are needed to find the table")]
    TooFewReadings {
        /// Valid samples.
        valid: usize,
        /// Samples looked at.
        looked: usize,
        /// Samples needed.
        needed: usize,
        /// The region searched.
        roi: Roi,
    },
    /// The readings do not make a plane in front of the camera at the region's centre.
    #[error(
        "choosing the region from depth: no table plane in the depth of the region {roi} ({why})"
    )]
    NoTable {
        /// The region searched.
        roi: Roi,
        /// What went wrong.
        why: String,
    },
}

/// A plane in the camera's view as inverse depth over pixels: `1/z = a u + b v + c`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TablePlane {
    /// Inverse metres per pixel along x.
    pub a: f64,
    /// Inverse metres per pixel along y.
    pub b: f64,
    /// Inverse metres at pixel (0, 0).
    pub c: f64,
    /// Share of the valid samples the last fit kept.
    pub inliers: f32,
}

impl TablePlane {
    /// The plane's depth at pixel `(u, v)`, metres; `None` where it is not in front of the
    /// camera.
    pub fn depth_at(&self, u: f32, v: f32) -> Option<f32> {
        let inverse = self.a * f64::from(u) + self.b * f64::from(v) + self.c;
        (inverse.is_finite() && inverse > 0.0).then(|| (1.0 / inverse) as f32)
    }
}

/// Least squares `q = a u + b v + c` over the kept samples; `None` when degenerate.
fn least_squares(samples: &[(f64, f64, f64)], keep: &[bool]) -> Option<[f64; 3]> {
    // Centred coordinates keep the normal equations well conditioned.
    let kept = || samples.iter().zip(keep).filter(|(_, k)| **k).map(|(s, _)| s);
    let n = kept().count() as f64;
    if n < 3.0 {
        return None;
    }
    let (mu, mv) = kept().fold((0.0, 0.0), |(a, b), s| (a + s.0 / n, b + s.1 / n));
    let (mut suu, mut suv, mut svv, mut suq, mut svq, mut sq) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for &(u, v, q) in kept() {
        let (du, dv) = (u - mu, v - mv);
        suu += du * du;
        suv += du * dv;
        svv += dv * dv;
        suq += du * q;
        svq += dv * q;
        sq += q;
    }
    let det = suu * svv - suv * suv;
    if !(det.is_finite() && det > 1e-9 * (suu * svv).max(1e-30)) {
        return None;
    }
    let a = (suq * svv - svq * suv) / det;
    let b = (svq * suu - suq * suv) / det;
    let c = sq / n - a * mu - b * mv;
    Some([a, b, c])
}

/// Fits the table plane to the depth readings of `region` (see the module doc).
pub fn fit_table_plane(
    depth: &DepthImage,
    region: &Roi,
    config: &DepthRoiConfig,
) -> Result<TablePlane, DepthRoiError> {
    let (width, height) = depth.size();
    region
        .check(width, height)
        .map_err(|e| DepthRoiError::NoTable { roi: *region, why: e.to_string() })?;
    let grid = config.grid.max(2);
    let (nx, ny) = (grid.min(region.w), grid.min(region.h));
    let mut samples = Vec::with_capacity((nx * ny) as usize);
    for j in 0..ny {
        for i in 0..nx {
            let u = region.x + ((2 * i + 1) * region.w) / (2 * nx);
            let v = region.y + ((2 * j + 1) * region.h) / (2 * ny);
            if let Some(z) = depth.at(i64::from(u), i64::from(v)) {
                samples.push((f64::from(u), f64::from(v), 1.0 / f64::from(z)));
            }
        }
    }
    let looked = (nx * ny) as usize;
    let needed = config.min_samples.max(3);
    if samples.len() < needed {
        return Err(DepthRoiError::TooFewReadings {
            valid: samples.len(),
            looked,
            needed,
            roi: *region,
        });
    }
    let degenerate =
        || DepthRoiError::NoTable { roi: *region, why: "the valid readings lie on a line".into() };
    // Start from the median depth (a plane facing the camera): a least-squares start would be
    // pulled towards the objects and the wall before they can be dropped.
    let mut inverse: Vec<f64> = samples.iter().map(|s| s.2).collect();
    inverse.sort_by(f64::total_cmp);
    let mut plane = [0.0, 0.0, inverse[inverse.len() / 2]];
    let mut keep = vec![true; samples.len()];
    for _ in 0..config.refits.max(1) {
        let residuals: Vec<f64> =
            samples.iter().map(|&(u, v, q)| q - (plane[0] * u + plane[1] * v + plane[2])).collect();
        let mut kept: Vec<f64> =
            residuals.iter().zip(&keep).filter(|(_, k)| **k).map(|(r, _)| r.abs()).collect();
        kept.sort_by(f64::total_cmp);
        let mad = kept[kept.len() / 2];
        // A floor of a micrometre's worth of inverse depth keeps an exact plane's samples.
        let limit = (2.5 * 1.4826 * mad).max(1e-9);
        let next: Vec<bool> = residuals.iter().map(|r| r.abs() <= limit).collect();
        if next.iter().filter(|k| **k).count() < needed {
            break;
        }
        keep = next;
        plane = least_squares(&samples, &keep).ok_or_else(degenerate)?;
    }

    let inliers = keep.iter().filter(|k| **k).count() as f32 / samples.len() as f32;
    Ok(TablePlane { a: plane[0], b: plane[1], c: plane[2], inliers })
}

/// The region chosen from depth, and what it was chosen from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthRoi {
    /// The region of interest, inside the image.
    pub roi: Roi,
    /// The table's depth at the region's centre, metres.
    pub table_depth_m: f32,
    /// The width in pixels the table scale asks for, before fitting the image (larger than
    /// `roi.w` when the camera is so close that the training window does not fit).
    pub wanted_w: f32,
    /// The fitted plane.
    pub plane: TablePlane,
}

/// The region of interest that shows the table at the training scale, centred on `around`'s
/// centre (the caller's region, or the default centred square), the table fitted in `around`.
pub fn roi_from_depth(
    depth: &DepthImage,
    intrinsics: &Intrinsics,
    around: &Roi,
    config: &DepthRoiConfig,
) -> Result<DepthRoi, DepthRoiError> {
    intrinsics.validate()?;
    if !(config.window_m.is_finite() && config.window_m > 0.0) {
        return Err(DepthRoiError::NoTable {
            roi: *around,
            why: format!("the window width {} m is not positive", config.window_m),
        });
    }
    let plane = fit_table_plane(depth, around, config)?;
    let (centre_x, centre_y) =
        (around.x as f32 + around.w as f32 / 2.0, around.y as f32 + around.h as f32 / 2.0);
    // Pixel index coordinates: the centre of the region's middle is half a pixel up-left.
    let table_depth_m =
        plane.depth_at(centre_x - 0.5, centre_y - 0.5).ok_or_else(|| DepthRoiError::NoTable {
            roi: *around,
            why: "the fitted plane is behind the camera at the region's centre".into(),
        })?;
    let wanted_w = config.window_m * intrinsics.fx / table_depth_m;
    let wanted_h = config.window_m * intrinsics.fy / table_depth_m;
    if !(wanted_w.is_finite() && wanted_h.is_finite()) {
        return Err(DepthRoiError::NoTable {
            roi: *around,
            why: format!("the table depth {table_depth_m} m gives no finite region"),
        });
    }
    let (width, height) = depth.size();
    let roi = Roi::around(centre_x, centre_y, wanted_w, wanted_h, width, height);
    Ok(DepthRoi { roi, table_depth_m, wanted_w, plane })
}

/// How a caller names its region of interest: a rectangle, or `auto-depth` (chosen from the
/// depth image sent with the picture, [`roi_from_depth`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RoiChoice {
    /// `x,y,w,h` in image pixels.
    Given(Roi),
    /// `auto-depth`.
    FromDepth,
}

impl RoiChoice {
    /// The word that asks for the region from depth.
    pub const FROM_DEPTH: &'static str = "auto-depth";
}

impl std::str::FromStr for RoiChoice {
    type Err = super::preprocess::RoiError;

    /// `auto-depth`, or `x,y,w,h` ([`Roi`]'s syntax and errors).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s.trim() == Self::FROM_DEPTH {
            return Ok(Self::FromDepth);
        }
        s.parse().map(Self::Given)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The window's width worked by hand (321 px x 1.141 m / 525 px = 0.6976 m); the table
    /// depth itself is measured again on the data in `tests/depth_roi.rs`.
    #[test]
    fn the_constant_is_the_window_at_cornell_depth() {
        assert!((TRAINING_WINDOW_M - 0.6976).abs() < 1e-4, "{TRAINING_WINDOW_M}");
    }

    #[test]
    fn roi_choice_parses() {
        assert_eq!("auto-depth".parse::<RoiChoice>(), Ok(RoiChoice::FromDepth));
        assert_eq!(
            "1,2,3,4".parse::<RoiChoice>(),
            Ok(RoiChoice::Given(Roi { x: 1, y: 2, w: 3, h: 4 }))
        );
        let err = "auto".parse::<RoiChoice>().unwrap_err();
        assert!(err.to_string().contains("x,y,w,h"), "{err}");
    }
}
