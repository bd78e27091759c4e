//! Rigid transforms between sensor frames.
//!
//! A transform is named by the frames it maps between: `camera_from_lidar` maps a point given in
//! the lidar frame into the camera frame, so `point_in_camera = camera_from_lidar * point_in_lidar`
//! and `camera_from_base * base_from_lidar` cancels the inner name.

use glam::{DMat3, DMat4, DQuat, DVec3, DVec4};
use serde::{Deserialize, Serialize};

/// A 4×4 homogeneous matrix as rows, the wire form of every transform in the API.
pub type RowMajor4x4 = [[f64; 4]; 4];

/// Largest deviation from orthonormality accepted when reading a rotation from a matrix.
const ROTATION_TOLERANCE: f64 = 1e-5;

/// Why a 4×4 matrix is not a rigid transform.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    /// An entry is NaN or infinite.
    #[error("the transform has a non-finite entry at row {row}, column {col}")]
    NotFinite { row: usize, col: usize },
    /// The last row must be `[0, 0, 0, 1]`.
    #[error("the last row of a rigid transform must be [0, 0, 0, 1], got {last_row:?}")]
    NotAffine { last_row: [f64; 4] },
    /// The upper-left 3×3 block is not a rotation (orthonormal, determinant +1).
    #[error(
        "the rotation block is not a rotation: |RᵀR − I| = {orthogonality_error:.2e}, det = {determinant:.6} \
         (expected an orthonormal matrix with determinant +1)"
    )]
    NotRotation {
        orthogonality_error: f64,
        determinant: f64,
    },
    /// A quaternion of (near) zero length cannot be normalised.
    #[error("the quaternion has length {length:.3e}; a rotation needs a unit quaternion")]
    ZeroQuaternion { length: f64 },
}

/// A rigid transform (rotation then translation), `p_to = rotation * p_from + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidTransform {
    /// Unit quaternion.
    pub rotation: DQuat,
    /// Translation in metres, in the target frame.
    pub translation_m: DVec3,
}

impl Default for RigidTransform {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl RigidTransform {
    /// The transform that changes nothing.
    pub const IDENTITY: Self = Self {
        rotation: DQuat::IDENTITY,
        translation_m: DVec3::ZERO,
    };

    /// `optical_from_frame` of a camera at `centre_m` looking at `target_m` (both in a z-up
    /// frame such as the lidar's), its optical frame x right, y down, z forward, the image's top
    /// towards +z. Looking straight up or down, the image's right is taken as the frame's −y.
    pub fn optical_looking_at(centre_m: DVec3, target_m: DVec3) -> Self {
        let forward = (target_m - centre_m).try_normalize().unwrap_or(DVec3::X);
        let right = forward
            .cross(DVec3::Z)
            .try_normalize()
            .unwrap_or(DVec3::NEG_Y);
        let down = forward.cross(right);
        let frame_from_optical = DMat3::from_cols(right, down, forward);
        Self::new(DQuat::from_mat3(&frame_from_optical), centre_m).inverse()
    }

    /// Builds a transform from a rotation and a translation in metres.
    pub fn new(rotation: DQuat, translation_m: DVec3) -> Self {
        Self {
            rotation: rotation.normalize(),
            translation_m,
        }
    }

    /// Builds a transform from a quaternion given as `x, y, z, w` (the ROS order), normalising it.
    pub fn from_xyzw_translation(
        xyzw: [f64; 4],
        translation_m: [f64; 3],
    ) -> Result<Self, PoseError> {
        let q = DQuat::from_xyzw(xyzw[0], xyzw[1], xyzw[2], xyzw[3]);
        let length = q.length();
        if !length.is_finite() || length < 1e-9 {
            return Err(PoseError::ZeroQuaternion { length });
        }
        Ok(Self {
            rotation: q / length,
            translation_m: DVec3::from_array(translation_m),
        })
    }

    /// Builds a transform from a rotation vector (axis × angle in radians) and a translation.
    pub fn from_rotation_vector(rotation_vector_rad: DVec3, translation_m: DVec3) -> Self {
        let angle_rad = rotation_vector_rad.length();
        let rotation = if angle_rad < 1e-300 {
            DQuat::IDENTITY
        } else {
            DQuat::from_axis_angle(rotation_vector_rad / angle_rad, angle_rad)
        };
        Self {
            rotation,
            translation_m,
        }
    }

