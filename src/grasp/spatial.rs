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

use thiserror::Error;

use super::triangle::{Grasp, Point};

/// A depth image aligned pixel for pixel with the colour image, in metres along the camera axis
/// (0 or non-finite: no reading).
#[derive(Clone, Debug, PartialEq)]
pub struct DepthImage {
    width: u32,
    height: u32,
    metres: Vec<f32>,
}

/// Why a depth image, camera or gripper description cannot be used.
#[derive(Debug, Error, PartialEq)]
pub enum SpatialError {
    /// The depth bytes are neither PNG nor TIFF, fail to decode, or the depth scale is not
    /// positive.
    #[error("the depth image is not a decodable 16-bit PNG or float TIFF: {0}")]
    DepthFormat(String),
    /// The depth image decodes but its channels or sample type are not one 16-bit unsigned or
    /// one float channel; holds what it has.
    #[error("the depth image has {0}; depth must be one 16-bit channel (PNG or TIFF, millimetres, ROS 16UC1) or one 32-bit float channel (TIFF, metres)")]
    DepthBitDepth(String),
    /// Raw float depth whose length is not `width * height` values (or is empty).
    #[error("a raw float depth image of {width}x{height} needs {expected} bytes, not {actual}")]
    DepthLength {
        /// Width given, pixels.
        width: u32,
        /// Height given, pixels.
        height: u32,
        /// Bytes needed: width * height * 4 (f32).
        expected: usize,
        /// Bytes given (4 per value given).
        actual: usize,
    },
    /// The depth image's size differs from the colour image's.
    #[error("the depth image is {depth_w}x{depth_h} but the colour image is {image_w}x{image_h}: they must be aligned pixel for pixel")]
    DepthSize {
        /// Depth image width, pixels.
        depth_w: u32,
        /// Depth image height, pixels.
        depth_h: u32,
        /// Colour image width, pixels.
        image_w: u32,
        /// Colour image height, pixels.
        image_h: u32,
    },
    /// Every depth value is zero or not finite.
    #[error("the depth image has no valid reading (all zero or not finite)")]
    DepthEmpty,
    /// The camera JSON does not parse, or its depth scale is not positive.
    #[error("invalid camera description: {0}")]
    Camera(String),
    /// fx or fy is not a positive pixel count under 100,000, or cx or cy is not finite.
    #[error("invalid camera intrinsics: {0}")]
    Intrinsics(String),
    /// The camera's pose is not rigid: non-finite entries, a last row other than 0 0 0 1, a
    /// rotation that is not orthonormal with determinant +1, or a quaternion far from unit.
    #[error("invalid camera pose: {0}")]
    Pose(String),
    /// The gripper's base, opening or clearance is not positive and under 2 m, or the opening
    /// range is empty.
    #[error("invalid gripper geometry: {0}")]
    Gripper(String),
}

/// The first bytes of a PNG file.
const PNG_MAGIC: &[u8] = b"\x89PNG\r\n\x1a\n";

/// Whether `bytes` start like a TIFF file (little- or big-endian, classic or BigTIFF).
fn is_tiff(bytes: &[u8]) -> bool {
    [b"II*\0", b"MM\0*", b"II+\0", b"MM\0+"].iter().any(|m| bytes.starts_with(*m))
}

impl DepthImage {
    /// A depth file of either format, told by its first bytes: a 16-bit PNG ([`Self::from_png`])
    /// or a TIFF ([`Self::from_tiff`]); anything else is refused.
    pub fn from_file_bytes(bytes: &[u8], scale: f32) -> Result<Self, SpatialError> {
        if bytes.starts_with(PNG_MAGIC) {
            Self::from_png(bytes, scale)
        } else if is_tiff(bytes) {
            Self::from_tiff(bytes, scale)
        } else {
            Err(SpatialError::DepthFormat(
                "the bytes start like neither a PNG nor a TIFF file".into(),
            ))
        }
    }

