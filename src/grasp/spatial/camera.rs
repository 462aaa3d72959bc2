//! The camera: pinhole [`Intrinsics`] (deprojection, pixels per metre), and the [`CameraSetup`] a
//! cell fixes once (intrinsics, depth scale, camera pose, gripper), parsed and checked from JSON.

use super::error::SpatialError;
use super::gripper::Gripper;
use super::pose::{PoseSpec, RigidTransform};

/// Pinhole intrinsics of the colour camera, in pixels of the image sent.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Intrinsics {
    /// Focal length along x.
    pub fx: f32,
    /// Focal length along y.
    pub fy: f32,
    /// Principal point x.
    pub cx: f32,
    /// Principal point y.
    pub cy: f32,
}

impl Intrinsics {
    /// Checks the values: positive focal lengths under 100,000 px, a finite principal point.
    pub fn validate(&self) -> Result<(), SpatialError> {
        let f_ok = |f: f32| f.is_finite() && f > 0.0 && f < 1e5;
        if !f_ok(self.fx) || !f_ok(self.fy) {
            return Err(SpatialError::Intrinsics(format!(
                "fx and fy must be positive pixel counts, not {} and {}",
                self.fx, self.fy
            )));
        }
        if !(self.cx.is_finite() && self.cy.is_finite()) {
            return Err(SpatialError::Intrinsics("cx and cy must be finite".into()));
        }
        Ok(())
    }

    /// The camera-frame point of pixel `(u, v)` at depth `z`.
    pub fn deproject(&self, u: f32, v: f32, z: f32) -> [f32; 3] {
        [(u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z]
    }

    /// Pixels per metre at depth `z` (the mean of the two focal lengths over z).
    pub fn pixels_per_metre(&self, z: f32) -> f32 {
        0.5 * (self.fx + self.fy) / z
    }
}

/// What a cell fixes once (a config file, or a request's `camera` part): the camera's
/// intrinsics, the depth scale of its 16-bit depth PNGs, optionally its pose in the robot's base
/// frame, and the gripper.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSetup {
    /// Pinhole intrinsics in the pixels of the images sent.
    pub intrinsics: Intrinsics,
    /// Metres per unit of a 16-bit depth PNG (default 0.001: millimetres).
    #[serde(default = "default_depth_scale")]
    pub depth_scale: f32,
    /// The camera's pose in the robot's base frame (`p_base = R p_cam + t`).
    #[serde(default)]
    pub camera_pose: Option<PoseSpec>,
    /// The gripper (default [`Gripper::default`]).
    #[serde(default)]
    pub gripper: Gripper,
}

fn default_depth_scale() -> f32 {
    0.001
}

impl CameraSetup {
    /// Parses and checks a JSON description.
    pub fn from_json(text: &str) -> Result<Self, SpatialError> {
        let setup: Self = serde_json::from_str(text)
            .map_err(|e| SpatialError::Camera(format!("not the JSON of a camera: {e}")))?;
        setup.validate()?;
        Ok(setup)
    }

    /// Checks every part.
    pub fn validate(&self) -> Result<(), SpatialError> {
        self.intrinsics.validate()?;
        if !(self.depth_scale.is_finite() && self.depth_scale > 0.0) {
            return Err(SpatialError::Camera(format!(
                "depth_scale {} is not a positive number of metres per unit",
                self.depth_scale
            )));
        }
        self.gripper.validate()?;
        self.pose()?;
        Ok(())
    }

    /// The camera's pose, when one is given.
    pub fn pose(&self) -> Result<Option<RigidTransform>, SpatialError> {
        self.camera_pose.as_ref().map(PoseSpec::transform).transpose()
    }
}
