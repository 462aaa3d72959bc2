//! A pixel grasp lifted to metres ([`lift()`]): the depth read around it, the surface plane, the
//! fingers and the gripper pose in the camera frame (and the base frame), and the checks
//! ([`Feasibility`]); what it returns ([`Grasp3d`], [`FramePoints`]) and how it reads depth
//! ([`SpatialConfig`]).

use super::camera::Intrinsics;
use super::depth::DepthImage;
use super::geometry::{add, columns, cross, dot, mat_vec, norm, normalized, scale, sub};
use super::gripper::Gripper;
use super::plane::{median, robust_plane};
use super::pose::{Pose, RigidTransform};
use crate::grasp::triangle::{Grasp, Point};

/// What a controller needs to know before executing a grasp.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Feasibility {
    /// No valid depth reading near the grasp point: nothing metric could be computed.
    pub no_valid_depth: bool,
    /// The readings around the grasp are patchy or scattered (see [`SpatialConfig`]).
    pub depth_unreliable: bool,
    /// The opening in metres is outside the gripper's range.
    pub opening_out_of_range: bool,
    /// Something stands above the grasp point by more than the clearance where a finger goes.
    pub finger_collision: bool,
}

impl Feasibility {
    /// Whether any check failed.
    pub fn any(&self) -> bool {
        self.no_valid_depth
            || self.depth_unreliable
            || self.opening_out_of_range
            || self.finger_collision
    }
}

/// The grasp points and pose of one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FramePoints {
    /// The grasp point.
    pub center: [f32; 3],
    /// The apex finger.
    pub apex: [f32; 3],
    /// The two base fingers.
    pub fingers: [[f32; 3]; 2],
    /// The gripper pose.
    pub pose: Pose,
    /// Unit approach direction (the pose's z axis).
    pub approach: [f32; 3],
    /// Unit surface normal, pointing towards the camera.
    pub normal: [f32; 3],
}

/// One grasp in metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grasp3d {
    /// Depth of the grasp point (median of the readings around it), metres.
    pub depth_m: f32,
    /// Robust spread of the surface around the grasp about its fitted plane, metres.
    pub depth_spread_m: f32,
    /// Share of the pixels around the grasp without a reading.
    pub holes: f32,
    /// Opening (apex to base line) in metres.
    pub opening_m: f32,
    /// The gripper's base in metres and projected at this depth, in image pixels.
    pub base_m: f32,
    /// `base_m` in image pixels at the grasp's depth: the triangle's d.
    pub base_px: f32,
    /// In the camera optical frame.
    pub camera: FramePoints,
    /// In the robot's base frame, when the camera's pose was given.
    pub base_frame: Option<FramePoints>,
    /// The checks.
    pub feasibility: Feasibility,
}

/// How the depth around a grasp is read.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpatialConfig {
    /// Radius of the disc whose median depth is the grasp's depth, pixels.
    pub depth_radius_px: f32,
    /// Radius of the plane-fit disc as a share of the opening in pixels (at least 4 px).
    pub plane_radius_share: f32,
    /// More holes than this share of the plane disc make the depth unreliable.
    pub max_holes: f32,
    /// A spread about the plane above this makes the depth unreliable, metres.
    pub max_spread_m: f32,
    /// Radius around each finger checked for collisions, pixels.
    pub finger_radius_px: f32,
}

impl Default for SpatialConfig {
    fn default() -> Self {
        Self {
            depth_radius_px: 3.0,
            plane_radius_share: 0.25,
            max_holes: 0.3,
            max_spread_m: 0.01,
            finger_radius_px: 2.0,
        }
    }
}

