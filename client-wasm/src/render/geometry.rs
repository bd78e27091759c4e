//! Line and quad geometry the renderer draws besides the mesh (the paper's Fig. 1.4): the virtual
//! camera as a frustum with its image on the far plane, the lidar as a small model, anchors as
//! markers with their sight rays. Everything in the lidar frame, built on the CPU (a few hundred
//! vertices, rebuilt when the pose changes).

use glam::{DVec2, DVec3};
use xrcal_shared::camera::CameraModel;
use xrcal_shared::pose::RigidTransform;
use xrcal_shared::protocol::Anchor;

/// One vertex of `lines.wgsl`: position (lidar frame) and RGBA.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct LineVertex {
    /// Lidar frame, metres.
    pub position_m: [f32; 3],
    /// RGBA, 0..1.
    pub color: [f32; 4],
}

/// One vertex of `panel.wgsl`: position (lidar frame) and texture coordinate (0,0 top-left).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct QuadVertex {
    /// Lidar frame, metres.
    pub position_m: [f32; 3],
    /// Texture coordinate.
    pub uv: [f32; 2],
}

fn f32x3(v: DVec3) -> [f32; 3] {
    v.as_vec3().to_array()
}

/// Appends segment `a b` in `color`.
pub fn push_segment(lines: &mut Vec<LineVertex>, a: DVec3, b: DVec3, color: [f32; 4]) {
    lines.push(LineVertex {
        position_m: f32x3(a),
        color,
    });
    lines.push(LineVertex {
        position_m: f32x3(b),
        color,
    });
}

/// The image's corners (outer pixel edges, top-left first, clockwise) on the camera's plane at
/// depth `depth_m`, lidar frame. The lens's distortion is ignored here: the frustum is a picture
/// of the camera, not a measurement.
pub fn far_plane_corners(
    camera: &CameraModel,
    camera_from_lidar: &RigidTransform,
    depth_m: f64,
) -> [DVec3; 4] {
    let lidar_from_camera = camera_from_lidar.inverse();
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    let pixels = [
        DVec2::new(-0.5, -0.5),
        DVec2::new(w - 0.5, -0.5),
        DVec2::new(w - 0.5, h - 0.5),
        DVec2::new(-0.5, h - 0.5),
    ];
    pixels.map(|pixel| {
        let normalized = DVec2::new(
            (pixel.x - camera.cx) / camera.fx,
            (pixel.y - camera.cy) / camera.fy,
        );
        lidar_from_camera.transform_point(normalized.extend(1.0) * depth_m)
    })
}

/// The frustum: apex to the four corners and the far rectangle.
pub fn push_frustum(
    lines: &mut Vec<LineVertex>,
    camera: &CameraModel,
    camera_from_lidar: &RigidTransform,
    depth_m: f64,
    color: [f32; 4],
) {
    let apex = camera_from_lidar.inverse().translation_m;
    let corners = far_plane_corners(camera, camera_from_lidar, depth_m);
    for (i, corner) in corners.iter().enumerate() {
        push_segment(lines, apex, *corner, color);
        push_segment(lines, *corner, corners[(i + 1) % 4], color);
    }
}

/// Two triangles showing a texture on the quad `corners` (top-left first, clockwise): the camera
/// image on the frustum's far plane, the XR panel.
pub fn image_quad(corners: &[DVec3; 4]) -> [QuadVertex; 6] {
    let uv = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
    let vertex = |i: usize| QuadVertex {
        position_m: f32x3(corners[i]),
        uv: uv[i],
    };
    [
        vertex(0),
        vertex(1),
        vertex(2),
        vertex(0),
        vertex(2),
        vertex(3),
    ]
}

/// At most this many points go into the classic overlay (every k-th vertex beyond).
pub const MAX_OVERLAY_POINTS: usize = 60_000;

