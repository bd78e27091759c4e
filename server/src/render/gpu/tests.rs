//! The projection shader on wgpu against its CPU reference (`xrcal_shared::render::reference`),
//! on a synthetic scene built to exercise every branch of the shader: a wall with a pole in front
//! of it, seen from a viewer beside the camera so that the pole's shadow (wall the camera cannot
//! see) is in the picture, as are wall beyond the image's edge and background.

use glam::{DMat3, DQuat, DVec2, DVec3};
use image::{Rgba, RgbaImage};
use xrcal_shared::camera::{CameraModel, Distortion};
use xrcal_shared::mesh::SurfaceMesh;
use xrcal_shared::pose::RigidTransform;
use xrcal_shared::render::reference::{
    ProjectionReference, ReferencePixel, ReferenceViewer, SurfaceShade, UnseenReason,
    reference_color, render_reference,
};
use xrcal_shared::render::{ClipConvention, NormalizedWindow, OcclusionBias};

use super::*;

const UNSEEN_COLOR: [f32; 4] = [1.0, 0.0, 1.0, 1.0];
const BACKGROUND_COLOR: [f32; 4] = [0.0, 0.0, 0.0, 1.0];
/// A pixel mismatches when a channel differs by more than this (of 255): bilinear weights are
/// quantized on GPUs (8 bits of sub-texel position on most, lavapipe included), which moves a
/// colour by up to ~1/256 of the step between neighbouring texels.
const CHANNEL_TOLERANCE: u8 = 6;

/// Lidar frame: x forward, y left, z up (metres).
fn wall_and_pole() -> SurfaceMesh {
    let mut mesh = SurfaceMesh {
        vertices_m: Vec::new(),
        vertex_intensities: Vec::new(),
        triangles: Vec::new(),
    };
    // The wall: x = 12 m, y ∈ [−20, 20], z ∈ [−4, 9], as a 10 × 5 grid of quads (a lidar mesh
    // has many triangles; the shader must not care where their edges are). Wider than either
    // camera sees, so some of it is off the image.
    let (columns, rows) = (10_u32, 5_u32);
    for row in 0..=rows {
        for column in 0..=columns {
            let y = -20.0 + 40.0 * column as f32 / columns as f32;
            let z = -4.0 + 13.0 * row as f32 / rows as f32;
            mesh.vertices_m.push([12.0, y, z]);
        }
    }
    let index = |column: u32, row: u32| row * (columns + 1) + column;
    for row in 0..rows {
        for column in 0..columns {
            let (a, b) = (index(column, row), index(column + 1, row));
            let (c, d) = (index(column + 1, row + 1), index(column, row + 1));
            mesh.triangles.push([a, b, c]);
            mesh.triangles.push([a, c, d]);
        }
    }
    // The pole: a 16-sided prism of radius 0.35 m at (7, 0.8), z ∈ [−4, 3.5].
    let sides = 16_u32;
    let base = mesh.vertices_m.len() as u32;
    for side in 0..sides {
        let angle = std::f32::consts::TAU * side as f32 / sides as f32;
        let (x, y) = (7.0 + 0.35 * angle.cos(), 0.8 + 0.35 * angle.sin());
        mesh.vertices_m.push([x, y, -4.0]);
        mesh.vertices_m.push([x, y, 3.5]);
    }
    for side in 0..sides {
        let next = (side + 1) % sides;
        let (bottom, top) = (base + 2 * side, base + 2 * side + 1);
        let (next_bottom, next_top) = (base + 2 * next, base + 2 * next + 1);
        mesh.triangles.push([bottom, next_bottom, next_top]);
        mesh.triangles.push([bottom, next_top, top]);
    }
    mesh.vertex_intensities = vec![0.0; mesh.vertices_m.len()];
    mesh
}

