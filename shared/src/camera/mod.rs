//! Camera models: a pinhole with the distortion models of ROS `CameraInfo`.
//!
//! Coordinates: the camera optical frame (x right, y down, z forward); pixels `(u, v)` with the
//! origin at the centre of the top-left pixel, as OpenCV and ROS use them:
//! `u = fx · x_distorted + cx` where `(x_distorted, y_distorted)` is the distorted image of the
//! normalized point `(x/z, y/z)`.
//!
//! - [`CameraModel::from_camera_info`] builds a model from ROS `CameraInfo` fields, with checks.
//! - [`CameraModel::project`] / [`CameraModel::project_with_jacobian`] map camera-frame points to
//!   pixels; [`CameraModel::unproject`] maps pixels to unit rays.
//! - [`Distortion::distort`] / [`Distortion::undistort`] work in normalized coordinates, and
//!   [`Distortion::max_valid_radius`] bounds where the distortion polynomial is one-to-one: points
//!   beyond it are not projected at all, instead of folding back into the image as ghosts.

mod camera_info;
mod distortion;
#[cfg(test)]
mod tests;

use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

pub use camera_info::CameraModelError;

/// Points with `z` at or below this (in the point's units, metres for lidar points) are not
/// projected: they are behind the camera, or so close to its plane that `x/z` is meaningless.
pub const MIN_PROJECTION_DEPTH: f64 = 1e-9;

/// Lens distortion, as named by ROS `CameraInfo.distortion_model`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "snake_case")]
pub enum Distortion {
    /// An ideal pinhole (also what `plumb_bob` with all-zero coefficients means).
    None,
    /// `plumb_bob`: OpenCV's radial-tangential model, `D = [k1, k2, p1, p2, k3]`:
    /// with `s = x² + y²` and `R = 1 + k1 s + k2 s² + k3 s³`,
    /// `x_d = x R + 2 p1 x y + p2 (s + 2x²)`, `y_d = y R + p1 (s + 2y²) + 2 p2 x y`.
    PlumbBob {
        /// Radial coefficient of `r²`.
        k1: f64,
        /// Radial coefficient of `r⁴`.
        k2: f64,
        /// First tangential coefficient.
        p1: f64,
        /// Second tangential coefficient.
        p2: f64,
        /// Radial coefficient of `r⁶`.
        k3: f64,
    },
    /// `rational_polynomial`: OpenCV's 8-coefficient model, `D = [k1, k2, p1, p2, k3, k4, k5, k6]`:
    /// as `plumb_bob` with `R = (1 + k1 s + k2 s² + k3 s³) / (1 + k4 s + k5 s² + k6 s³)`.
    RationalPolynomial {
        /// Numerator coefficient of `r²`.
        k1: f64,
        /// Numerator coefficient of `r⁴`.
        k2: f64,
        /// First tangential coefficient.
        p1: f64,
        /// Second tangential coefficient.
        p2: f64,
        /// Numerator coefficient of `r⁶`.
        k3: f64,
        /// Denominator coefficient of `r²`.
        k4: f64,
        /// Denominator coefficient of `r⁴`.
        k5: f64,
        /// Denominator coefficient of `r⁶`.
        k6: f64,
    },
    /// `equidistant`: OpenCV's fisheye (Kannala–Brandt) model, `D = [k1, k2, k3, k4]`:
    /// with `θ = atan(r)`, `θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)` and
    /// `(x_d, y_d) = (θ_d / r) (x, y)`. Only points in front of the camera (`z > 0`) are modelled.
    Equidistant {
        /// Coefficient of `θ²`.
        k1: f64,
        /// Coefficient of `θ⁴`.
        k2: f64,
        /// Coefficient of `θ⁶`.
        k3: f64,
        /// Coefficient of `θ⁸`.
        k4: f64,
    },
}

/// Intrinsics of one camera: image size, pinhole matrix and distortion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraModel {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along x, in pixels.
    pub fx: f64,
    /// Focal length along y, in pixels.
    pub fy: f64,
    /// Principal point x, in pixels.
    pub cx: f64,
    /// Principal point y, in pixels.
    pub cy: f64,
    /// Lens distortion.
    pub distortion: Distortion,
}