    /// A single-channel TIFF: 32- or 64-bit float in metres (the Cornell `pcdXXXXd.tiff`
    /// convention), or 16-bit unsigned in units of `scale` metres, uncompressed, LZW or Deflate.
    pub fn from_tiff(bytes: &[u8], scale: f32) -> Result<Self, SpatialError> {
        use tiff::decoder::{Decoder, DecodingResult};
        use tiff::ColorType;
        let format = |e: tiff::TiffError| SpatialError::DepthFormat(e.to_string());
        let mut decoder = Decoder::new(std::io::Cursor::new(bytes)).map_err(format)?;
        let (width, height) = decoder.dimensions().map_err(format)?;
        let colour = decoder.colortype().map_err(format)?;
        if !matches!(colour, ColorType::Gray(16 | 32 | 64)) {
            return Err(SpatialError::DepthBitDepth(format!("TIFF colour type {colour:?}")));
        }
        let metres = match decoder.read_image().map_err(format)? {
            DecodingResult::F32(v) => v,
            DecodingResult::F64(v) => v.into_iter().map(|z| z as f32).collect(),
            DecodingResult::U16(v) => {
                if !(scale.is_finite() && scale > 0.0) {
                    return Err(SpatialError::DepthFormat(format!(
                        "depth scale {scale} is not positive"
                    )));
                }
                v.into_iter().map(|z| f32::from(z) * scale).collect()
            }
            _ => {
                return Err(SpatialError::DepthBitDepth(format!(
                    "TIFF {colour:?} samples that are neither float nor unsigned 16-bit"
                )))
            }
        };
        Self::new(width, height, metres)
    }

    /// A 16-bit single-channel PNG, `scale` metres per unit (0.001: millimetres).
    pub fn from_png(bytes: &[u8], scale: f32) -> Result<Self, SpatialError> {
        if !(scale.is_finite() && scale > 0.0) {
            return Err(SpatialError::DepthFormat(format!("depth scale {scale} is not positive")));
        }
        let image = image::load_from_memory_with_format(bytes, image::ImageFormat::Png)
            .map_err(|e| SpatialError::DepthFormat(e.to_string()))?;
        let image::DynamicImage::ImageLuma16(luma) = image else {
            return Err(SpatialError::DepthBitDepth(format!("colour type {:?}", image.color())));
        };
        let (width, height) = luma.dimensions();
        let metres = luma.into_raw().into_iter().map(|v| f32::from(v) * scale).collect();
        Self::new(width, height, metres)
    }

    /// Little-endian f32 metres, row by row.
    pub fn from_f32_le(bytes: &[u8], width: u32, height: u32) -> Result<Self, SpatialError> {
        let expected = width as usize * height as usize * 4;
        if bytes.len() != expected || expected == 0 {
            return Err(SpatialError::DepthLength { width, height, expected, actual: bytes.len() });
        }
        let metres =
            bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        Self::new(width, height, metres)
    }

    /// Depth values in metres, row by row; at least one must be a valid reading.
    pub fn new(width: u32, height: u32, metres: Vec<f32>) -> Result<Self, SpatialError> {
        if metres.len() != width as usize * height as usize || metres.is_empty() {
            return Err(SpatialError::DepthLength {
                width,
                height,
                expected: width as usize * height as usize * 4,
                actual: metres.len() * 4,
            });
        }
        if !metres.iter().any(|&z| valid(z)) {
            return Err(SpatialError::DepthEmpty);
        }
        Ok(Self { width, height, metres })
    }

    /// Width and height.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Checks that the depth is aligned with a colour image of `width x height`.
    pub fn check_aligned(&self, width: u32, height: u32) -> Result<(), SpatialError> {
        if (self.width, self.height) != (width, height) {
            return Err(SpatialError::DepthSize {
                depth_w: self.width,
                depth_h: self.height,
                image_w: width,
                image_h: height,
            });
        }
        Ok(())
    }