/// The classic overlay's points: each mesh vertex the camera sees at `camera_from_lidar`, as
/// `[u, v, 0, value]` in distorted image pixels (through the full camera model), `value` its range
/// from the lidar (metres) or its intensity.
pub fn overlay_points(
    vertices_m: &[[f32; 3]],
    intensities: &[f32],
    camera: &CameraModel,
    camera_from_lidar: &RigidTransform,
    by_intensity: bool,
) -> Vec<[f32; 4]> {
    let stride = vertices_m.len().div_ceil(MAX_OVERLAY_POINTS).max(1);
    let mut points = Vec::with_capacity(vertices_m.len() / stride + 1);
    for (i, vertex) in vertices_m.iter().enumerate().step_by(stride) {
        let point = DVec3::new(
            f64::from(vertex[0]),
            f64::from(vertex[1]),
            f64::from(vertex[2]),
        );
        let Some(pixel) = camera.project(camera_from_lidar.transform_point(point)) else {
            continue;
        };
        if !camera.contains_pixel(pixel) {
            continue;
        }
        let value = if by_intensity {
            intensities.get(i).copied().unwrap_or(0.0)
        } else {
            point.length() as f32
        };
        points.push([pixel.x as f32, pixel.y as f32, 0.0, value]);
    }
    points
}

/// The camera image's quad in its own pixel coordinates (the overlay's space).
pub fn pixel_quad(camera: &CameraModel) -> [QuadVertex; 6] {
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    image_quad(&[
        DVec3::new(-0.5, -0.5, 0.0),
        DVec3::new(w - 0.5, -0.5, 0.0),
        DVec3::new(w - 0.5, h - 0.5, 0.0),
        DVec3::new(-0.5, h - 0.5, 0.0),
    ])
}

/// The affine map from image pixels `(u, v, 0)` onto the quad `corners` (top-left first,
/// clockwise, as [`far_plane_corners`] gives them): the overlay drawn on the frustum's far plane.
pub fn frame_from_pixel(camera: &CameraModel, corners: &[DVec3; 4]) -> glam::DMat4 {
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    let along_u = (corners[1] - corners[0]) / w;
    let along_v = (corners[3] - corners[0]) / h;
    let origin = corners[0] + 0.5 * along_u + 0.5 * along_v;
    glam::DMat4::from_cols(
        along_u.extend(0.0),
        along_v.extend(0.0),
        DVec3::ZERO.extend(0.0),
        origin.extend(1.0),
    )
}

/// GL clip space from image pixels for a flat panel at the bottom-left of a canvas of `aspect`
/// (width / height), `width_fraction` of its width, in front of everything.
pub fn hud_clip_from_pixel(camera: &CameraModel, aspect: f64, width_fraction: f64) -> glam::DMat4 {
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    let ndc_width = 2.0 * width_fraction;
    let ndc_height = (ndc_width * aspect * h / w).min(1.9);
    let (left, bottom) = (-0.98, -0.98);
    let top = bottom + ndc_height;
    // x = left + (u + 0.5) / w · ndc_width, y = top − (v + 0.5) / h · ndc_height, z = −1.
    glam::DMat4::from_cols(
        glam::DVec4::new(ndc_width / w, 0.0, 0.0, 0.0),
        glam::DVec4::new(0.0, -ndc_height / h, 0.0, 0.0),
        glam::DVec4::ZERO,
        glam::DVec4::new(
            left + 0.5 * ndc_width / w,
            top - 0.5 * ndc_height / h,
            -1.0,
            1.0,
        ),
    )
}

/// The lidar as a small cylinder at its origin (z up): two rings and four struts.
pub fn push_lidar_model(lines: &mut Vec<LineVertex>, color: [f32; 4]) {
    let (radius_m, half_height_m, sides) = (0.08, 0.06, 16);
    let ring = |i: usize, z: f64| {
        let angle = std::f64::consts::TAU * i as f64 / sides as f64;
        DVec3::new(radius_m * angle.cos(), radius_m * angle.sin(), z)
    };
    for i in 0..sides {
        for z in [-half_height_m, half_height_m] {
            push_segment(lines, ring(i, z), ring(i + 1, z), color);
        }
        if i % 4 == 0 {
            push_segment(
                lines,
                ring(i, -half_height_m),
                ring(i, half_height_m),
                color,
            );
        }
    }
    // Its forward axis (lidar +x).
    push_segment(lines, DVec3::ZERO, DVec3::new(0.25, 0.0, 0.0), color);
}