impl CameraModel {
    /// An undistorted pinhole camera.
    pub fn pinhole(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
            distortion: Distortion::None,
        }
    }

    /// [`Distortion::distort`] of this camera's distortion: undistorted normalized coordinates
    /// `(x/z, y/z)` to distorted ones, with no validity check.
    #[inline]
    pub fn distort(&self, normalized: DVec2) -> DVec2 {
        self.distortion.distort(normalized)
    }

    /// [`Distortion::distort_with_jacobian`]: the distorted coordinates and
    /// `jacobian[i][j] = ∂distorted_i / ∂normalized_j`.
    #[inline]
    pub fn distort_with_jacobian(&self, normalized: DVec2) -> (DVec2, [[f64; 2]; 2]) {
        self.distortion.distort_with_jacobian(normalized)
    }

    /// [`Distortion::undistort`]: distorted normalized coordinates to undistorted ones; `None` when
    /// the iteration does not converge or the solution lies beyond [`Self::max_valid_radius`].
    pub fn undistort(&self, distorted_normalized: DVec2) -> Option<DVec2> {
        self.distortion.undistort(distorted_normalized)
    }

    /// [`Distortion::max_valid_radius`]: the undistorted normalized radius beyond which points are
    /// not projected (memoized; cheap to call).
    #[inline]
    pub fn max_valid_radius(&self) -> f64 {
        self.distortion.max_valid_radius()
    }

    /// Projects a point in the camera optical frame to a pixel.
    ///
    /// `None` when `z <=` [`MIN_PROJECTION_DEPTH`] (behind or at the camera; also for
    /// `equidistant`, which is only modelled in front of the camera) or when the point lies beyond
    /// [`Self::max_valid_radius`], where the distortion polynomial folds back. The pixel may lie
    /// outside the image: check with [`Self::contains_pixel`].
    #[inline]
    pub fn project(&self, point_in_camera: DVec3) -> Option<DVec2> {
        let normalized = self.normalized_if_valid(point_in_camera)?;
        Some(self.pixel_from_distorted(self.distortion.distort(normalized)))
    }

    /// [`Self::project`] and its Jacobian `jacobian[i][j] = ∂(u, v)_i / ∂(x, y, z)_j` (row-major,
    /// two rows), for chaining with the Jacobian of a pose.
    #[inline]
    pub fn project_with_jacobian(&self, point_in_camera: DVec3) -> Option<(DVec2, [[f64; 3]; 2])> {
        let normalized = self.normalized_if_valid(point_in_camera)?;
        let (distorted, [[a, b], [c, d]]) = self.distortion.distort_with_jacobian(normalized);
        let inverse_z = 1.0 / point_in_camera.z;
        // ∂(x/z, y/z)/∂(x, y, z) = [[1/z, 0, −x/z²], [0, 1/z, −y/z²]];
        // ∂(u, v)/∂distorted = diag(fx, fy).
        let (du, dv) = (self.fx * inverse_z, self.fy * inverse_z);
        let jacobian = [
            [du * a, du * b, -du * (a * normalized.x + b * normalized.y)],
            [dv * c, dv * d, -dv * (c * normalized.x + d * normalized.y)],
        ];
        Some((self.pixel_from_distorted(distorted), jacobian))
    }

    /// The unit-length ray in the camera optical frame through a pixel (its `z` is positive).
    ///
    /// `None` when undistortion does not converge or lands beyond [`Self::max_valid_radius`] (no
    /// modelled ray reaches that pixel). Pixels outside the image are unprojected too.
    pub fn unproject(&self, pixel: DVec2) -> Option<DVec3> {
        let distorted = DVec2::new((pixel.x - self.cx) / self.fx, (pixel.y - self.cy) / self.fy);
        let normalized = self.distortion.undistort(distorted)?;
        normalized.extend(1.0).try_normalize()
    }

    /// True when the pixel lies on the image: `u ∈ [−0.5, width − 0.5)`, `v ∈ [−0.5, height − 0.5)`
    /// (pixel centres are at integers).
    pub fn contains_pixel(&self, pixel: DVec2) -> bool {
        (-0.5..f64::from(self.width) - 0.5).contains(&pixel.x)
            && (-0.5..f64::from(self.height) - 0.5).contains(&pixel.y)
    }

    /// The same camera for an image resized by `factor` (image pyramids: 0.5 per level).
    ///
    /// Pixel edges scale, not pixel centres: `cx' = (cx + 0.5) · factor − 0.5`; the size is rounded
    /// (at least 1). The distortion is unchanged (it acts on normalized coordinates). `factor`
    /// should be positive and finite.
    pub fn scaled(&self, factor: f64) -> CameraModel {
        debug_assert!(
            factor > 0.0 && factor.is_finite(),
            "scale factor {factor} must be positive and finite"
        );
        let scale_size = |size: u32| {
            (f64::from(size) * factor)
                .round()
                .clamp(1.0, f64::from(u32::MAX)) as u32
        };
        CameraModel {
            width: scale_size(self.width),
            height: scale_size(self.height),
            fx: self.fx * factor,
            fy: self.fy * factor,
            cx: (self.cx + 0.5) * factor - 0.5,
            cy: (self.cy + 0.5) * factor - 0.5,
            distortion: self.distortion,
        }
    }

    /// `(x/z, y/z)` when the point is in front of the camera and inside the valid radius.
    #[inline]
    fn normalized_if_valid(&self, point_in_camera: DVec3) -> Option<DVec2> {
        // Positive tests, so that NaN fails them and is rejected too.
        let is_in_front = point_in_camera.z > MIN_PROJECTION_DEPTH;
        if !is_in_front {
            return None;
        }
        let inverse_z = 1.0 / point_in_camera.z;
        let normalized = DVec2::new(point_in_camera.x * inverse_z, point_in_camera.y * inverse_z);
        let max_radius = self.distortion.max_valid_radius();
        let is_inside_valid_radius = normalized.length_squared() <= max_radius * max_radius;
        is_inside_valid_radius.then_some(normalized)
    }

    #[inline]
    fn pixel_from_distorted(&self, distorted: DVec2) -> DVec2 {
        DVec2::new(
            self.fx * distorted.x + self.cx,
            self.fy * distorted.y + self.cy,
        )
    }
}