    /// The reading at pixel `(x, y)`, if there is a valid one.
    pub fn at(&self, x: i64, y: i64) -> Option<f32> {
        if x < 0 || y < 0 || x >= i64::from(self.width) || y >= i64::from(self.height) {
            return None;
        }
        let z = self.metres[y as usize * self.width as usize + x as usize];
        valid(z).then_some(z)
    }

    /// The valid readings of the disc of `radius` pixels around `p`, with their pixels, and the
    /// number of pixels looked at.
    fn disc(&self, p: Point, radius: f32, max_points: usize) -> (Vec<(f32, f32, f32)>, usize) {
        let r = radius.max(0.5);
        let step =
            ((std::f32::consts::PI * r * r / max_points as f32).sqrt().floor() as i64).max(1);
        let (x0, y0, ri) = (p.x.round() as i64, p.y.round() as i64, r.ceil() as i64);
        let (mut points, mut looked) = (Vec::new(), 0);
        for dy in (-ri..=ri).step_by(step as usize) {
            for dx in (-ri..=ri).step_by(step as usize) {
                if ((dx * dx + dy * dy) as f32) > r * r {
                    continue;
                }
                looked += 1;
                if let Some(z) = self.at(x0 + dx, y0 + dy) {
                    points.push(((x0 + dx) as f32, (y0 + dy) as f32, z));
                }
            }
        }
        (points, looked)
    }
}

fn valid(z: f32) -> bool {
    z.is_finite() && z > 0.0
}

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

/// A rigid transform: the camera's pose in the robot's base frame (`p_base = R p_cam + t`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidTransform {
    /// Rotation, row-major.
    pub rotation: [[f32; 3]; 3],
    /// Translation, metres.
    pub translation: [f32; 3],
}

