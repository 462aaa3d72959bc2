//! Poses and rigid transforms: a gripper [`Pose`] (position, rotation, quaternion), the camera's
//! pose in the robot's base frame ([`RigidTransform`], checked rigid) and how a cell describes it
//! ([`PoseSpec`]: a 4x4 matrix, or a translation and a quaternion).

use super::error::SpatialError;
use super::geometry::{add, det, mat_mul, mat_vec, quaternion_of};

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
    pub(super) fn new(position: [f32; 3], rotation: [[f32; 3]; 3]) -> Self {
        Self { position, rotation, quaternion: quaternion_of(&rotation) }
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
