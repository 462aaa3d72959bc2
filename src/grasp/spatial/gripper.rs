//! The gripper's geometry in metres ([`Gripper`]: base, opening range, clearance) and its checks.

use super::error::SpatialError;

/// The gripper's geometry in metres.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Gripper {
    /// Distance between the two base fingers (fixed: the "base-fixed" triangle's d).
    pub base_m: f32,
    /// Smallest opening (apex finger to base line) the gripper can make.
    pub opening_min_m: f32,
    /// Largest opening.
    pub opening_max_m: f32,
    /// How far something may stand above the grasp point (towards the camera) at a finger's
    /// place before the finger would hit it on the way down.
    pub clearance_m: f32,
}

impl Default for Gripper {
    /// A hand-sized three-finger gripper: 4 cm base, 1-12 cm opening, 1 cm clearance.
    fn default() -> Self {
        Self { base_m: 0.04, opening_min_m: 0.01, opening_max_m: 0.12, clearance_m: 0.01 }
    }
}

impl Gripper {
    /// Checks the values: positive, a range that is one, under 2 m.
    pub fn validate(&self) -> Result<(), SpatialError> {
        let ok = |v: f32| v.is_finite() && v > 0.0 && v < 2.0;
        if !ok(self.base_m) || !ok(self.opening_max_m) || !ok(self.clearance_m) {
            return Err(SpatialError::Gripper(
                "base, opening and clearance must be positive metres under 2".into(),
            ));
        }
        if !(self.opening_min_m.is_finite()
            && self.opening_min_m >= 0.0
            && self.opening_min_m <= self.opening_max_m)
        {
            return Err(SpatialError::Gripper(format!(
                "the opening range {}..{} m is empty",
                self.opening_min_m, self.opening_max_m
            )));
        }
        Ok(())
    }
}
