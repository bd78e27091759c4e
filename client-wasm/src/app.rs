//! The running client in the page: loads the job, opens the edit stream (its WebSocket and
//! reconnects are in [`crate::net::socket`]), renders the desktop view every animation frame and
//! turns mouse and keyboard into edits. XR (`xr.rs`) drives the same [`App`].

use std::cell::RefCell;
use std::rc::Rc;

use glam::DVec2;
use wasm_bindgen::JsValue;
use wasm_bindgen::prelude::*;
use web_sys::{
    HtmlCanvasElement, KeyboardEvent, PointerEvent, WebGl2RenderingContext as Gl, WheelEvent,
};
use xrcal_shared::camera::CameraModel;
use xrcal_shared::mesh::read_glb;
use xrcal_shared::pose::PoseMatrix;
use xrcal_shared::render::PointColorMode;

use crate::browser::{js_error, now_ms, sleep_ms};
use crate::input::interaction::{Dof, OrbitView, Ray};
use crate::net::socket::{EditSocket, connect};
use crate::net::{Api, decode_image, routes};
use crate::render::geometry::{
    LineVertex, anchor_color, far_plane_corners, frame_from_pixel, hud_clip_from_pixel, image_quad,
    overlay_points, push_anchor, push_frustum, push_lidar_model,
};
use crate::render::renderer::{Renderer, ViewDraw};
use crate::session::calibration::Calibration;
use crate::ui::frame_cost::{FrameCost, FrameTimer, Phase};
use crate::ui::panel::{Action, PanelContent};

/// Nudge steps the person picks from with `[` and `]`: (rotation degrees, translation metres).
pub const NUDGE_STEPS: [(f64, f64); 4] = [(0.01, 0.001), (0.1, 0.01), (0.5, 0.05), (2.0, 0.2)];
/// Hand and mouse motion in precision mode.
pub const PRECISION_SCALE: f64 = 0.1;
/// Depth of the drawn frustum's far plane, metres.
const FRUSTUM_DEPTH_M: f64 = 1.0;
/// A press that moves less than this is a click (places an anchor), pixels.
const CLICK_SLOP_PX: f64 = 4.0;

/// What a mouse drag does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum DragMode {
    Orbit,
    Pan,
    RotateCamera,
    TranslateCamera,
}

#[derive(Debug, Clone, Copy)]
struct Drag {
    mode: DragMode,
    start_px: DVec2,
    last_px: DVec2,
    moved: bool,
}

/// The client's state in the page.
pub struct App {
    /// The session.
    pub calibration: Calibration,
    /// GPU side.
    pub renderer: Renderer,
    /// HTTP.
    pub api: Api,
    /// The job.
    pub job_id: String,
    /// The canvas drawn into.
    pub canvas: HtmlCanvasElement,
    /// The edit stream's WebSocket and its reconnects.
    pub socket: EditSocket,
    /// The desktop viewer.
    pub orbit: OrbitView,
    drag: Option<Drag>,
    /// Index into [`NUDGE_STEPS`].
    pub step_index: usize,
    /// Hand / mouse motion scaled by [`PRECISION_SCALE`].
    pub precision: bool,
    rendered_revision: u64,
    /// What [`Self::overlay_lines`] returns.
    overlay_lines: Vec<LineVertex>,
    /// What the overlay's points were projected for: (revision, by intensity).
    overlay_projected: Option<(u64, bool)>,
    /// CPU milliseconds of recent frames (render and input handling in wasm), desktop and XR.
    pub frame_cost: FrameCost,
    /// Whether this frame re-rendered the scene (set by [`Self::sync_scene`]).
    frame_changed_scene: bool,
    /// Draw calls of the last frame, per view.
    pub draw_calls_per_view: u32,
    /// Whether an XR session runs (the desktop loop then pauses).
    pub in_xr: bool,
}

/// Shared handle to the [`App`].
pub type AppRef = Rc<RefCell<App>>;