/// The grasp in metres, and the grasp with its base set to the gripper's base at its depth.
/// `None` when no depth is readable at the grasp point (then `Feasibility::no_valid_depth`).
pub fn lift(
    grasp: &Grasp,
    depth: &DepthImage,
    camera: &Intrinsics,
    gripper: &Gripper,
    camera_pose: Option<&RigidTransform>,
    config: &SpatialConfig,
) -> Option<(Grasp3d, Grasp)> {
    let (near, _) = depth.disc(grasp.center(), config.depth_radius_px, 64);
    if near.is_empty() {
        return None;
    }
    let depth_m = median(near.iter().map(|p| p.2).collect());
    let base_px = gripper.base_m * camera.pixels_per_metre(depth_m);
    let grasp = Grasp { base: base_px, ..*grasp };

    // The surface around the grasp: a plane fitted to the readings of a disc, robustly.
    let radius = (config.plane_radius_share * grasp.width).max(4.0);
    let (samples, looked) = depth.disc(grasp.center(), radius, 400);
    let holes = 1.0 - samples.len() as f32 / looked.max(1) as f32;
    let points: Vec<[f32; 3]> =
        samples.iter().map(|&(u, v, z)| camera.deproject(u, v, z)).collect();
    let (normal, spread) = robust_plane(&points).unwrap_or(([0.0, 0.0, -1.0], 0.0));

    // The grasp's points on the local surface: each pixel's ray met with the fitted plane
    // through the grasp point (at the depth read there).
    let center = camera.deproject(grasp.center().x, grasp.center().y, depth_m);
    let on_surface = |p: Point| {
        let ray = camera.deproject(p.x, p.y, 1.0);
        let along = dot(ray, normal);
        if along.abs() < 1e-3 {
            camera.deproject(p.x, p.y, depth_m) // a ray grazing the plane: keep the grasp depth
        } else {
            scale(ray, dot(center, normal) / along)
        }
    };
    let apex_on_surface = on_surface(grasp.apex());
    let along = sub(on_surface(grasp.base_midpoint()), apex_on_surface);
    let opening_m = norm(along);

    // The gripper frame (`spatial`'s module doc): z the approach, x from the apex towards the base
    // (in the surface plane, so orthogonal to z), y = z cross x; the fingers where that frame puts
    // them, the base fingers the gripper's base apart.
    let approach = scale(normal, -1.0);
    let x_axis = normalized(sub(along, scale(approach, dot(along, approach))));
    let y_axis = cross(approach, x_axis);
    let rotation = columns(x_axis, y_axis, approach);
    let at = |dx: f32, dy: f32| add(center, add(scale(x_axis, dx), scale(y_axis, dy)));
    let apex = at(-0.5 * opening_m, 0.0);
    let [f1, f2] =
        [at(0.5 * opening_m, 0.5 * gripper.base_m), at(0.5 * opening_m, -0.5 * gripper.base_m)];
    let camera_points = FramePoints {
        center,
        apex,
        fingers: [f1, f2],
        pose: Pose::new(center, rotation),
        approach,
        normal,
    };

    // A finger collides where the scene stands above the grasp point by more than the clearance.
    let finger_collision =
        [grasp.apex(), grasp.fingers()[0], grasp.fingers()[1]].iter().any(|&p| {
            let (around, _) = depth.disc(p, config.finger_radius_px, 32);
            around.iter().any(|&(_, _, z)| z < depth_m - gripper.clearance_m)
        });
    let feasibility = Feasibility {
        no_valid_depth: false,
        depth_unreliable: holes > config.max_holes || spread > config.max_spread_m,
        opening_out_of_range: opening_m < gripper.opening_min_m
            || opening_m > gripper.opening_max_m,
        finger_collision,
    };
    let base_frame = camera_pose.map(|t| FramePoints {
        center: t.point(center),
        apex: t.point(apex),
        fingers: [t.point(f1), t.point(f2)],
        pose: t.pose(&camera_points.pose),
        approach: mat_vec(&t.rotation, approach),
        normal: mat_vec(&t.rotation, normal),
    });
    let lifted = Grasp3d {
        depth_m,
        depth_spread_m: spread,
        holes,
        opening_m,
        base_m: gripper.base_m,
        base_px,
        camera: camera_points,
        base_frame,
        feasibility,
    };
    Some((lifted, grasp))
}