/// `optical_from_lidar` for an optical frame (x right, y down, z forward) at `centre_in_lidar_m`
/// looking at `target_in_lidar_m`, lidar z up.
fn looking_at(centre_in_lidar_m: DVec3, target_in_lidar_m: DVec3) -> RigidTransform {
    let forward = (target_in_lidar_m - centre_in_lidar_m)
        .try_normalize()
        .expect("distinct points");
    let right = forward
        .cross(DVec3::Z)
        .try_normalize()
        .expect("not looking straight up");
    let down = forward.cross(right);
    let lidar_from_optical_rotation = DMat3::from_cols(right, down, forward);
    let lidar_from_optical = RigidTransform::new(
        DQuat::from_mat3(&lidar_from_optical_rotation),
        centre_in_lidar_m,
    );
    lidar_from_optical.inverse()
}

/// 320 × 240, 8 × 6 blocks of 40 px, each its own colour, so a misplaced projection shows as a
/// wrong colour, not as a slightly different shade.
fn block_image() -> RgbaImage {
    RgbaImage::from_fn(320, 240, |u, v| {
        let (column, row) = (u / 40, v / 40);
        Rgba([
            (30 + column * 28) as u8,
            (40 + row * 40) as u8,
            (230 - (column + row) * 15) as u8,
            255,
        ])
    })
}

struct Comparison {
    num_pixels: usize,
    num_mismatched: usize,
    /// Pixels with every channel equal to the reference's (after rounding).
    num_exact: usize,
    max_channel_difference: u8,
    /// Pixels the reference shades so, and how many of them the GPU shows otherwise.
    num_occluded: usize,
    num_occluded_mismatched: usize,
    num_outside_image: usize,
    num_textured: usize,
    num_background: usize,
}

fn compare(
    picture: &RgbaImage,
    reference: &[ReferencePixel],
    camera_image: &RgbaImage,
) -> Comparison {
    let mut comparison = Comparison {
        num_pixels: reference.len(),
        num_mismatched: 0,
        num_exact: 0,
        max_channel_difference: 0,
        num_occluded: 0,
        num_occluded_mismatched: 0,
        num_outside_image: 0,
        num_textured: 0,
        num_background: 0,
    };
    for (gpu_pixel, reference_pixel) in picture.pixels().zip(reference) {
        let expected = reference_color(
            reference_pixel,
            camera_image,
            UNSEEN_COLOR,
            BACKGROUND_COLOR,
        )
        .map(|channel| (channel * 255.0).round().clamp(0.0, 255.0) as u8);
        let difference = gpu_pixel
            .0
            .iter()
            .zip(expected)
            .map(|(gpu, expected)| gpu.abs_diff(expected))
            .max()
            .unwrap_or(0);
        comparison.max_channel_difference = comparison.max_channel_difference.max(difference);
        comparison.num_exact += usize::from(difference == 0);
        let is_mismatched = difference > CHANNEL_TOLERANCE;
        comparison.num_mismatched += usize::from(is_mismatched);
        match reference_pixel {
            ReferencePixel::Background => comparison.num_background += 1,
            ReferencePixel::Surface { shade, .. } => match shade {
                SurfaceShade::Textured { .. } => comparison.num_textured += 1,
                SurfaceShade::Unseen(UnseenReason::Occluded) => {
                    comparison.num_occluded += 1;
                    comparison.num_occluded_mismatched += usize::from(is_mismatched);
                }
                SurfaceShade::Unseen(_) => comparison.num_outside_image += 1,
            },
        }
    }
    comparison
}