    /// Reads a row-major 4×4 matrix, checking that it is a rigid transform.
    pub fn from_row_major(m: &RowMajor4x4) -> Result<Self, PoseError> {
        for (row, values) in m.iter().enumerate() {
            for (col, v) in values.iter().enumerate() {
                if !v.is_finite() {
                    return Err(PoseError::NotFinite { row, col });
                }
            }
        }
        let last_row = m[3];
        if last_row[0].abs() > ROTATION_TOLERANCE
            || last_row[1].abs() > ROTATION_TOLERANCE
            || last_row[2].abs() > ROTATION_TOLERANCE
            || (last_row[3] - 1.0).abs() > ROTATION_TOLERANCE
        {
            return Err(PoseError::NotAffine { last_row });
        }
        let r = DMat3::from_cols(
            DVec3::new(m[0][0], m[1][0], m[2][0]),
            DVec3::new(m[0][1], m[1][1], m[2][1]),
            DVec3::new(m[0][2], m[1][2], m[2][2]),
        );
        let gram = r.transpose() * r;
        let orthogonality_error = (gram - DMat3::IDENTITY)
            .to_cols_array()
            .iter()
            .fold(0.0_f64, |acc, v| acc.max(v.abs()));
        let determinant = r.determinant();
        if orthogonality_error > ROTATION_TOLERANCE
            || (determinant - 1.0).abs() > ROTATION_TOLERANCE
        {
            return Err(PoseError::NotRotation {
                orthogonality_error,
                determinant,
            });
        }
        Ok(Self {
            rotation: DQuat::from_mat3(&r).normalize(),
            translation_m: DVec3::new(m[0][3], m[1][3], m[2][3]),
        })
    }

    /// The transform as a row-major 4×4 matrix.
    pub fn to_row_major(&self) -> RowMajor4x4 {
        let r = self.rotation_matrix();
        let t = self.translation_m;
        [
            [r.x_axis.x, r.y_axis.x, r.z_axis.x, t.x],
            [r.x_axis.y, r.y_axis.y, r.z_axis.y, t.y],
            [r.x_axis.z, r.y_axis.z, r.z_axis.z, t.z],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    /// The rotation as a 3×3 matrix.
    pub fn rotation_matrix(&self) -> DMat3 {
        DMat3::from_quat(self.rotation)
    }

    /// The transform as a column-major glam matrix.
    pub fn to_mat4(&self) -> DMat4 {
        DMat4::from_rotation_translation(self.rotation, self.translation_m)
    }

    /// The inverse: if `self` is `a_from_b`, this is `b_from_a`.
    pub fn inverse(&self) -> Self {
        let rotation = self.rotation.conjugate();
        Self {
            rotation,
            translation_m: -(rotation * self.translation_m),
        }
    }

    /// Composition: `a_from_b.then_from(b_from_c)` is `a_from_c` (written `a_from_b * b_from_c`).
    pub fn compose(&self, rhs: &Self) -> Self {
        Self {
            rotation: (self.rotation * rhs.rotation).normalize(),
            translation_m: self.rotation * rhs.translation_m + self.translation_m,
        }
    }

    /// Maps a point from the source frame into the target frame.
    pub fn transform_point(&self, point: DVec3) -> DVec3 {
        self.rotation * point + self.translation_m
    }

    /// Rotates a direction (no translation).
    pub fn transform_vector(&self, vector: DVec3) -> DVec3 {
        self.rotation * vector
    }

    /// The origin of the source frame, seen in the target frame (for `camera_from_lidar`: where
    /// the lidar is, in camera coordinates).
    pub fn source_origin(&self) -> DVec3 {
        self.translation_m
    }

    /// The rotation as a rotation vector (axis × angle, radians), angle in `[0, π]`.
    pub fn rotation_vector_rad(&self) -> DVec3 {
        let q = if self.rotation.w < 0.0 {
            -self.rotation
        } else {
            self.rotation
        };
        let (axis, angle) = q.to_axis_angle();
        if angle.abs() < 1e-300 {
            DVec3::ZERO
        } else {
            axis * angle
        }
    }

    /// Rotation angle of this transform in radians, in `[0, π]`.
    pub fn rotation_angle_rad(&self) -> f64 {
        let w = self.rotation.w.abs().min(1.0);
        let xyz = DVec3::new(self.rotation.x, self.rotation.y, self.rotation.z).length();
        2.0 * xyz.atan2(w)
    }

    /// How far two transforms between the same frames are apart: the angle of `self⁻¹ · other`
    /// in radians and the distance between their translations in metres.
    pub fn distance_to(&self, other: &Self) -> (f64, f64) {
        let delta = self.inverse().compose(other);
        (
            delta.rotation_angle_rad(),
            (self.translation_m - other.translation_m).length(),
        )
    }

    /// Applies the transform to a homogeneous point.
    pub fn transform_homogeneous(&self, point: DVec4) -> DVec4 {
        self.to_mat4() * point
    }
}

impl std::ops::Mul for RigidTransform {
    type Output = RigidTransform;
    fn mul(self, rhs: RigidTransform) -> RigidTransform {
        self.compose(&rhs)
    }
}

impl Serialize for RigidTransform {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        self.to_row_major().serialize(serializer)
    }
}

impl<'de> Deserialize<'de> for RigidTransform {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let m = RowMajor4x4::deserialize(deserializer)?;
        RigidTransform::from_row_major(&m).map_err(serde::de::Error::custom)
    }
}

/// A rigid transform that keeps the exact matrix it came with, so a pose a person submits is
/// delivered bit for bit (a matrix → quaternion → matrix trip changes the last digits).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseMatrix {
    matrix: RowMajor4x4,
    transform: RigidTransform,
}

