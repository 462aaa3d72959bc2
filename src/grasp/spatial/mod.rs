//! Grasps in metres. An aligned depth image and the camera's intrinsics turn a pixel grasp into
//! what a gripper controller executes: the grasp point, the apex finger and the two base fingers
//! in the camera optical frame (x right, y down, z forward; REP 103/105), the surface normal from
//! a robust local plane fit, a 6-DoF gripper pose, the opening in metres, the depth used and its
//! spread, and the checks a controller needs (no depth, unreliable depth, opening out of the
//! gripper's range, a finger colliding with what stands around the grasp). With the camera's pose
//! in the robot's base frame, the same in that frame.
//!
//! The gripper frame of a pose: origin at the grasp point; z the approach direction (into the
//! surface, against its normal); x from the apex finger towards the two-finger base (the grasp's
//! `u` direction lifted to 3D, made orthogonal to z); y = z cross x. So the two base fingers lie
//! at +-y of the base midpoint, the apex finger at -x of the origin:
//!
//! ```text
//!            y
//!            ^      finger 1
//!            |     o
//!   apex o---+---> x (base midpoint at +w/2)
//!            |     o
//!            |      finger 2        z: into the page (the approach)
//! ```
//!
//! One file per concept, each re-exported here; imports point down this list:
//! - `error`: [`SpatialError`], why a depth image, camera or gripper cannot be used.
//! - `geometry`: 3-vector and 3x3 matrix helpers, a rotation's quaternion.
//! - `plane`: the robust local plane fit (normal and spread) and the median.
//! - `depth`: the aligned [`DepthImage`] (16-bit PNG, TIFF, raw f32) and its readings.
//! - `pose`: [`Pose`], [`RigidTransform`] (the camera in the base frame) and [`PoseSpec`].
//! - `gripper`: the [`Gripper`]'s geometry in metres.
//! - `camera`: pinhole [`Intrinsics`] and the [`CameraSetup`] a cell fixes once (its JSON).
//! - `lift`: [`lift()`], a pixel grasp to a [`Grasp3d`] with its [`Feasibility`] checks.

mod camera;
mod depth;
mod error;
mod geometry;
mod gripper;
mod lift;
mod plane;
mod pose;

pub use camera::{CameraSetup, Intrinsics};
pub use depth::DepthImage;
pub use error::SpatialError;
pub use gripper::Gripper;
pub use lift::{lift, Feasibility, FramePoints, Grasp3d, SpatialConfig};
pub use pose::{Pose, PoseSpec, RigidTransform};
