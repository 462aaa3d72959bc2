//! What the network sees of a raw 640x480 Cornell frame: the crops' window ([`RAW_ROI`]), the
//! policies around it ([`RoiPolicy`], [`SWEEP_SCALES`]), and the camera's nominal intrinsics
//! ([`CORNELL_INTRINSICS`]).

use crate::grasp::spatial::Intrinsics;
use crate::grasp::Roi;

/// The region of a raw 640x480 frame the network sees: the 321x321 square centred on the
/// 351x351 box at (145, 65) the crops were cut from. The crops show 321 raw pixels across their
/// 224 (README: pad, rotate, centred 321x321 window, resize), so this keeps objects at the scale
/// the network was trained on; the Python twin (`gnac.dataset.network_view`) frames raw images
/// the same way.
pub const RAW_ROI: Roi = Roi { x: 160, y: 80, w: 321, h: 321 };

/// The nominal intrinsics of Cornell's Kinect v1 at 640x480 (the data's README; the dataset
/// does not record them).
pub const CORNELL_INTRINSICS: Intrinsics =
    Intrinsics { fx: 525.0, fy: 525.0, cx: 319.5, cy: 239.5 };

/// How much of a raw frame the network sees (`trigrasp eval --set raw --roi-policy`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum RoiPolicy {
    /// [`RAW_ROI`]: the crops' window, objects at the training scale.
    #[default]
    Window,
    /// The detector's default: the centred square of the whole frame (what a user who sends the
    /// frame gets; 480x480 of a 640x480 frame, objects at 321/480 = 0.67 of the training scale).
    Whole,
    /// Chosen from the frame's depth (`raw/pcdXXXXd.png`, millimetres) and
    /// [`CORNELL_INTRINSICS`] so the table lands at the training scale
    /// ([`crate::grasp::depth_roi::roi_from_depth`]), centred on the default square; [`Self::roi`]
    /// is that square, the region the table is looked for in.
    Depth,
    /// A square `scale` times the window's side around the window's centre ([`Roi::scaled`]:
    /// at most as large as the frame's shorter side, moved, not cut, to stay inside it).
    Scaled(f32),
}

/// The window scales `--roi-policy sweep` measures: 0.6x to 1.5x of the crops' window (1.5x is
/// the whole frame's height, the largest square that fits).
pub const SWEEP_SCALES: [f32; 7] = [0.6, 0.7, 0.8, 0.9, 1.0, 1.2, 1.5];

impl RoiPolicy {
    /// The region of interest in a frame of `width x height`.
    pub fn roi(self, width: u32, height: u32) -> Roi {
        match self {
            Self::Window => RAW_ROI,
            Self::Whole | Self::Depth => Roi::centered_square(width, height),
            Self::Scaled(scale) => RAW_ROI.scaled(scale, width, height),
        }
    }

    /// A short name for reports: `window`, `whole`, `x0.80`.
    pub fn name(self) -> String {
        match self {
            Self::Window => "window".into(),
            Self::Whole => "whole".into(),
            Self::Depth => "depth".into(),
            Self::Scaled(scale) => format!("x{scale:.2}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roi_policies_frame_a_raw_frame() {
        assert_eq!(RoiPolicy::Window.roi(640, 480), RAW_ROI);
        assert_eq!(RoiPolicy::Whole.roi(640, 480), Roi { x: 80, y: 0, w: 480, h: 480 });
        assert_eq!(RoiPolicy::Scaled(1.0).roi(640, 480), RAW_ROI);
        // Centred on the window: (160 + 160.5, 80 + 160.5) = (320.5, 240.5).
        assert_eq!(RoiPolicy::Scaled(0.6).roi(640, 480), Roi { x: 224, y: 144, w: 193, h: 193 });
        // Larger than the frame's height: the largest square, moved inside.
        assert_eq!(RoiPolicy::Scaled(1.6).roi(640, 480), Roi { x: 80, y: 0, w: 480, h: 480 });
        assert_eq!(RoiPolicy::Scaled(0.8).name(), "x0.80");
    }
}
