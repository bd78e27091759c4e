//! The projection shader (`projection.wgsl`) on the CPU, in f64, for tests of the GPU paths.
//!
//! [`ProjectionReference::shade`] decides for one surface point what the shader decides for its
//! fragment: behind the camera, beyond the valid radius, off the image, occluded, or textured at
//! which pixel. It projects through [`CameraModel::project`] and
//! [`CameraModel::contains_pixel`], so the shader's copy of the camera math is checked against
//! the one definition the rest of xrcal uses. Occlusion is decided exactly, by casting the ray
//! from the camera centre through the mesh; the shader uses a depth map of finite resolution, so
//! the two may differ by about a depth-map texel at shadow edges.
//!
//! [`render_reference`] ray-traces a whole picture from a pinhole viewer. It tests every triangle
//! per ray (no acceleration structure): meant for test scenes of a few hundred triangles.

use glam::{DVec2, DVec3};
use image::RgbaImage;

use super::uniforms::OcclusionBias;
use crate::camera::{CameraModel, MIN_PROJECTION_DEPTH};
use crate::mesh::SurfaceMesh;
use crate::pose::RigidTransform;

/// Why the camera image does not reach a surface point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UnseenReason {
    /// Camera z at or below [`MIN_PROJECTION_DEPTH`].
    BehindCamera,
    /// Beyond [`CameraModel::max_valid_radius`], where the distortion folds.
    OutsideValidRadius,
    /// Projects off the image.
    OutsideImage,
    /// Another surface is nearer to the camera along the same ray.
    Occluded,
}

/// What the projection shader shows on a surface point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SurfaceShade {
    /// The image at this pixel (origin at the centre of the top-left pixel).
    Textured {
        /// Where the point lands on the camera image.
        pixel: DVec2,
    },
    /// The unseen colour.
    Unseen(UnseenReason),
}

/// The projection of one camera's image onto a mesh.
#[derive(Debug, Clone, Copy)]
pub struct ProjectionReference<'a> {
    /// The camera whose image is projected.
    pub camera: &'a CameraModel,
    /// Lidar frame → camera optical frame.
    pub camera_from_lidar: RigidTransform,
    /// The occlusion tolerance, as given to the shader.
    pub occlusion_bias: OcclusionBias,
    /// The surface, lidar frame: what is projected onto and what occludes.
    pub mesh: &'a SurfaceMesh,
}

impl ProjectionReference<'_> {
    /// What the shader shows at `point_in_lidar_m`, a point on the mesh.
    pub fn shade(&self, point_in_lidar_m: DVec3) -> SurfaceShade {
        let point_in_camera_m = self.camera_from_lidar.transform_point(point_in_lidar_m);
        let Some(pixel) = self.camera.project(point_in_camera_m) else {
            let is_in_front = point_in_camera_m.z > MIN_PROJECTION_DEPTH;
            return SurfaceShade::Unseen(if is_in_front {
                UnseenReason::OutsideValidRadius
            } else {
                UnseenReason::BehindCamera
            });
        };
        if !self.camera.contains_pixel(pixel) {
            return SurfaceShade::Unseen(UnseenReason::OutsideImage);
        }
        let is_occluded =
            self.nearest_surface_depth_m(point_in_lidar_m)
                .is_some_and(|nearest_depth_m| {
                    point_in_camera_m.z
                        > nearest_depth_m + self.occlusion_bias.at_depth_m(point_in_camera_m.z)
                });
        if is_occluded {
            SurfaceShade::Unseen(UnseenReason::Occluded)
        } else {
            SurfaceShade::Textured { pixel }
        }
    }

    /// Camera z of the nearest surface on the ray from the camera centre towards
    /// `point_in_lidar_m` (what the depth map holds), `None` when the ray hits nothing.
    pub fn nearest_surface_depth_m(&self, point_in_lidar_m: DVec3) -> Option<f64> {
        let lidar_from_camera = self.camera_from_lidar.inverse();
        let camera_centre_in_lidar_m = lidar_from_camera.translation_m;
        let ray_in_lidar = point_in_lidar_m - camera_centre_in_lidar_m;
        let hit_distance = self.mesh.ray_hit(camera_centre_in_lidar_m, ray_in_lidar)?;
        let hit_in_lidar_m = camera_centre_in_lidar_m + ray_in_lidar * hit_distance;
        Some(self.camera_from_lidar.transform_point(hit_in_lidar_m).z)
    }
}

