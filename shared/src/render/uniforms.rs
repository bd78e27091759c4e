//! The WGSL uniform structs as `#[repr(C)]` [`Pod`] types, byte for byte as WGSL lays them out in
//! the uniform address space (vectors of 2 aligned to 8, of 3 and 4 and arrays to 16, struct
//! sizes rounded up to 16), with the padding written out. Matrices are column-major
//! (`glam::Mat4::to_cols_array_2d`), as WGSL's `mat4x4<f32>`. A test compares every field's
//! offset with naga's layout of the shader sources.
//!
//! Field names are the WGSL member names, so the two read alike.

use bytemuck::{Pod, Zeroable};
use glam::DMat4;

use super::clip::NormalizedWindow;
use crate::camera::{CameraModel, Distortion, MIN_PROJECTION_DEPTH};
use crate::pose::RigidTransform;

/// `View` (group 0, binding 0 of every shader but `camera_depth`): per eye.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct ViewUniform {
    /// The view-projection: lidar frame → clip space of this eye, in the caller's convention
    /// ([`super::ClipConvention`]).
    pub clip_from_lidar: [[f32; 4]; 4],
}

impl ViewUniform {
    /// From a view-projection in f64 (rounded to f32 once, here).
    pub fn new(clip_from_lidar: DMat4) -> Self {
        Self {
            clip_from_lidar: clip_from_lidar.as_mat4().to_cols_array_2d(),
        }
    }
}

/// The value of `Projection.distortion_model` for each [`Distortion`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum DistortionModelCode {
    /// [`Distortion::None`].
    None = 0,
    /// [`Distortion::PlumbBob`].
    PlumbBob = 1,
    /// [`Distortion::RationalPolynomial`].
    RationalPolynomial = 2,
    /// [`Distortion::Equidistant`].
    Equidistant = 3,
}

impl DistortionModelCode {
    /// The code of a distortion model.
    pub fn of(distortion: &Distortion) -> Self {
        match distortion {
            Distortion::None => Self::None,
            Distortion::PlumbBob { .. } => Self::PlumbBob,
            Distortion::RationalPolynomial { .. } => Self::RationalPolynomial,
            Distortion::Equidistant { .. } => Self::Equidistant,
        }
    }
}

/// The occlusion test's tolerance: a surface point is hidden from the camera when its camera z
/// exceeds the depth map's by more than `constant_m + per_m · z`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OcclusionBias {
    /// Absorbs the f32 rounding of depths and positions, metres.
    pub constant_m: f64,
    /// Absorbs the depth change across one depth-map texel on slanted surfaces, which grows with
    /// distance (metres per metre of depth).
    pub per_m: f64,
}

impl Default for OcclusionBias {
    /// 5 cm + 1 % of the depth: far below the gap between a pole and the wall behind it, well above
    /// a texel's depth step on surfaces up to about 60° from facing the camera at a texel of
    /// 2 mrad.
    fn default() -> Self {
        Self {
            constant_m: 0.05,
            per_m: 0.01,
        }
    }
}

impl OcclusionBias {
    /// The tolerance at camera depth `depth_m`, metres.
    pub fn at_depth_m(&self, depth_m: f64) -> f64 {
        self.constant_m + self.per_m * depth_m
    }
}

/// `Projection` (group 1, binding 0 of `projection.wgsl`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct ProjectionUniform {
    /// Lidar frame → camera optical frame.
    pub camera_from_lidar: [[f32; 4]; 4],
    /// `fx, fy`, pixels.
    pub focal_length_px: [f32; 2],
    /// `cx, cy`, pixels.
    pub principal_point_px: [f32; 2],
    /// Image width, height in pixels.
    pub image_size_px: [f32; 2],
    /// [`DistortionModelCode`] as `u32`.
    pub distortion_model: u32,
    /// WGSL aligns the following array to 16 bytes.
    pub _padding0: u32,
    /// ROS `CameraInfo.D` in its order, zero-filled to eight.
    pub distortion_coefficients: [[f32; 4]; 2],
    /// [`CameraModel::max_valid_radius`] squared, clamped to `f32::MAX` (no overflow in the
    /// shader, and an infinite radius stays "no limit").
    pub max_valid_radius_squared: f32,
    /// [`MIN_PROJECTION_DEPTH`], metres.
    pub min_depth_m: f32,
    /// [`OcclusionBias::constant_m`].
    pub occlusion_bias_m: f32,
    /// [`OcclusionBias::per_m`].
    pub occlusion_bias_per_m: f32,
    /// The depth map's [`NormalizedWindow::min`].
    pub depth_window_min: [f32; 2],
    /// The depth map's [`NormalizedWindow::max`].
    pub depth_window_max: [f32; 2],
    /// RGBA (0..1) of surface the camera does not see.
    pub unseen_color: [f32; 4],
}