/// Colour of an anchor by its residual: green within 1 px, yellow within 5 px, red beyond (and
/// for anchors the solver flagged).
pub fn anchor_color(residual_px: f64, is_outlier: bool) -> [f32; 4] {
    if is_outlier || residual_px > 5.0 {
        [1.0, 0.2, 0.2, 1.0]
    } else if residual_px > 1.0 {
        [1.0, 0.9, 0.1, 1.0]
    } else {
        [0.2, 1.0, 0.3, 1.0]
    }
}

/// An anchor: a cross at its point and its sight ray from the camera centre through it (a
/// little beyond), so the person sees which pixel ray is pinned where.
pub fn push_anchor(
    lines: &mut Vec<LineVertex>,
    anchor: &Anchor,
    camera_from_lidar: &RigidTransform,
    size_m: f64,
    color: [f32; 4],
) {
    let point = DVec3::from_array(anchor.point_in_lidar);
    for axis in [DVec3::X, DVec3::Y, DVec3::Z] {
        push_segment(lines, point - axis * size_m, point + axis * size_m, color);
    }
    let centre = camera_from_lidar.inverse().translation_m;
    let beyond = centre + (point - centre) * 1.1;
    let mut ray_color = color;
    ray_color[3] = 0.6;
    push_segment(lines, centre, beyond, ray_color);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_far_plane_corners_project_to_the_image_corners() {
        let camera = CameraModel::pinhole(640, 480, 500.0, 500.0, 319.5, 239.5);
        let pose = RigidTransform::from_rotation_vector(
            DVec3::new(0.1, -0.2, 0.05),
            DVec3::new(0.3, -0.1, 0.2),
        );
        let corners = far_plane_corners(&camera, &pose, 2.0);
        let pixel = camera
            .project(pose.transform_point(corners[2]))
            .expect("in front");
        assert!(
            (pixel - DVec2::new(639.5, 479.5)).length() < 1e-9,
            "{pixel}"
        );
        assert!((pose.transform_point(corners[0]).z - 2.0).abs() < 1e-12);
        let mut lines = Vec::new();
        push_frustum(&mut lines, &camera, &pose, 2.0, [1.0; 4]);
        assert_eq!(lines.len(), 16, "four edges to the apex, four around");
    }

    #[test]
    fn the_overlay_puts_a_point_at_its_projection_on_the_far_plane() {
        let camera = CameraModel::pinhole(640, 480, 500.0, 500.0, 319.5, 239.5);
        let pose = RigidTransform::from_rotation_vector(
            DVec3::new(0.1, -0.2, 0.05),
            DVec3::new(0.3, -0.1, 0.2),
        );
        let point = pose.inverse().transform_point(DVec3::new(1.0, -0.5, 6.0));
        let points = overlay_points(&[point.as_vec3().to_array()], &[0.7], &camera, &pose, true);
        assert_eq!(points.len(), 1);
        let [u, v, _, value] = points[0];
        assert!((value - 0.7).abs() < 1e-6);
        let pixel = camera
            .project(pose.transform_point(point))
            .expect("in front");
        assert!((f64::from(u) - pixel.x).abs() < 1e-3 && (f64::from(v) - pixel.y).abs() < 1e-3);
        // On the far plane, the overlay's point lies on the ray through the lidar point.
        let corners = far_plane_corners(&camera, &pose, 2.0);
        let on_plane =
            frame_from_pixel(&camera, &corners).transform_point3(DVec3::new(pixel.x, pixel.y, 0.0));
        let in_camera = pose.transform_point(on_plane);
        let ray = pose.transform_point(point);
        assert!((in_camera / in_camera.z - ray / ray.z).length() < 1e-9);
        // Behind the camera: nothing.
        let behind = pose.inverse().transform_point(DVec3::new(0.0, 0.0, -3.0));
        assert!(
            overlay_points(
                &[behind.as_vec3().to_array()],
                &[0.0],
                &camera,
                &pose,
                false
            )
            .is_empty()
        );
    }
}