/// A pinhole viewer looking at the scene (the reference's stand-in for an eye).
#[derive(Debug, Clone, Copy)]
pub struct ReferenceViewer<'a> {
    /// Intrinsics and picture size; the distortion is ignored (a GPU render is a pinhole).
    pub camera: &'a CameraModel,
    /// Lidar frame → viewer optical frame.
    pub viewer_from_lidar: RigidTransform,
    /// Surfaces nearer than this (viewer z, metres) are clipped, as by a near plane.
    pub near_m: f64,
    /// Surfaces farther than this are clipped, as by a far plane.
    pub far_m: f64,
}

/// One pixel of a reference picture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReferencePixel {
    /// The ray through the pixel centre hits no surface.
    Background,
    /// The ray hits the surface at a point the projection shades so.
    Surface {
        /// The hit, lidar frame.
        point_in_lidar_m: DVec3,
        /// What the projection shows there.
        shade: SurfaceShade,
    },
}

/// Ray-traces the projection as `viewer` sees it: per pixel centre (row-major, row 0 at the top),
/// the nearest surface point and its [`SurfaceShade`].
pub fn render_reference(
    viewer: &ReferenceViewer<'_>,
    projection: &ProjectionReference<'_>,
) -> Vec<ReferencePixel> {
    let lidar_from_viewer = viewer.viewer_from_lidar.inverse();
    let viewer_centre_in_lidar_m = lidar_from_viewer.translation_m;
    let (width, height) = (viewer.camera.width, viewer.camera.height);
    let mut pixels = Vec::with_capacity(width as usize * height as usize);
    for row in 0..height {
        for column in 0..width {
            // Unnormalized, z = 1: the hit parameter is then the viewer z of the hit.
            let ray_in_viewer = DVec3::new(
                (f64::from(column) - viewer.camera.cx) / viewer.camera.fx,
                (f64::from(row) - viewer.camera.cy) / viewer.camera.fy,
                1.0,
            );
            let ray_in_lidar = lidar_from_viewer.transform_vector(ray_in_viewer);
            let hit = projection.mesh.ray_hit_within(
                viewer_centre_in_lidar_m,
                ray_in_lidar,
                viewer.near_m,
                viewer.far_m,
            );
            pixels.push(match hit {
                None => ReferencePixel::Background,
                Some(viewer_z_m) => {
                    let point_in_lidar_m = viewer_centre_in_lidar_m + ray_in_lidar * viewer_z_m;
                    ReferencePixel::Surface {
                        point_in_lidar_m,
                        shade: projection.shade(point_in_lidar_m),
                    }
                }
            });
        }
    }
    pixels
}

/// The colour of a reference pixel, RGBA in 0..1: the image sampled as the shader's linear,
/// clamp-to-edge sampler does ([`sample_bilinear`]), or the given unseen or background colour.
pub fn reference_color(
    pixel: &ReferencePixel,
    image: &RgbaImage,
    unseen_color: [f32; 4],
    background_color: [f32; 4],
) -> [f32; 4] {
    match pixel {
        ReferencePixel::Background => background_color,
        ReferencePixel::Surface {
            shade: SurfaceShade::Unseen(_),
            ..
        } => unseen_color,
        ReferencePixel::Surface {
            shade: SurfaceShade::Textured { pixel },
            ..
        } => sample_bilinear(image, *pixel),
    }
}

/// Bilinear sample of an 8-bit RGBA image at `pixel` (origin at the centre of the top-left
/// pixel), clamped to the edge, RGBA in 0..1: what a linear sampler returns at
/// `uv = (pixel + 0.5) / size`. An empty image gives transparent black.
pub fn sample_bilinear(image: &RgbaImage, pixel: DVec2) -> [f32; 4] {
    let (width, height) = image.dimensions();
    if width == 0 || height == 0 {
        return [0.0; 4];
    }
    let max_column = f64::from(width - 1);
    let max_row = f64::from(height - 1);
    let column_floor = pixel.x.floor();
    let row_floor = pixel.y.floor();
    let (column_weight, row_weight) = (pixel.x - column_floor, pixel.y - row_floor);
    let texel = |column: f64, row: f64| {
        let column = column.clamp(0.0, max_column) as u32;
        let row = row.clamp(0.0, max_row) as u32;
        image.get_pixel(column, row).0.map(f64::from)
    };
    let top_left = texel(column_floor, row_floor);
    let top_right = texel(column_floor + 1.0, row_floor);
    let bottom_left = texel(column_floor, row_floor + 1.0);
    let bottom_right = texel(column_floor + 1.0, row_floor + 1.0);
    let mut color = [0.0_f32; 4];
    for (channel, value) in color.iter_mut().enumerate() {
        let top = top_left[channel] + (top_right[channel] - top_left[channel]) * column_weight;
        let bottom =
            bottom_left[channel] + (bottom_right[channel] - bottom_left[channel]) * column_weight;
        *value = ((top + (bottom - top) * row_weight) / 255.0) as f32;
    }
    color
}