fn check_projection(distortion: Distortion, focal_length_px: f64) {
    let gpu = GpuContext::new_headless().unwrap_or_else(|error| {
        panic!("the wgpu projection test needs a GPU or lavapipe: {error}")
    });
    let info = gpu.adapter_info();
    eprintln!(
        "adapter: {} ({:?}, {:?})",
        info.name, info.backend, info.device_type
    );
    let renderer = ProjectionRenderer::new(&gpu).expect("pipelines build");

    let mesh = wall_and_pole();
    let camera_image = block_image();
    let camera = CameraModel {
        width: 320,
        height: 240,
        fx: focal_length_px,
        fy: focal_length_px,
        cx: 159.5,
        cy: 119.5,
        distortion,
    };
    // The camera a little right of the lidar, turned slightly left; the viewer 4 m to the left
    // and above, looking at the wall, so it sees wall the pole hides from the camera.
    let camera_from_lidar = looking_at(DVec3::new(0.2, -0.5, 0.3), DVec3::new(12.0, 0.5, 0.8));
    let viewer = CameraModel::pinhole(256, 192, 170.0, 170.0, 127.5, 95.5);
    let viewer_from_lidar = looking_at(DVec3::new(-2.0, 4.0, 2.0), DVec3::new(12.0, 0.0, 1.0));
    let (viewer_near_m, viewer_far_m) = (0.5, 100.0);
    let occlusion_bias = OcclusionBias::default();

    let scene = ProjectionScene {
        mesh: &mesh,
        camera: &camera,
        camera_image: &camera_image,
        camera_from_lidar,
        occlusion_bias,
        unseen_color: UNSEEN_COLOR,
        depth_map_size: [1024, 768],
        depth_window: NormalizedWindow::covering_image(&camera, 0.02),
        depth_range_m: [0.1, 200.0],
    };
    let clip_from_viewer = NormalizedWindow::of_pinhole_image(&viewer).clip_from_camera(
        viewer_near_m,
        viewer_far_m,
        ClipConvention::Wgpu,
    );
    let view = ProjectionView {
        width: viewer.width,
        height: viewer.height,
        clip_from_lidar: clip_from_viewer * viewer_from_lidar.to_mat4(),
        background_color: BACKGROUND_COLOR,
    };
    let rendered = renderer.render(&gpu, &scene, &view).expect("renders");

    let projection = ProjectionReference {
        camera: &camera,
        camera_from_lidar,
        occlusion_bias,
        mesh: &mesh,
    };
    let reference = render_reference(
        &ReferenceViewer {
            camera: &viewer,
            viewer_from_lidar,
            near_m: viewer_near_m,
            far_m: viewer_far_m,
        },
        &projection,
    );
    let comparison = compare(&rendered.picture, &reference, &camera_image);
    let mismatched_fraction = comparison.num_mismatched as f64 / comparison.num_pixels as f64;
    let occluded_mismatched_fraction =
        comparison.num_occluded_mismatched as f64 / comparison.num_occluded.max(1) as f64;
    eprintln!(
        "{distortion:?}: {} of {} pixels mismatch ({:.3} %), {} exact, max channel difference {}; \
         reference: {} textured, {} occluded ({} mismatch, {:.2} %), {} off the image, {} background",
        comparison.num_mismatched,
        comparison.num_pixels,
        100.0 * mismatched_fraction,
        comparison.num_exact,
        comparison.max_channel_difference,
        comparison.num_textured,
        comparison.num_occluded,
        comparison.num_occluded_mismatched,
        100.0 * occluded_mismatched_fraction,
        comparison.num_outside_image,
        comparison.num_background,
    );

    // The scene must exercise every branch, or the comparison proves little.
    write_pictures_if_asked(&distortion, &rendered.picture, &reference, &camera_image);

    assert!(
        comparison.num_textured > 15_000,
        "too little textured surface"
    );
    assert!(
        comparison.num_occluded > 500,
        "the pole's shadow is not in the picture"
    );
    assert!(
        comparison.num_outside_image > 500,
        "no wall beyond the image's edge"
    );
    assert!(comparison.num_background > 500, "no background");
    assert!(
        mismatched_fraction < 0.005,
        "{:.3} % of the pixels differ from the CPU reference by more than {CHANNEL_TOLERANCE}/255",
        100.0 * mismatched_fraction
    );
    assert!(
        occluded_mismatched_fraction < 0.02,
        "{:.2} % of the occluded pixels differ",
        100.0 * occluded_mismatched_fraction
    );

    check_depth_map(&rendered.camera_depth_m, &scene, &projection);
}