impl App {
    /// Loads job `job_id` (claiming it) and builds the renderer on `canvas`.
    pub async fn load(
        canvas: HtmlCanvasElement,
        api: Api,
        job_id: String,
    ) -> Result<AppRef, JsValue> {
        api.post(&routes::claim(&job_id), None).await?;
        let camera_json = api.get_text(&routes::camera(&job_id)).await?;
        let camera: CameraModel = serde_json::from_str(&camera_json).map_err(js_error)?;
        let initial_json = api.get_text(&routes::initial(&job_id)).await?;
        #[derive(serde::Deserialize)]
        struct Initial {
            camera_from_lidar: PoseMatrix,
        }
        let initial: Initial = serde_json::from_str(&initial_json).map_err(js_error)?;
        let glb = api.get_bytes(&routes::mesh(&job_id)).await?;
        let mesh = read_glb(&glb).map_err(js_error)?;
        let image = api.get_bytes(&routes::image(&job_id)).await?;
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

    /// Writes what the edit stream has to send.
    pub fn pump(&mut self) {
        let frames = self.calibration.stream.frames_to_send(now_ms());
        self.socket.send(frames);
    }

    /// Closes the socket as a network failure would (tests cut the connection with this); the
    /// client reconnects by itself.
    pub fn drop_connection(&mut self) {
        self.socket.close();
    }

    /// Rebuilds the depth map and the overlays if the pose or anchors changed.
    pub fn sync_scene(&mut self) {
        self.sync_overlay();
        if self.rendered_revision == self.calibration.revision {
            return;
        }
        self.frame_changed_scene = true;
        let pose = self.calibration.pose();
        self.renderer.set_pose(&pose);
        self.overlay_lines = self.build_overlay_lines();
        self.renderer.set_lines(&self.overlay_lines);
        let quad = self.image_quad();
        self.renderer.set_image_quad(&quad);
        self.rendered_revision = self.calibration.revision;
    }

    /// Re-projects the classic overlay's points when it is shown and the pose changed.
    fn sync_overlay(&mut self) {
        let layers = self.calibration.layers;
        let key = (self.calibration.revision, layers.points_by_intensity);
        if !layers.overlay || self.overlay_projected == Some(key) {
            return;
        }
        let mesh = &self.calibration.mesh;
        let points = overlay_points(
            &mesh.vertices_m,
            &mesh.vertex_intensities,
            &self.calibration.camera,
            &self.calibration.pose(),
            layers.points_by_intensity,
        );
        let value_max = self.renderer.overlay_value_max(layers.points_by_intensity);
        self.renderer.set_overlay_points(&points, value_max);
        self.overlay_projected = Some(key);
    }

    /// Draws the classic overlay in a view: on the frustum's far plane (`clip_from_lidar` given,
    /// XR) or as a flat panel at the bottom-left of the canvas (desktop).
    pub fn draw_overlay(&self, clip_from_lidar: Option<glam::DMat4>, viewport_px: [i32; 4]) {
        if !self.calibration.layers.overlay {
            return;
        }
        let camera = &self.calibration.camera;
        match clip_from_lidar {
            Some(clip_from_lidar) => {
                let corners = far_plane_corners(camera, &self.calibration.pose(), FRUSTUM_DEPTH_M);
                let clip_from_pixel = clip_from_lidar * frame_from_pixel(camera, &corners);
                self.renderer
                    .draw_overlay(clip_from_pixel, viewport_px, false);
            }
            None => {
                let aspect = f64::from(viewport_px[2]) / f64::from(viewport_px[3].max(1));
                self.renderer.draw_overlay(
                    hud_clip_from_pixel(camera, aspect, 0.4),
                    viewport_px,
                    true,
                );
            }
        }
    }

    /// The frustum, the lidar model and the anchors with their sight rays, as of the last
    /// [`Self::sync_scene`] (XR adds the controller's ray to them each frame).
    pub fn overlay_lines(&self) -> &[LineVertex] {
        &self.overlay_lines
    }

    fn build_overlay_lines(&self) -> Vec<LineVertex> {
        let pose = self.calibration.pose();
        let camera = &self.calibration.camera;
        let mut lines: Vec<LineVertex> = Vec::new();
        push_frustum(
            &mut lines,
            camera,
            &pose,
            FRUSTUM_DEPTH_M,
            [1.0, 0.85, 0.2, 1.0],
        );
        push_lidar_model(&mut lines, [0.3, 0.8, 1.0, 1.0]);
        let solution = self.calibration.solution();
        for (i, anchor) in self.calibration.anchors().iter().enumerate() {
            let residual = solution.residuals_px.get(i).copied().unwrap_or(0.0);
            let outlier = solution.outliers.get(i).copied().unwrap_or(false);
            push_anchor(
                &mut lines,
                anchor,
                &pose,
                0.08,
                anchor_color(residual, outlier),
            );
        }
        lines
    }

    /// The camera image on the frustum's far plane.
    pub fn image_quad(&self) -> [crate::render::geometry::QuadVertex; 6] {
        image_quad(&far_plane_corners(
            &self.calibration.camera,
            &self.calibration.pose(),
            FRUSTUM_DEPTH_M,
        ))
    }

    /// The draw settings from the layer toggles.
    pub fn view_draw(
        &self,
        clip_from_lidar: glam::DMat4,
        viewport_px: [i32; 4],
        panel: bool,
    ) -> ViewDraw {
        let layers = self.calibration.layers;
        ViewDraw {
            clip_from_lidar,
            viewport_px,
            projected_image: layers.projected_image,
            points: layers.points.then_some(if layers.points_by_intensity {
                PointColorMode::Intensity
            } else {
                PointColorMode::Range
            }),
            wireframe: layers.wireframe,
            overlays: layers.camera_model,
            panel,
        }
    }

    /// Draw calls one view costs (the benchmark reports it); the XR panel is its quad and its
    /// text.
    pub fn draw_calls(&self, draw: &ViewDraw) -> u32 {
        1 + u32::from(draw.points.is_some())
            + u32::from(draw.wireframe)
            + 2 * u32::from(draw.overlays)
            + 2 * u32::from(draw.panel)
            + 2 * u32::from(self.calibration.layers.overlay)
    }

    fn render_desktop(&mut self) {
        let mut timer = FrameTimer::start(now_ms());
        self.pump();
        self.sync_scene();
        timer.end(Phase::Update, now_ms());
        let (width, height) = fit_canvas(&self.canvas);
        let gl = self.renderer.gl();
        gl.bind_framebuffer(Gl::FRAMEBUFFER, None);
        gl.viewport(0, 0, width as i32, height as i32);
        gl.clear_color(0.05, 0.06, 0.08, 1.0);
        gl.clear_depth(1.0);
        gl.clear(Gl::COLOR_BUFFER_BIT | Gl::DEPTH_BUFFER_BIT);
        let aspect = f64::from(width) / f64::from(height.max(1));
        let draw = self.view_draw(
            self.orbit.clip_from_lidar(aspect),
            [0, 0, width as i32, height as i32],
            false,
        );
        self.renderer.draw(&draw);
        self.draw_overlay(None, draw.viewport_px);
        self.draw_calls_per_view = self.draw_calls(&draw);
        timer.end(Phase::Draw, now_ms());
        self.record_frame(timer);
    }

    /// Keeps the CPU time of one frame.
    pub fn record_frame(&mut self, timer: FrameTimer) {
        let changed = std::mem::take(&mut self.frame_changed_scene);
        self.frame_cost.record(timer.finish(now_ms()), changed);
    }

    /// The step of a nudge along `dof`, scaled by precision mode.
    pub fn step_for(&self, dof: Dof) -> f64 {
        let (degrees, metres) = NUDGE_STEPS[self.step_index];
        let scale = if self.precision { PRECISION_SCALE } else { 1.0 };
        match dof {
            Dof::X | Dof::Y | Dof::Z => metres * scale,
            Dof::Pitch | Dof::Yaw | Dof::Roll => degrees.to_radians() * scale,
        }
    }

    /// Places an anchor where `ray` meets the surface.
    pub fn anchor_at_ray(&mut self, ray: &Ray) -> Result<String, String> {
        let (_, point) = ray
            .hit(&self.calibration.ray_index)
            .ok_or_else(|| "no surface there: aim at the mesh".to_owned())?;
        let result = self
            .calibration
            .add_anchor(point)
            .map_err(|e| e.to_string());
        if let Err(message) = &result {
            self.calibration.last_error = Some(message.clone());
        }
        self.pump();
        result
    }

    /// Runs a panel action (the buttons of both modes).
    pub fn act(app: &AppRef, action: Action) {
        let mut this = app.borrow_mut();
        match action {
            Action::Undo => this.calibration.undo(),
            Action::Redo => this.calibration.redo(),
            Action::RemoveAnchor => this.calibration.remove_last_anchor(),
            Action::Accept => this.calibration.accept_proposal(),
            Action::Reject => this.calibration.reject_proposal(),
            Action::Precision => this.precision = !this.precision,
            Action::Refine => {
                drop(this);
                let app = app.clone();
                wasm_bindgen_futures::spawn_local(async move {
                    let (api, job) = {
                        let this = app.borrow();
                        (this.api.clone(), this.job_id.clone())
                    };
                    // The server refines from its own copy of the pose: wait for the edits.
                    wait_until_saved(&app).await;
                    let result = api.post(&routes::refine(&job), None).await;
                    if let Err(error) = result {
                        app.borrow_mut().calibration.last_error = error.as_string();
                    }
                });
                return;
            }
            Action::Submit => {
                drop(this);
                let app = app.clone();
                wasm_bindgen_futures::spawn_local(async move {
                    if let Err(error) = submit(&app).await {
                        app.borrow_mut().calibration.last_error = error.as_string();
                    }
                });
                return;
            }
        }
        this.pump();
    }

    /// The panel's content.
    pub fn panel(&self) -> PanelContent {
        let (degrees, metres) = NUDGE_STEPS[self.step_index];
        PanelContent::of(&self.calibration, self.precision, [degrees, metres])
    }
}

/// Waits (up to 10 s) until every edit is acknowledged.
async fn wait_until_saved(app: &AppRef) {
    for _ in 0..200 {
        if app.borrow().calibration.stream.unacknowledged() == 0 {
            return;
        }
        sleep_ms(50).await;
    }
}

/// Delivers the pose the person sees, once the server holds every edit.
pub async fn submit(app: &AppRef) -> Result<String, JsValue> {
    wait_until_saved(app).await;
    let (api, job, pose) = {
        let this = app.borrow();
        (
            this.api.clone(),
            this.job_id.clone(),
            this.calibration.pose_matrix(),
        )
    };
    let body = serde_json::json!({ "camera_from_lidar": pose }).to_string();
    let answer = api.post(&routes::submit(&job), Some(&body)).await?;
    app.borrow_mut().calibration.last_error = Some("submitted: the vehicle has its pose".into());
    Ok(answer)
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

/// Matches the canvas's drawing buffer to its displayed size; returns it.
fn fit_canvas(canvas: &HtmlCanvasElement) -> (u32, u32) {
    let ratio = web_sys::window().map_or(1.0, |w| w.device_pixel_ratio());
    let width = (f64::from(canvas.client_width()) * ratio).round().max(1.0) as u32;
    let height = (f64::from(canvas.client_height()) * ratio).round().max(1.0) as u32;
    if canvas.width() != width || canvas.height() != height {
        canvas.set_width(width);
        canvas.set_height(height);
    }
    (width, height)
}

/// The desktop loop's `requestAnimationFrame` callback (it re-requests itself).
type FrameCallback = Closure<dyn FnMut(f64)>;

fn start_desktop_loop(app: &AppRef) {
    let callback: Rc<RefCell<Option<FrameCallback>>> = Rc::new(RefCell::new(None));
    let next = callback.clone();
    let app = app.clone();
    *callback.borrow_mut() = Some(Closure::new(move |_time: f64| {
        {
            let mut this = app.borrow_mut();
            if !this.in_xr {
                this.render_desktop();
            }
        }
        if let (Some(window), Some(closure)) = (web_sys::window(), next.borrow().as_ref()) {
            let _ = window.request_animation_frame(closure.as_ref().unchecked_ref());
        }
    }));
    if let (Some(window), Some(closure)) = (web_sys::window(), callback.borrow().as_ref()) {
        let _ = window.request_animation_frame(closure.as_ref().unchecked_ref());
    }
}

/// Pointer position in canvas CSS pixels and as NDC.
fn pointer_ndc(canvas: &HtmlCanvasElement, x: f64, y: f64) -> (f64, f64) {
    let width = f64::from(canvas.client_width().max(1));
    let height = f64::from(canvas.client_height().max(1));
    (2.0 * x / width - 1.0, 1.0 - 2.0 * y / height)
}

fn install_desktop_input(app: &AppRef) -> Result<(), JsValue> {
    let canvas = app.borrow().canvas.clone();
    let window = web_sys::window().ok_or_else(|| js_error("no window"))?;

    let down = {
        let app = app.clone();
        Closure::<dyn FnMut(PointerEvent)>::new(move |event: PointerEvent| {
            let mut this = app.borrow_mut();
            let mode = match (event.button(), event.ctrl_key(), event.shift_key()) {
                (2, _, false) | (0, true, false) => DragMode::RotateCamera,
                (2, _, true) | (0, true, true) => DragMode::TranslateCamera,
                (1, _, _) | (0, false, true) => DragMode::Pan,
                _ => DragMode::Orbit,
            };
            let at = DVec2::new(event.offset_x(), event.offset_y());
            this.drag = Some(Drag {
                mode,
                start_px: at,
                last_px: at,
                moved: false,
            });
            let _ = this.canvas.set_pointer_capture(event.pointer_id());
            event.prevent_default();
        })
    };
    canvas.add_event_listener_with_callback("pointerdown", down.as_ref().unchecked_ref())?;
    down.forget();

    let moved = {
        let app = app.clone();
        Closure::<dyn FnMut(PointerEvent)>::new(move |event: PointerEvent| {
            let mut this = app.borrow_mut();
            let Some(mut drag) = this.drag else { return };
            let at = DVec2::new(event.offset_x(), event.offset_y());
            let delta = at - drag.last_px;
            drag.last_px = at;
            if (at - drag.start_px).length() > CLICK_SLOP_PX {
                drag.moved = true;
            }
            this.drag = Some(drag);
            if !drag.moved {
                return;
            }
            let fine = if event.alt_key() || this.precision {
                PRECISION_SCALE
            } else {
                1.0
            };
            match drag.mode {
                DragMode::Orbit => this.orbit.orbit(delta.x, delta.y),
                DragMode::Pan => {
                    let height = f64::from(this.canvas.client_height().max(1));
                    this.orbit.pan(delta.x, delta.y, height);
                }
                DragMode::RotateCamera => {
                    // About 1 mrad per pixel: the image slides with the pointer.
                    let k = 0.001 * fine;
                    let pose = this.calibration.pose();
                    let turned = crate::input::interaction::nudge(&pose, Dof::Yaw, delta.x * k);
                    let turned =
                        crate::input::interaction::nudge(&turned, Dof::Pitch, -delta.y * k);
                    this.calibration.ask_pose(&turned);
                }
                DragMode::TranslateCamera => {
                    let k = 0.002 * fine;
                    let pose = this.calibration.pose();
                    let moved = crate::input::interaction::nudge(&pose, Dof::X, delta.x * k);
                    let moved = crate::input::interaction::nudge(&moved, Dof::Y, delta.y * k);
                    this.calibration.ask_pose(&moved);
                }
            }
            this.pump();
        })
    };
    canvas.add_event_listener_with_callback("pointermove", moved.as_ref().unchecked_ref())?;
    moved.forget();

    let up = {
        let app = app.clone();
        Closure::<dyn FnMut(PointerEvent)>::new(move |event: PointerEvent| {
            let mut this = app.borrow_mut();
            let Some(drag) = this.drag.take() else { return };
            let is_click = !drag.moved && drag.mode == DragMode::Orbit && event.button() == 0;
            if is_click {
                let (ndc_x, ndc_y) = pointer_ndc(&this.canvas, drag.start_px.x, drag.start_px.y);
                let aspect = f64::from(this.canvas.client_width().max(1))
                    / f64::from(this.canvas.client_height().max(1));
                let clip = this.orbit.clip_from_lidar(aspect);
                if let Some(ray) = Ray::through_ndc(&clip, ndc_x, ndc_y) {
                    let _ = this.anchor_at_ray(&ray);
                }
            }
        })
    };
    canvas.add_event_listener_with_callback("pointerup", up.as_ref().unchecked_ref())?;
    up.forget();

    let no_menu = Closure::<dyn FnMut(web_sys::Event)>::new(|event: web_sys::Event| {
        event.prevent_default();
    });
    canvas.add_event_listener_with_callback("contextmenu", no_menu.as_ref().unchecked_ref())?;
    no_menu.forget();

    let wheel = {
        let app = app.clone();
        Closure::<dyn FnMut(WheelEvent)>::new(move |event: WheelEvent| {
            let mut this = app.borrow_mut();
            let notches = -event.delta_y() / 100.0;
            if event.alt_key() {
                // Alt + wheel: the camera forward / back.
                let step = this.step_for(Dof::Z) * notches;
                this.calibration.nudge(Dof::Z, step);
                this.pump();
            } else {
                this.orbit.zoom(notches);
            }
            event.prevent_default();
        })
    };
    canvas.add_event_listener_with_callback("wheel", wheel.as_ref().unchecked_ref())?;
    wheel.forget();

    let key = {
        let app = app.clone();
        Closure::<dyn FnMut(KeyboardEvent)>::new(move |event: KeyboardEvent| {
            if is_typing_target(&event) {
                return;
            }
            let handled = handle_key(&app, &event.key(), event.ctrl_key() || event.meta_key());
            if handled {
                event.prevent_default();
            }
        })
    };
    window.add_event_listener_with_callback("keydown", key.as_ref().unchecked_ref())?;
    key.forget();
    Ok(())
}

fn is_typing_target(event: &KeyboardEvent) -> bool {
    event
        .target()
        .and_then(|t| t.dyn_into::<web_sys::Element>().ok())
        .is_some_and(|element| {
            matches!(element.tag_name().as_str(), "INPUT" | "TEXTAREA" | "SELECT")
        })
}

/// The keyboard map (README "Calibrating"): W/S forward/back, A/D left/right, R/F up/down,
/// I/K pitch, J/L yaw, U/O roll, [ ] step, Ctrl+Z / Ctrl+Y undo/redo, Backspace removes the
/// newest anchor, P points, N range/intensity, M wireframe, T projected image, C camera model,
/// V the classic overlay, X precision.
pub fn handle_key(app: &AppRef, key: &str, ctrl: bool) -> bool {
    let nudge = |dof: Dof, sign: f64| {
        let mut this = app.borrow_mut();
        let step = this.step_for(dof) * sign;
        this.calibration.nudge(dof, step);
        this.pump();
    };
    match (key.to_ascii_lowercase().as_str(), ctrl) {
        ("z", true) => App::act(app, Action::Undo),
        ("y", true) => App::act(app, Action::Redo),
        ("w", false) => nudge(Dof::Z, 1.0),
        ("s", false) => nudge(Dof::Z, -1.0),
        ("d", false) => nudge(Dof::X, 1.0),
        ("a", false) => nudge(Dof::X, -1.0),
        ("f", false) => nudge(Dof::Y, 1.0),
        ("r", false) => nudge(Dof::Y, -1.0),
        ("k", false) => nudge(Dof::Pitch, -1.0),
        ("i", false) => nudge(Dof::Pitch, 1.0),
        ("l", false) => nudge(Dof::Yaw, 1.0),
        ("j", false) => nudge(Dof::Yaw, -1.0),
        ("o", false) => nudge(Dof::Roll, 1.0),
        ("u", false) => nudge(Dof::Roll, -1.0),
        ("[", false) => {
            let mut this = app.borrow_mut();
            this.step_index = this.step_index.saturating_sub(1);
        }
        ("]", false) => {
            let mut this = app.borrow_mut();
            this.step_index = (this.step_index + 1).min(NUDGE_STEPS.len() - 1);
        }
        ("backspace", false) | ("delete", false) => App::act(app, Action::RemoveAnchor),
        ("x", false) => App::act(app, Action::Precision),
        ("p", false) => toggle(app, |l| l.points = !l.points),
        ("n", false) => toggle(app, |l| l.points_by_intensity = !l.points_by_intensity),
        ("m", false) => toggle(app, |l| l.wireframe = !l.wireframe),
        ("t", false) => toggle(app, |l| l.projected_image = !l.projected_image),
        ("c", false) => toggle(app, |l| l.camera_model = !l.camera_model),
        ("v", false) => toggle(app, |l| l.overlay = !l.overlay),
        _ => return false,
    }
    true
}

/// Changes a layer toggle.
pub fn toggle(app: &AppRef, change: impl FnOnce(&mut crate::session::calibration::Layers)) {
    change(&mut app.borrow_mut().calibration.layers);
}