impl PoseMatrix {
    /// Checks that `matrix` is rigid and keeps it as given.
    pub fn new(matrix: RowMajor4x4) -> Result<Self, PoseError> {
        Ok(Self {
            matrix,
            transform: RigidTransform::from_row_major(&matrix)?,
        })
    }

    /// The matrix, exactly as given.
    pub fn matrix(&self) -> &RowMajor4x4 {
        &self.matrix
    }

    /// The transform, for computation.
    pub fn transform(&self) -> RigidTransform {
        self.transform
    }
}

impl From<RigidTransform> for PoseMatrix {
    fn from(transform: RigidTransform) -> Self {
        Self {
            matrix: transform.to_row_major(),
            transform,
        }
    }
}

impl Serialize for PoseMatrix {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        self.matrix.serialize(serializer)
    }
}

impl<'de> Deserialize<'de> for PoseMatrix {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        PoseMatrix::new(RowMajor4x4::deserialize(deserializer)?).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> RigidTransform {
        RigidTransform::from_rotation_vector(DVec3::new(0.3, -0.2, 1.1), DVec3::new(1.0, -2.0, 0.5))
    }

    #[test]
    fn inverse_cancels() {
        let a_from_b = sample();
        let identity = a_from_b.compose(&a_from_b.inverse());
        assert!(identity.rotation_angle_rad() < 1e-12);
        assert!(identity.translation_m.length() < 1e-12);
    }

    #[test]
    fn row_major_round_trip_and_point_mapping() {
        let t = sample();
        let m = t.to_row_major();
        let back = RigidTransform::from_row_major(&m).unwrap();
        let (angle, dist) = t.distance_to(&back);
        assert!(angle < 1e-12 && dist < 1e-12);
        let p = DVec3::new(3.0, 4.0, -5.0);
        let by_matrix = DVec3::new(
            m[0][0] * p.x + m[0][1] * p.y + m[0][2] * p.z + m[0][3],
            m[1][0] * p.x + m[1][1] * p.y + m[1][2] * p.z + m[1][3],
            m[2][0] * p.x + m[2][1] * p.y + m[2][2] * p.z + m[2][3],
        );
        assert!((by_matrix - t.transform_point(p)).length() < 1e-12);
    }

    #[test]
    fn rejects_non_rigid_matrices() {
        let mut m = sample().to_row_major();
        m[0][0] *= 1.1;
        assert!(matches!(
            RigidTransform::from_row_major(&m),
            Err(PoseError::NotRotation { .. })
        ));
        let mut m = sample().to_row_major();
        m[3][0] = 0.5;
        assert!(matches!(
            RigidTransform::from_row_major(&m),
            Err(PoseError::NotAffine { .. })
        ));
        let mut m = sample().to_row_major();
        m[1][3] = f64::NAN;
        assert_eq!(
            RigidTransform::from_row_major(&m),
            Err(PoseError::NotFinite { row: 1, col: 3 })
        );
    }

    #[test]
    fn pose_matrices_round_trip_exactly() {
        let m = sample().to_row_major();
        let text = serde_json::to_string(&PoseMatrix::new(m).unwrap()).unwrap();
        let back: PoseMatrix = serde_json::from_str(&text).unwrap();
        assert_eq!(back.matrix(), &m, "bit for bit");
        let mut bent = m;
        bent[0][1] += 0.1;
        assert!(
            serde_json::from_str::<PoseMatrix>(&serde_json::to_string(&bent).unwrap()).is_err()
        );
    }

    #[test]
    fn compose_matches_matrix_product() {
        let a = sample();
        let b = RigidTransform::from_rotation_vector(
            DVec3::new(-0.5, 0.1, 0.2),
            DVec3::new(0.0, 1.0, 2.0),
        );
        let by_matrix = a.to_mat4() * b.to_mat4();
        let composed = (a * b).to_mat4();
        assert!(by_matrix.abs_diff_eq(composed, 1e-12));
    }
}