impl RigidTransform {
    /// From a row-major 4x4 homogeneous matrix; refused unless it is rigid (orthonormal rotation
    /// with determinant +1 within 1e-3, last row 0 0 0 1, finite).
    pub fn from_matrix(m: [[f32; 4]; 4]) -> Result<Self, SpatialError> {
        if m.iter().flatten().any(|v| !v.is_finite()) {
            return Err(SpatialError::Pose("the matrix has non-finite entries".into()));
        }
        if m[3] != [0.0, 0.0, 0.0, 1.0] {
            return Err(SpatialError::Pose(format!(
                "the last row must be 0 0 0 1, not {:?}",
                m[3]
            )));
        }
        let rotation =
            [[m[0][0], m[0][1], m[0][2]], [m[1][0], m[1][1], m[1][2]], [m[2][0], m[2][1], m[2][2]]];
        for i in 0..3 {
            for j in 0..3 {
                let dot: f32 = (0..3).map(|k| rotation[k][i] * rotation[k][j]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                if (dot - want).abs() > 1e-3 {
                    return Err(SpatialError::Pose(
                        "the rotation part is not orthonormal (a scale, shear or mirror?)".into(),
                    ));
                }
            }
        }
        if (det(&rotation) - 1.0).abs() > 1e-3 {
            return Err(SpatialError::Pose(
                "the rotation part is a reflection (determinant -1)".into(),
            ));
        }
        Ok(Self { rotation, translation: [m[0][3], m[1][3], m[2][3]] })
    }

    /// From a translation and a unit quaternion `[x, y, z, w]` (normalised here; refused when
    /// its norm is far from 1 or not finite).
    pub fn from_quaternion(translation: [f32; 3], q: [f32; 4]) -> Result<Self, SpatialError> {
        let norm = q.iter().map(|v| v * v).sum::<f32>().sqrt();
        if !norm.is_finite()
            || (norm - 1.0).abs() > 1e-2
            || translation.iter().any(|v| !v.is_finite())
        {
            return Err(SpatialError::Pose(format!(
                "the quaternion {q:?} is not a unit quaternion"
            )));
        }
        let [x, y, z, w] = q.map(|v| v / norm);
        let rotation = [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
            [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
            [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
        ];
        Ok(Self { rotation, translation })
    }

    /// A point in the base frame.
    pub fn point(&self, p: [f32; 3]) -> [f32; 3] {
        add(mat_vec(&self.rotation, p), self.translation)
    }

    /// A pose in the base frame.
    pub fn pose(&self, pose: &Pose) -> Pose {
        Pose::new(self.point(pose.position), mat_mul(&self.rotation, &pose.rotation))
    }
}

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

/// A position and an orientation (rotation matrix and the same as a quaternion).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Metres.
    pub position: [f32; 3],
    /// Row-major rotation whose columns are the gripper frame's x, y, z axes.
    pub rotation: [[f32; 3]; 3],
    /// The rotation as a unit quaternion `[x, y, z, w]` (w >= 0).
    pub quaternion: [f32; 4],
}

impl Pose {
    fn new(position: [f32; 3], rotation: [[f32; 3]; 3]) -> Self {
        Self { position, rotation, quaternion: quaternion_of(&rotation) }
    }
}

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

    // The gripper frame (module doc): z the approach, x from the apex towards the base (in the
    // surface plane, so orthogonal to z), y = z cross x; the fingers where that frame puts them,
    // the base fingers the gripper's base apart.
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

/// The unit normal (towards the camera: negative z) and the robust spread (1.4826 MAD of the
/// distances) of a plane fitted to `points`: least squares, then again without the points
/// farther than 3 spreads (and 5 mm) from the first fit. `None` under 3 points.
fn robust_plane(points: &[[f32; 3]]) -> Option<([f32; 3], f32)> {
    let first = fit_plane(points)?;
    let spread_of = |(n, c): ([f32; 3], [f32; 3]), pts: &[[f32; 3]]| {
        1.4826 * median(pts.iter().map(|p| dot(sub(*p, c), n).abs()).collect())
    };
    let s = spread_of(first, points);
    let kept: Vec<[f32; 3]> = points
        .iter()
        .copied()
        .filter(|p| dot(sub(*p, first.1), first.0).abs() <= (3.0 * s).max(0.005))
        .collect();
    let (n, c) = fit_plane(&kept).unwrap_or(first);
    let n = if n[2] > 0.0 { scale(n, -1.0) } else { n };
    Some((n, spread_of((n, c), &kept)))
}

/// Least-squares plane: (unit normal, centroid).
fn fit_plane(points: &[[f32; 3]]) -> Option<([f32; 3], [f32; 3])> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let mut c = [0f64; 3];
    points.iter().for_each(|p| (0..3).for_each(|i| c[i] += f64::from(p[i]) / n));
    let mut cov = [[0f64; 3]; 3];
    for p in points {
        let d = [f64::from(p[0]) - c[0], f64::from(p[1]) - c[1], f64::from(p[2]) - c[2]];
        for i in 0..3 {
            for j in 0..3 {
                cov[i][j] += d[i] * d[j];
            }
        }
    }
    let normal = smallest_eigenvector(cov);
    let len = normal.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !len.is_finite() || len <= 0.0 {
        return None;
    }
    Some((normal.map(|v| (v / len) as f32), c.map(|v| v as f32)))
}

/// The eigenvector of the smallest eigenvalue of a symmetric 3x3 matrix (cyclic Jacobi).
fn smallest_eigenvector(mut a: [[f64; 3]; 3]) -> [f64; 3] {
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _ in 0..50 {
        let off = a[0][1].abs() + a[0][2].abs() + a[1][2].abs();
        if off < 1e-18 {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q].abs() < 1e-30 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = if theta == 0.0 {
                1.0
            } else {
                theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt())
            };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            // A <- J^T A J and V <- V J, J the rotation by (c, s) in the (p, q) plane.
            let rotate_columns = |m: &mut [[f64; 3]; 3]| {
                for row in m.iter_mut() {
                    let (mp, mq) = (row[p], row[q]);
                    row[p] = c * mp - s * mq;
                    row[q] = s * mp + c * mq;
                }
            };
            rotate_columns(&mut a);
            let (ap, aq) = (a[p], a[q]);
            for k in 0..3 {
                a[p][k] = c * ap[k] - s * aq[k];
                a[q][k] = s * ap[k] + c * aq[k];
            }
            rotate_columns(&mut v);
        }
    }
    let i = (0..3).min_by(|&i, &j| a[i][i].total_cmp(&a[j][j])).unwrap_or(2);
    [v[0][i], v[1][i], v[2][i]]
}