impl ProjectionUniform {
    /// The uniform for projecting `camera`'s image through `camera_from_lidar`, with a depth map
    /// that covers `depth_window`.
    pub fn new(
        camera: &CameraModel,
        camera_from_lidar: &RigidTransform,
        depth_window: &NormalizedWindow,
        occlusion_bias: OcclusionBias,
        unseen_color: [f32; 4],
    ) -> Self {
        let mut coefficients = [0.0_f32; 8];
        for (slot, value) in coefficients
            .iter_mut()
            .zip(camera.distortion.coefficients())
        {
            *slot = value as f32;
        }
        let max_valid_radius = camera.max_valid_radius();
        // NaN (non-finite coefficients) must reject every point, as in `CameraModel::project`;
        // -1 does that without relying on NaN surviving the trip to a GPU.
        let max_valid_radius_squared = if max_valid_radius.is_nan() {
            -1.0
        } else {
            (max_valid_radius * max_valid_radius).min(f64::from(f32::MAX)) as f32
        };
        Self {
            camera_from_lidar: camera_from_lidar.to_mat4().as_mat4().to_cols_array_2d(),
            focal_length_px: [camera.fx as f32, camera.fy as f32],
            principal_point_px: [camera.cx as f32, camera.cy as f32],
            image_size_px: [camera.width as f32, camera.height as f32],
            distortion_model: DistortionModelCode::of(&camera.distortion) as u32,
            _padding0: 0,
            distortion_coefficients: [
                [
                    coefficients[0],
                    coefficients[1],
                    coefficients[2],
                    coefficients[3],
                ],
                [
                    coefficients[4],
                    coefficients[5],
                    coefficients[6],
                    coefficients[7],
                ],
            ],
            max_valid_radius_squared,
            min_depth_m: MIN_PROJECTION_DEPTH as f32,
            occlusion_bias_m: occlusion_bias.constant_m as f32,
            occlusion_bias_per_m: occlusion_bias.per_m as f32,
            depth_window_min: depth_window.min.as_vec2().to_array(),
            depth_window_max: depth_window.max.as_vec2().to_array(),
            unseen_color,
        }
    }
}

/// `CameraDepth` (group 0, binding 0 of `camera_depth.wgsl`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct CameraDepthUniform {
    /// Pinhole projection of the depth window ([`NormalizedWindow::clip_from_camera`]) composed
    /// with `camera_from_lidar`.
    pub clip_from_lidar: [[f32; 4]; 4],
    /// Lidar frame → camera optical frame.
    pub camera_from_lidar: [[f32; 4]; 4],
}

impl CameraDepthUniform {
    /// The depth pass for `camera_from_lidar`, over `window`, in `convention`, between
    /// `near_m` and `far_m` (camera z).
    pub fn new(
        camera_from_lidar: &RigidTransform,
        window: &NormalizedWindow,
        near_m: f64,
        far_m: f64,
        convention: super::ClipConvention,
    ) -> Self {
        let camera_from_lidar = camera_from_lidar.to_mat4();
        let clip_from_lidar =
            window.clip_from_camera(near_m, far_m, convention) * camera_from_lidar;
        Self {
            clip_from_lidar: clip_from_lidar.as_mat4().to_cols_array_2d(),
            camera_from_lidar: camera_from_lidar.as_mat4().to_cols_array_2d(),
        }
    }
}

/// What `points.wgsl` colours points by.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum PointColorMode {
    /// Distance from the lidar origin, metres.
    Range = 0,
    /// The point's intensity as the cloud stores it.
    Intensity = 1,
}

/// `Points` (group 1, binding 0 of `points.wgsl`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct PointsUniform {
    /// Render target width, height in pixels.
    pub viewport_size_px: [f32; 2],
    /// Edge of each point's square, pixels.
    pub point_size_px: f32,
    /// [`PointColorMode`] as `u32`.
    pub color_mode: u32,
    /// The colour ramp's start (metres or intensity).
    pub ramp_min: f32,
    /// The colour ramp's end.
    pub ramp_max: f32,
    /// Alpha of every point.
    pub opacity: f32,
    /// WGSL rounds the struct up to 16 bytes.
    pub _padding: f32,
}

/// `Panel` (group 1, binding 0 of `panel.wgsl`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct PanelUniform {
    /// Multiplies the texture's RGBA.
    pub tint: [f32; 4],
}
