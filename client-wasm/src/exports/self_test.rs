//! [`self_test`] renders the synthetic wall-and-pole scene with this browser's WebGL2 and
//! compares it with the CPU reference.

use serde_json::json;
use wasm_bindgen::prelude::*;
use web_sys::{HtmlCanvasElement, WebGl2RenderingContext as Gl};
use xrcal_shared::render::reference::{ProjectionReference, ReferenceViewer, render_reference};
use xrcal_shared::render::test_scene;
use xrcal_shared::render::{ClipConvention, NormalizedWindow, OcclusionBias};

use crate::render::renderer::{Renderer, ViewDraw};

/// Renders the synthetic wall-and-pole scene with this browser's WebGL2 into `canvas` (which
/// it sizes to the viewer) for each distortion model, reads the picture back with `readPixels`
/// and compares it with the CPU reference: the JSON has the counts per model.
#[wasm_bindgen]
pub fn self_test(canvas: &HtmlCanvasElement) -> Result<String, JsValue> {
    use wasm_bindgen::JsCast as _;
    let (viewer, viewer_from_lidar) = test_scene::viewer();
    canvas.set_width(viewer.width);
    canvas.set_height(viewer.height);
    let attributes = web_sys::WebGlContextAttributes::new();
    // Multisampling would blend silhouette pixels the reference keeps sharp.
    attributes.set_antialias(false);
    attributes.set_preserve_drawing_buffer(true);
    let gl: Gl = canvas
        .get_context_with_context_options("webgl2", &attributes)?
        .ok_or_else(|| JsValue::from_str("no WebGL2"))?
        .unchecked_into();
    let mesh = test_scene::wall_and_pole();
    let camera_image = test_scene::block_image();
    let [near_m, far_m] = test_scene::VIEWER_DEPTH_RANGE_M;
    let clip_from_viewer = NormalizedWindow::of_pinhole_image(&viewer).clip_from_camera(
        near_m,
        far_m,
        ClipConvention::GlCanvas,
    );
    let mut results = Vec::new();
    for (distortion, focal_length_px) in test_scene::distortions() {
        let camera = test_scene::camera(distortion, focal_length_px);
        let camera_from_lidar = test_scene::camera_from_lidar();
        let mut renderer = Renderer::new(gl.clone(), &mesh, &camera, camera_image.as_raw())?;
        renderer.set_unseen_color(test_scene::UNSEEN_COLOR);
        renderer.set_pose(&camera_from_lidar);
        gl.bind_framebuffer(Gl::FRAMEBUFFER, None);
        let [r, g, b, a] = test_scene::BACKGROUND_COLOR;
        gl.clear_color(r, g, b, a);
        gl.clear_depth(1.0);
        gl.clear(Gl::COLOR_BUFFER_BIT | Gl::DEPTH_BUFFER_BIT);
        renderer.draw(&ViewDraw {
            clip_from_lidar: clip_from_viewer * viewer_from_lidar.to_mat4(),
            viewport_px: [0, 0, viewer.width as i32, viewer.height as i32],
            projected_image: true,
            points: None,
            wireframe: false,
            overlays: false,
            panel: false,
        });
        let (width, height) = (viewer.width, viewer.height);
        let mut rows = vec![0_u8; (width * height * 4) as usize];
        gl.read_pixels_with_opt_u8_array(
            0,
            0,
            width as i32,
            height as i32,
            Gl::RGBA,
            Gl::UNSIGNED_BYTE,
            Some(&mut rows),
        )?;
        // readPixels starts at the bottom row.
        let stride = (width * 4) as usize;
        let mut top_first = Vec::with_capacity(rows.len());
        for row in rows.chunks_exact(stride).rev() {
            top_first.extend_from_slice(row);
        }
        let picture = image::RgbaImage::from_raw(width, height, top_first)
            .ok_or_else(|| JsValue::from_str("readPixels size"))?;
        let projection = ProjectionReference {
            camera: &camera,
            camera_from_lidar,
            occlusion_bias: OcclusionBias::default(),
            mesh: &mesh,
        };
        let reference = render_reference(
            &ReferenceViewer {
                camera: &viewer,
                viewer_from_lidar,
                near_m,
                far_m,
            },
            &projection,
        );
        let comparison = test_scene::compare(&picture, &reference, &camera_image);
        results.push(json!({
            "model": camera.distortion.ros_model_name(),
            "pixels": comparison.num_pixels,
            "mismatched": comparison.num_mismatched,
            "exact": comparison.num_exact,
            "max_channel_difference": comparison.max_channel_difference,
            "textured": comparison.num_textured,
            "occluded": comparison.num_occluded,
            "occluded_mismatched": comparison.num_occluded_mismatched,
            "outside_image": comparison.num_outside_image,
            "background": comparison.num_background,
        }));
    }
    let renderer_name = gl
        .get_parameter(Gl::RENDERER)
        .ok()
        .and_then(|v| v.as_string())
        .unwrap_or_default();
    Ok(json!({ "renderer": renderer_name, "results": results }).to_string())
}
