//! The projection shader on wgpu against its CPU reference (`xrcal_shared::render::reference`),
//! on the synthetic wall-and-pole scene of `xrcal_shared::render::test_scene` (the browser's
//! self-test renders the same scene with WebGL2).

use glam::DVec2;
use image::{Rgba, RgbaImage};
use xrcal_shared::camera::Distortion;
use xrcal_shared::render::reference::{
    ProjectionReference, ReferencePixel, ReferenceViewer, reference_color, render_reference,
};
use xrcal_shared::render::test_scene::{
    self, BACKGROUND_COLOR, CHANNEL_TOLERANCE, UNSEEN_COLOR, block_image, compare, wall_and_pole,
};
use xrcal_shared::render::{ClipConvention, NormalizedWindow, OcclusionBias};

use super::*;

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
    let camera = test_scene::camera(distortion, focal_length_px);
    let camera_from_lidar = test_scene::camera_from_lidar();
    let (viewer, viewer_from_lidar) = test_scene::viewer();
    let [viewer_near_m, viewer_far_m] = test_scene::VIEWER_DEPTH_RANGE_M;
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
    let [(distortion, focal_length_px), _] = test_scene::distortions();
    check_projection(distortion, focal_length_px);
}

#[test]
fn wgpu_projection_with_equidistant_matches_the_cpu_reference() {
    let [_, (distortion, focal_length_px)] = test_scene::distortions();
    check_projection(distortion, focal_length_px);
}