/// With `XRCAL_TEST_PICTURES_DIR` set, writes the wgpu picture and the reference there (for
/// looking at a failure; never into the working directory by default).
fn write_pictures_if_asked(
    distortion: &Distortion,
    picture: &RgbaImage,
    reference: &[ReferencePixel],
    camera_image: &RgbaImage,
) {
    let Some(dir) = std::env::var_os("XRCAL_TEST_PICTURES_DIR") else {
        return;
    };
    let dir = std::path::PathBuf::from(dir);
    let name = distortion.ros_model_name();
    let reference_picture = RgbaImage::from_fn(picture.width(), picture.height(), |column, row| {
        let pixel = &reference[(row * picture.width() + column) as usize];
        let color = reference_color(pixel, camera_image, UNSEEN_COLOR, BACKGROUND_COLOR);
        Rgba(color.map(|channel| (channel * 255.0).round() as u8))
    });
    picture
        .save(dir.join(format!("projection_{name}_wgpu.png")))
        .expect("writes the wgpu picture");
    reference_picture
        .save(dir.join(format!("projection_{name}_reference.png")))
        .expect("writes the reference picture");
}

/// The depth map against the reference's exact ray casts, at every 8th texel centre.
fn check_depth_map(
    camera_depth_m: &[f32],
    scene: &ProjectionScene<'_>,
    projection: &ProjectionReference<'_>,
) {
    let [width, height] = scene.depth_map_size;
    assert_eq!(camera_depth_m.len(), (width * height) as usize);
    let lidar_from_camera = scene.camera_from_lidar.inverse();
    let window = scene.depth_window;
    let (mut num_checked, mut num_mismatched, mut num_hits) = (0_usize, 0_usize, 0_usize);
    let mut max_error_m = 0.0_f64;
    for row in (0..height).step_by(8) {
        for column in (0..width).step_by(8) {
            let normalized = window.min
                + (window.max - window.min)
                    * DVec2::new(
                        (f64::from(column) + 0.5) / f64::from(width),
                        (f64::from(row) + 0.5) / f64::from(height),
                    );
            let point_in_lidar_m = lidar_from_camera.transform_point(normalized.extend(1.0));
            let expected_m = projection.nearest_surface_depth_m(point_in_lidar_m);
            let got_m = camera_depth_m[(row * width + column) as usize];
            num_checked += 1;
            let is_match = match expected_m {
                None => got_m == EMPTY_DEPTH_M,
                Some(expected_m) => {
                    num_hits += 1;
                    let error_m = (f64::from(got_m) - expected_m).abs();
                    if error_m < 1.0 {
                        max_error_m = max_error_m.max(error_m);
                    }
                    error_m < 1e-3 * expected_m
                }
            };
            num_mismatched += usize::from(!is_match);
        }
    }
    eprintln!(
        "depth map: {num_mismatched} of {num_checked} sampled texels differ ({num_hits} on the \
         surface), max error off silhouettes {max_error_m:.2e} m"
    );
    assert!(
        num_hits > num_checked / 4,
        "the depth map sees too little surface"
    );
    // Only texels whose centre grazes a silhouette may differ.
    assert!(
        (num_mismatched as f64) < 0.005 * num_checked as f64,
        "{num_mismatched} of {num_checked} depth texels differ from the ray cast"
    );
}

#[test]
fn wgpu_projection_with_plumb_bob_matches_the_cpu_reference() {
    check_projection(
        Distortion::PlumbBob {
            k1: -0.25,
            k2: 0.06,
            p1: 0.0008,
            p2: -0.0005,
            k3: 0.0,
        },
        260.0,
    );
}

#[test]
fn wgpu_projection_with_equidistant_matches_the_cpu_reference() {
    check_projection(
        Distortion::Equidistant {
            k1: 0.04,
            k2: -0.01,
            k3: 0.002,
            k4: 0.0,
        },
        220.0,
    );
}
