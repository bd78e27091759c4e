//! Pinhole projection matrices into clip space, for either convention, and the window of
//! normalized image coordinates a camera's depth map covers.
//!
//! The shaders take every clip-space matrix from a uniform and never adjust coordinates
//! themselves, so the convention is decided here, by the caller: wgpu (native pictures, tests)
//! and WebGL2/WebXR (the browser) differ in depth range and in which row of a render target
//! normalized device coordinate (NDC) `y = +1` lands on.

use glam::{DMat4, DVec2, DVec4};

use crate::camera::CameraModel;

/// Where NDC lands in the render target.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClipConvention {
    /// wgpu (WebGPU, Vulkan as wgpu exposes it): NDC `z ∈ [0, 1]`; NDC `y = +1` is row 0 of the
    /// target, which is both the top of a window and the first row of a texture. Image row 0
    /// (the top) goes to target row 0.
    Wgpu,
    /// WebGL rendering into a texture that is read back by row (`texelFetch`, `readPixels`):
    /// NDC `z ∈ [−1, 1]`, NDC `y = −1` is texture row 0, so the image's top goes to `y = −1` and
    /// image row `v` is texture row `v`.
    GlTexture,
    /// WebGL rendering to the canvas: NDC `z ∈ [−1, 1]`, the image's top at NDC `y = +1`, the top
    /// of the canvas (WebXR's `XRView.projectionMatrix` follows this convention).
    GlCanvas,
}

/// An axis-aligned window of undistorted normalized image coordinates `(x/z, y/z)` in a camera's
/// optical frame (x right, y down, z forward): what a pinhole render of that camera covers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormalizedWindow {
    /// Smallest `(x/z, y/z)` (the left and top edges).
    pub min: DVec2,
    /// Largest `(x/z, y/z)` (the right and bottom edges).
    pub max: DVec2,
}

/// The widest half-angle [`NormalizedWindow::covering_image`] reaches, in `x/z` or `y/z`
/// (`tan 80°`): a pinhole render cannot reach 90°, and a fisheye's rim would stretch the depth
/// map's texels without bound.
pub const MAX_WINDOW_NORMALIZED: f64 = 5.671_281_819_617_709;

/// Samples per image edge that [`NormalizedWindow::covering_image`] unprojects.
const EDGE_SAMPLES: u32 = 64;

impl NormalizedWindow {
    /// The window an undistorted pinhole with `camera`'s intrinsics sees: the outer edges of the
    /// image's pixels (`u ∈ [−0.5, width − 0.5]`), ignoring the distortion. Use it for a viewer
    /// camera whose rendered pixels should land exactly where `camera` puts them.
    pub fn of_pinhole_image(camera: &CameraModel) -> Self {
        let edge = |pixel: DVec2| {
            DVec2::new(
                (pixel.x - camera.cx) / camera.fx,
                (pixel.y - camera.cy) / camera.fy,
            )
        };
        Self {
            min: edge(DVec2::splat(-0.5)),
            max: edge(DVec2::new(
                f64::from(camera.width) - 0.5,
                f64::from(camera.height) - 0.5,
            )),
        }
    }

    /// A window that holds the undistorted image of every pixel of `camera`'s image, so every
    /// surface point the projection shader may texture has a depth-map texel: the bounding box of
    /// the unprojected image border (64 samples per edge) widened by `margin` (relative to the
    /// window's size, e.g. 0.02), clamped to ±[`MAX_WINDOW_NORMALIZED`]. Border pixels that do
    /// not unproject (beyond the valid radius) are skipped; when none does, the pinhole window.
    pub fn covering_image(camera: &CameraModel, margin: f64) -> Self {
        let (width, height) = (f64::from(camera.width), f64::from(camera.height));
        let mut min = DVec2::splat(f64::INFINITY);
        let mut max = DVec2::splat(f64::NEG_INFINITY);
        for i in 0..=EDGE_SAMPLES {
            let t = f64::from(i) / f64::from(EDGE_SAMPLES);
            let (u, v) = (-0.5 + t * width, -0.5 + t * height);
            let border = [
                DVec2::new(u, -0.5),
                DVec2::new(u, height - 0.5),
                DVec2::new(-0.5, v),
                DVec2::new(width - 0.5, v),
            ];
            for pixel in border {
                if let Some(ray) = camera.unproject(pixel) {
                    let normalized = DVec2::new(ray.x / ray.z, ray.y / ray.z);
                    min = min.min(normalized);
                    max = max.max(normalized);
                }
            }
        }
        let has_area = min.x < max.x && min.y < max.y;
        if !has_area {
            return Self::of_pinhole_image(camera);
        }
        let pad = (max - min) * margin.max(0.0);
        let limit = DVec2::splat(MAX_WINDOW_NORMALIZED);
        Self {
            min: (min - pad).max(-limit),
            max: (max + pad).min(limit),
        }
    }

    /// `clip_from_camera` for a pinhole render of this window (camera optical frame in, clip out):
    /// `x/z = min.x` lands on the left edge, `y/z = min.y` on the image's top as `convention`
    /// places it, `z = near_m` on the near and `z = far_m` on the far plane. `clip.w` is the
    /// camera z. Needs `0 < near_m < far_m`.
    pub fn clip_from_camera(&self, near_m: f64, far_m: f64, convention: ClipConvention) -> DMat4 {
        let size = self.max - self.min;
        let centre_sum = self.max + self.min;
        // NDC x = (2 x/z − (min.x + max.x)) / (max.x − min.x), and likewise y, times w = z.
        let x_row = DVec4::new(2.0 / size.x, 0.0, -centre_sum.x / size.x, 0.0);
        let y_down_row = DVec4::new(0.0, 2.0 / size.y, -centre_sum.y / size.y, 0.0);
        let y_row = match convention {
            // Image top (min y) to NDC y = +1.
            ClipConvention::Wgpu | ClipConvention::GlCanvas => -y_down_row,
            // Image top to NDC y = −1, texture row 0.
            ClipConvention::GlTexture => y_down_row,
        };
        let depth_span = far_m - near_m;
        let z_row = match convention {
            // NDC z = far (z − near) / ((far − near) z): 0 at near, 1 at far.
            ClipConvention::Wgpu => {
                DVec4::new(0.0, 0.0, far_m / depth_span, -far_m * near_m / depth_span)
            }
            // NDC z = ((far + near) z − 2 far near) / ((far − near) z): −1 at near, 1 at far.
            ClipConvention::GlTexture | ClipConvention::GlCanvas => DVec4::new(
                0.0,
                0.0,
                (far_m + near_m) / depth_span,
                -2.0 * far_m * near_m / depth_span,
            ),
        };
        let w_row = DVec4::new(0.0, 0.0, 1.0, 0.0);
        DMat4::from_cols(x_row, y_row, z_row, w_row).transpose()
    }
}