fn median(mut values: Vec<f32>) -> f32 {
    if values.is_empty() {
        return 0.0;
    }
    values.sort_by(f32::total_cmp);
    let m = values.len() / 2;
    if values.len() % 2 == 1 {
        values[m]
    } else {
        0.5 * (values[m - 1] + values[m])
    }
}

fn add(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn scale(a: [f32; 3], s: f32) -> [f32; 3] {
    a.map(|v| v * s)
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn norm(a: [f32; 3]) -> f32 {
    dot(a, a).sqrt()
}

fn normalized(a: [f32; 3]) -> [f32; 3] {
    let n = norm(a);
    if n > 0.0 {
        scale(a, 1.0 / n)
    } else {
        [1.0, 0.0, 0.0]
    }
}

fn columns(x: [f32; 3], y: [f32; 3], z: [f32; 3]) -> [[f32; 3]; 3] {
    [[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]]
}

fn mat_vec(m: &[[f32; 3]; 3], v: [f32; 3]) -> [f32; 3] {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}

fn mat_mul(a: &[[f32; 3]; 3], b: &[[f32; 3]; 3]) -> [[f32; 3]; 3] {
    let mut out = [[0.0; 3]; 3];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

fn det(m: &[[f32; 3]; 3]) -> f32 {
    dot(m[0], cross(m[1], m[2]))
}

/// A unit quaternion `[x, y, z, w]` (w >= 0) of a rotation matrix (Shepperd's method).
fn quaternion_of(m: &[[f32; 3]; 3]) -> [f32; 4] {
    let trace = m[0][0] + m[1][1] + m[2][2];
    let q = if trace > 0.0 {
        let s = (trace + 1.0).sqrt() * 2.0;
        [(m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s, 0.25 * s]
    } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
        let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
        [0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s, (m[2][1] - m[1][2]) / s]
    } else if m[1][1] > m[2][2] {
        let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
        [(m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s, (m[0][2] - m[2][0]) / s]
    } else {
        let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
        [(m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s, (m[1][0] - m[0][1]) / s]
    };
    let n = q.iter().map(|v| v * v).sum::<f32>().sqrt();
    let q = q.map(|v| v / n);
    if q[3] < 0.0 {
        q.map(|v| -v)
    } else {
        q
    }
}

/// The camera's pose as a cell describes it: a row-major 4x4 matrix, or a translation and a
/// unit quaternion `[x, y, z, w]`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(untagged, deny_unknown_fields)]
pub enum PoseSpec {
    /// `{"matrix": [[r00, r01, r02, tx], ..., [0, 0, 0, 1]]}`.
    Matrix {
        /// Row-major homogeneous matrix, metres.
        matrix: [[f32; 4]; 4],
    },
    /// `{"translation": [x, y, z], "quaternion": [x, y, z, w]}`.
    TranslationQuaternion {
        /// Metres.
        translation: [f32; 3],
        /// Unit quaternion `[x, y, z, w]`.
        quaternion: [f32; 4],
    },
}

impl PoseSpec {
    /// The rigid transform, or why it is not one.
    pub fn transform(&self) -> Result<RigidTransform, SpatialError> {
        match *self {
            Self::Matrix { matrix } => RigidTransform::from_matrix(matrix),
            Self::TranslationQuaternion { translation, quaternion } => {
                RigidTransform::from_quaternion(translation, quaternion)
            }
        }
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
