//! Loading a job: claim it, fetch its camera model, initial guess, mesh and image, build the
//! renderer, then open the edit stream and start the desktop loop and input.

use std::cell::RefCell;
use std::rc::Rc;

use wasm_bindgen::JsValue;
use wasm_bindgen::prelude::*;
use web_sys::{HtmlCanvasElement, WebGl2RenderingContext as Gl};
use xrcal_shared::camera::CameraModel;
use xrcal_shared::mesh::read_glb;
use xrcal_shared::protocol::InitialPose;
use xrcal_shared::protocol::routes::{JobEndpoint, Route};

use super::desktop::start_desktop_loop;
use super::{App, AppRef};
use crate::browser::js_error;
use crate::input::install_desktop_input;
use crate::input::interaction::OrbitView;
use crate::net::socket::{EditSocket, connect};
use crate::net::{Api, decode_image};
use crate::render::renderer::Renderer;
use crate::session::calibration::Calibration;
use crate::ui::frame_cost::FrameCost;

impl App {
    /// Loads job `job_id` (claiming it) and builds the renderer on `canvas`.
    pub async fn load(
        canvas: HtmlCanvasElement,
        api: Api,
        job_id: String,
    ) -> Result<AppRef, JsValue> {
        api.post(&Route::JobPart(&job_id, JobEndpoint::Claim).path(), None)
            .await?;
        let camera_json = api
            .get_text(&Route::JobPart(&job_id, JobEndpoint::Camera).path())
            .await?;
        let camera: CameraModel = serde_json::from_str(&camera_json).map_err(js_error)?;
        let initial_json = api
            .get_text(&Route::JobPart(&job_id, JobEndpoint::Initial).path())
            .await?;
        let initial: InitialPose = serde_json::from_str(&initial_json).map_err(js_error)?;
        let glb = api
            .get_bytes(&Route::JobPart(&job_id, JobEndpoint::Mesh).path())
            .await?;
        let mesh = read_glb(&glb).map_err(js_error)?;
        let image = api
            .get_bytes(&Route::JobPart(&job_id, JobEndpoint::Image).path())
            .await?;
        let (width, height, rgba) = decode_image(&image).await?;
        if (width, height) != (camera.width, camera.height) {
            return Err(js_error(format!(
                "the image is {width}×{height} but the camera model says {}×{}",
                camera.width, camera.height
            )));
        }
        let gl = webgl2(&canvas)?;
        let renderer = Renderer::new(gl, &mesh, &camera, &rgba)?;
        let orbit = OrbitView::behind(&initial.camera_from_lidar.transform().inverse());
        let calibration = Calibration::new(camera, mesh, initial.camera_from_lidar);
        let app = Rc::new(RefCell::new(Self {
            calibration,
            renderer,
            api,
            job_id,
            canvas,
            socket: EditSocket::default(),
            orbit,
            drag: None,
            step_index: 1,
            precision: false,
            rendered_revision: 0,
            overlay_lines: Vec::new(),
            overlay_projected: None,
            frame_cost: FrameCost::default(),
            frame_changed_scene: false,
            draw_calls_per_view: 0,
            in_xr: false,
        }));
        connect(&app)?;
        install_desktop_input(&app)?;
        start_desktop_loop(&app);
        Ok(app)
    }
}

/// A WebGL2 context that can serve an XR session too.
fn webgl2(canvas: &HtmlCanvasElement) -> Result<Gl, JsValue> {
    let attributes = web_sys::WebGlContextAttributes::new();
    attributes.set_antialias(true);
    // readPixels after the frame (tests, screenshots) must still see it.
    attributes.set_preserve_drawing_buffer(true);
    attributes.set_xr_compatible(true);
    canvas
        .get_context_with_context_options("webgl2", &attributes)?
        .ok_or_else(|| js_error("this browser has no WebGL2"))?
        .dyn_into::<Gl>()
        .map_err(|_| js_error("webgl2 context of an unexpected type"))
}
