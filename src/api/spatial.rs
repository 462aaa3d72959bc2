//! A grasp in metres on the wire (the `spatial` object of a grasp, present only when the
//! request gave depth; SPEC section 4's 3D extension), built from a [`Grasp3d`].

use serde::Serialize;

use crate::grasp::spatial::{FramePoints, Grasp3d, Pose};

/// A 6-DoF pose: position (metres), unit quaternion `[x, y, z, w]`, row-major rotation whose
/// columns are the gripper frame's x (apex towards base), y (between the base fingers) and z
/// (approach) axes.
#[derive(Debug, Serialize)]
pub struct PoseJson {
    /// Position of the grasp point `[x, y, z]`, metres.
    pub position: [f32; 3],
    /// Orientation as a unit quaternion `[x, y, z, w]` (w >= 0).
    pub quaternion: [f32; 4],
    /// Orientation as a row-major 3x3 rotation matrix (columns: gripper x, y, z axes).
    pub rotation: [[f32; 3]; 3],
}

impl From<&Pose> for PoseJson {
    fn from(p: &Pose) -> Self {
        Self { position: p.position, quaternion: p.quaternion, rotation: p.rotation }
    }
}

/// The grasp's points and pose in one frame, metres.
#[derive(Debug, Serialize)]
pub struct FrameJson {
    /// The grasp point `[x, y, z]`, metres.
    pub center: [f32; 3],
    /// The single (apex) finger `[x, y, z]`, metres.
    pub apex: [f32; 3],
    /// The two base fingers, `[[x, y, z], [x, y, z]]`, metres.
    pub fingers: [[f32; 3]; 2],
    /// Unit approach direction (into the surface).
    pub approach: [f32; 3],
    /// Unit surface normal (towards the camera).
    pub normal: [f32; 3],
    /// The gripper's 6-DoF pose at the grasp point.
    pub pose: PoseJson,
}

impl From<&FramePoints> for FrameJson {
    fn from(f: &FramePoints) -> Self {
        Self {
            center: f.center,
            apex: f.apex,
            fingers: f.fingers,
            approach: f.approach,
            normal: f.normal,
            pose: PoseJson::from(&f.pose),
        }
    }
}

/// The checks a controller needs before executing the grasp.
#[derive(Debug, Serialize)]
pub struct FlagsJson {
    /// No valid depth reading near the grasp point: nothing metric could be computed.
    pub no_valid_depth: bool,
    /// The readings around the grasp are patchy (too many holes) or scattered about their plane.
    pub depth_unreliable: bool,
    /// The opening in metres is outside the gripper's range.
    pub opening_out_of_range: bool,
    /// Something stands above the grasp point by more than the clearance where a finger goes.
    pub finger_collision: bool,
}

/// A grasp in metres.
#[derive(Debug, Serialize)]
pub struct SpatialJson {
    /// Whether every check passed.
    pub feasible: bool,
    /// Which checks failed (true: failed).
    pub flags: FlagsJson,
    /// Depth of the grasp point and the surface's spread about its fitted plane, metres; null
    /// without a reading.
    pub depth_m: Option<f32>,
    /// Robust spread of the surface around the grasp about its fitted plane, metres; null
    /// without a reading.
    pub depth_spread_m: Option<f32>,
    /// Share of the pixels around the grasp without a reading.
    pub holes: Option<f32>,
    /// Opening and the gripper's base, metres.
    pub opening_m: Option<f32>,
    /// Distance between the gripper's two base fingers, metres; null without a reading.
    pub base_m: Option<f32>,
    /// In the camera optical frame (x right, y down, z forward).
    pub camera: Option<FrameJson>,
    /// In the robot's base frame, when the camera's pose was given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub base_frame: Option<FrameJson>,
}

impl SpatialJson {
    /// The wire form of a lifted grasp; `None` (no depth at the grasp point) says so in its flags.
    pub fn new(lifted: Option<&Grasp3d>) -> Self {
        let Some(s) = lifted else {
            let flags = FlagsJson {
                no_valid_depth: true,
                depth_unreliable: false,
                opening_out_of_range: false,
                finger_collision: false,
            };
            return Self {
                feasible: false,
                flags,
                depth_m: None,
                depth_spread_m: None,
                holes: None,
                opening_m: None,
                base_m: None,
                camera: None,
                base_frame: None,
            };
        };
        let f = s.feasibility;
        Self {
            feasible: !f.any(),
            flags: FlagsJson {
                no_valid_depth: f.no_valid_depth,
                depth_unreliable: f.depth_unreliable,
                opening_out_of_range: f.opening_out_of_range,
                finger_collision: f.finger_collision,
            },
            depth_m: Some(s.depth_m),
            depth_spread_m: Some(s.depth_spread_m),
            holes: Some(s.holes),
            opening_m: Some(s.opening_m),
            base_m: Some(s.base_m),
            camera: Some(FrameJson::from(&s.camera)),
            base_frame: s.base_frame.as_ref().map(FrameJson::from),
        }
    }
}
