//! WebXR: an `immersive-vr` session on an `XRWebGLLayer` in `local-floor` space, both eyes at
//! the headset's frame rate, Touch controllers as the paper's §3.4 describes. Right squeeze grabs
//! the virtual camera (precision mode scales the hand's motion 1:10), left squeeze grabs the
//! world (the lidar and everything with it), the right trigger places an anchor where its ray
//! meets the surface or presses a panel button, A toggles precision, B undoes, the right stick
//! nudges yaw/pitch, the left stick turns (x) and scales (y) the world. Every pose change goes
//! through the anchor solver ([`crate::session::calibration::Calibration::ask_pose`]).

use std::cell::RefCell;
use std::rc::Rc;

use glam::{DMat4, DQuat, DVec3};
use wasm_bindgen::JsValue;
use wasm_bindgen::prelude::*;
use wasm_bindgen_futures::JsFuture;
use web_sys::{
    CanvasRenderingContext2d, HtmlCanvasElement, WebGl2RenderingContext as Gl, XrFrame,
    XrHandedness, XrInputSource, XrInputSourceEvent, XrReferenceSpace, XrReferenceSpaceType,
    XrRenderStateInit, XrRigidTransform, XrSession, XrSessionInit, XrSessionMode, XrView,
    XrViewerPose, XrWebGlLayer,
};
use xrcal_shared::pose::RigidTransform;

use crate::app::{App, AppRef, PRECISION_SCALE};
use crate::browser::now_ms;
use crate::input::interaction::{Dof, Grab, Ray, WorldPlacement, nudge};
use crate::render::geometry::{QuadVertex, image_quad, push_segment};
use crate::render::text;
use crate::ui::frame_cost::{FrameTimer, Phase};
use crate::ui::panel::Action;

/// The panel's texture size, pixels.
const PANEL_PX: [u32; 2] = [640, 448];
/// The panel's centre in the floor space, metres: left of straight ahead, below the eyes.
const PANEL_CENTRE_M: [f64; 3] = [-0.55, 1.2, -0.75];
/// The panel's size, metres.
const PANEL_SIZE_M: [f64; 2] = [0.5, 0.35];
/// Thumbstick deflections below this are ignored.
const STICK_DEAD_ZONE: f64 = 0.15;

/// Buttons of the `xr-standard` gamepad mapping.
const BUTTON_A: u32 = 4;
const BUTTON_B: u32 = 5;

/// A panel button's rectangle in texture coordinates (0..1, top-left origin).
#[derive(Debug, Clone, Copy)]
struct ButtonRect {
    action: Action,
    min: [f64; 2],
    max: [f64; 2],
}

/// The running session's state.
pub struct XrState {
    session: XrSession,
    space: XrReferenceSpace,
    layer: XrWebGlLayer,
    /// Where the lidar frame sits in the floor space.
    pub world: WorldPlacement,
    /// The right hand holding the camera (lidar frame).
    pub camera_grab: Option<Grab>,
    /// The right hand holding an anchor (its id): the anchor follows the ray on the surface.
    pub anchor_grab: Option<String>,
    last_hand_in_lidar: Option<RigidTransform>,
    /// The left hand holding the world: its start pose (floor) and the world then.
    world_grab: Option<(RigidTransform, WorldPlacement)>,
    buttons_down: [bool; 8],
    panel_buttons: Vec<ButtonRect>,
    /// What the panel's text quads show: the text and the world placement they were laid on.
    panel_text: Option<(String, WorldPlacement)>,
    panel_buttons_key: String,
    panel_canvas: HtmlCanvasElement,
    panel_context: CanvasRenderingContext2d,
    last_time_ms: Option<f64>,
    /// Right controller's ray, floor space, for drawing.
    right_ray: Option<(DVec3, DVec3)>,
    /// Views drawn in the last frame.
    pub views_last_frame: u32,
    /// Frames rendered.
    pub frames: u64,
}

impl XrState {
    /// Each panel button and its centre in the floor space (tests aim the controller at them).
    pub fn panel_button_centres(&self) -> Vec<(Action, DVec3)> {
        let centre = DVec3::from_array(PANEL_CENTRE_M);
        let (right, up, _) = panel_axes();
        self.panel_buttons
            .iter()
            .map(|b| {
                let u = (b.min[0] + b.max[0]) / 2.0;
                let v = (b.min[1] + b.max[1]) / 2.0;
                let point =
                    centre + right * (u - 0.5) * PANEL_SIZE_M[0] + up * (0.5 - v) * PANEL_SIZE_M[1];
                (b.action, point)
            })
            .collect()
    }
}

fn rigid_from_xr(transform: &XrRigidTransform) -> RigidTransform {
    let p = transform.position();
    let o = transform.orientation();
    RigidTransform::new(
        DQuat::from_xyzw(o.x(), o.y(), o.z(), o.w()).normalize(),
        DVec3::new(p.x(), p.y(), p.z()),
    )
}

fn mat4_from(values: &[f32]) -> DMat4 {
    let mut columns = [0.0_f64; 16];
    for (slot, value) in columns.iter_mut().zip(values) {
        *slot = f64::from(*value);
    }
    DMat4::from_cols_array(&columns)
}

/// Whether this browser offers `immersive-vr`.
pub async fn is_supported() -> bool {
    let Some(window) = web_sys::window() else {
        return false;
    };
    let xr = window.navigator().xr();
    if xr.is_undefined() {
        return false;
    }
    match JsFuture::from(xr.is_session_supported(XrSessionMode::ImmersiveVr)).await {
        Ok(value) => value.as_bool().unwrap_or(false),
        Err(_) => false,
    }
}

/// Starts the immersive session and its frame loop.
pub async fn enter(app: &AppRef) -> Result<(), JsValue> {
    let window = web_sys::window().ok_or_else(|| JsValue::from_str("no window"))?;
    let xr = window.navigator().xr();
    let init = XrSessionInit::new();
    init.set_required_features(&[JsValue::from_str("local-floor")]);
    let session: XrSession =
        JsFuture::from(xr.request_session_with_options(XrSessionMode::ImmersiveVr, &init))
            .await?
            .unchecked_into();
    let gl = app.borrow().renderer.gl().clone();
    JsFuture::from(gl.make_xr_compatible()).await?;
    let layer = XrWebGlLayer::new_with_web_gl2_rendering_context(&session, &gl)?;
    let render_state = XrRenderStateInit::new();
    render_state.set_base_layer(Some(&layer));
    session.update_render_state_with_state(&render_state);
    let space: XrReferenceSpace =
        JsFuture::from(session.request_reference_space(XrReferenceSpaceType::LocalFloor))
            .await?
            .unchecked_into();
    let (panel_canvas, panel_context) = canvas_2d(PANEL_PX)?;
    app.borrow_mut().renderer.set_atlas(&glyph_atlas()?)?;
    let state = Rc::new(RefCell::new(XrState {
        session: session.clone(),
        space,
        layer,
        world: WorldPlacement::default(),
        camera_grab: None,
        anchor_grab: None,
        last_hand_in_lidar: None,
        world_grab: None,
        buttons_down: [false; 8],
        panel_buttons: Vec::new(),
        panel_text: None,
        panel_buttons_key: String::new(),
        panel_canvas,
        panel_context,
        last_time_ms: None,
        right_ray: None,
        views_last_frame: 0,
        frames: 0,
    }));
    app.borrow_mut().in_xr = true;
    install_events(app, &state);
    XR_STATE.with(|s| *s.borrow_mut() = Some(state.clone()));
    request_frame(app, &state);
    Ok(())
}

thread_local! {
    /// The running session (for the debug view and for ending it).
    pub static XR_STATE: RefCell<Option<Rc<RefCell<XrState>>>> = const { RefCell::new(None) };
}

/// Ends the running session, if any.
pub fn exit() {
    XR_STATE.with(|s| {
        if let Some(state) = s.borrow().as_ref() {
            let _ = state.borrow().session.end();
        }
    });
}

fn request_frame(app: &AppRef, state: &Rc<RefCell<XrState>>) {
    let app = app.clone();
    let state_for_frame = state.clone();
    let closure = Closure::once_into_js(move |time: f64, frame: XrFrame| {
        on_frame(&app, &state_for_frame, time, &frame);
        let is_running = XR_STATE.with(|s| s.borrow().is_some());
        if is_running {
            request_frame(&app, &state_for_frame);
        }
    });
    state
        .borrow()
        .session
        .request_animation_frame(closure.unchecked_ref());
}

fn install_events(app: &AppRef, state: &Rc<RefCell<XrState>>) {
    let session = state.borrow().session.clone();
    let on_select = {
        let app = app.clone();
        let state = state.clone();
        Closure::<dyn FnMut(XrInputSourceEvent)>::new(move |event: XrInputSourceEvent| {
            let source: XrInputSource = event.input_source();
            if source.handedness() != XrHandedness::Right {
                return;
            }
            let frame = event.frame();
            let space = state.borrow().space.clone();
            let Some(pose) = frame.get_pose(&source.target_ray_space(), &space) else {
                return;
            };
            let floor_from_ray = rigid_from_xr(&pose.transform());
            trigger(&app, &state, &floor_from_ray);
        })
    };
    session.set_onselectstart(Some(on_select.as_ref().unchecked_ref()));
    on_select.forget();

    let on_squeeze = {
        let app = app.clone();
        let state = state.clone();
        Closure::<dyn FnMut(XrInputSourceEvent)>::new(move |event: XrInputSourceEvent| {
            let source: XrInputSource = event.input_source();
            let frame = event.frame();
            let mut xr = state.borrow_mut();
            let Some(grip) = source.grip_space() else {
                return;
            };
            let Some(pose) = frame.get_pose(&grip, &xr.space) else {
                return;
            };
            let floor_from_hand = rigid_from_xr(&pose.transform());
            if source.handedness() == XrHandedness::Right {
                // Squeezing while pointing at an anchor grabs the anchor, else the camera.
                let ray = frame
                    .get_pose(&source.target_ray_space(), &xr.space)
                    .map(|p| rigid_from_xr(&p.transform()));
                let pointed = ray.and_then(|ray| pointed_anchor(&app.borrow(), &xr.world, &ray));
                if let Some(id) = pointed {
                    xr.anchor_grab = Some(id);
                    return;
                }
                let lidar_from_hand = xr.world.lidar_from_floor_pose(&floor_from_hand);
                let lidar_from_camera = app.borrow().calibration.pose().inverse();
                xr.camera_grab = Some(Grab::new(lidar_from_hand, lidar_from_camera));
                xr.last_hand_in_lidar = Some(lidar_from_hand);
            } else {
                xr.world_grab = Some((floor_from_hand, xr.world));
            }
        })
    };
    session.set_onsqueezestart(Some(on_squeeze.as_ref().unchecked_ref()));
    on_squeeze.forget();

    let on_release = {
        let state = state.clone();
        Closure::<dyn FnMut(XrInputSourceEvent)>::new(move |event: XrInputSourceEvent| {
            let mut xr = state.borrow_mut();
            if event.input_source().handedness() == XrHandedness::Right {
                xr.camera_grab = None;
                xr.anchor_grab = None;
                xr.last_hand_in_lidar = None;
            } else {
                xr.world_grab = None;
            }
        })
    };
    session.set_onsqueezeend(Some(on_release.as_ref().unchecked_ref()));
    on_release.forget();

    let on_end = {
        let app = app.clone();
        Closure::<dyn FnMut()>::new(move || {
            app.borrow_mut().in_xr = false;
            XR_STATE.with(|s| *s.borrow_mut() = None);
        })
    };
    session.set_onend(Some(on_end.as_ref().unchecked_ref()));
    on_end.forget();
}

/// Anchors within this angle of the controller's ray are pointed at, radians (about 2°).
const ANCHOR_POINTING_RAD: f64 = 0.035;

/// The anchor the floor-space ray points at (the nearest in angle within
/// [`ANCHOR_POINTING_RAD`]).
fn pointed_anchor(
    app: &App,
    world: &WorldPlacement,
    floor_from_ray: &RigidTransform,
) -> Option<String> {
    let origin = floor_from_ray.translation_m;
    let direction = floor_from_ray.rotation * DVec3::NEG_Z;
    let floor_from_lidar = world.floor_from_lidar();
    app.calibration
        .anchors()
        .iter()
        .filter_map(|anchor| {
            let point = floor_from_lidar.transform_point3(DVec3::from_array(anchor.point_in_lidar));
            let angle = direction.angle_between(point - origin);
            (angle < ANCHOR_POINTING_RAD).then(|| (angle, anchor.id.clone()))
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, id)| id)
}

/// The right trigger: a panel button if the ray hits one, else an anchor on the surface.
fn trigger(app: &AppRef, state: &Rc<RefCell<XrState>>, floor_from_ray: &RigidTransform) {
    let origin = floor_from_ray.translation_m;
    let direction = floor_from_ray.rotation * DVec3::NEG_Z;
    let button = panel_hit(origin, direction).and_then(|uv| {
        state
            .borrow()
            .panel_buttons
            .iter()
            .find(|b| {
                uv[0] >= b.min[0] && uv[0] <= b.max[0] && uv[1] >= b.min[1] && uv[1] <= b.max[1]
            })
            .map(|b| b.action)
    });
    if let Some(action) = button {
        App::act(app, action);
        return;
    }
    let world = state.borrow().world;
    let ray_in_lidar = world.lidar_from_floor_pose(floor_from_ray);
    let ray = Ray {
        origin_m: ray_in_lidar.translation_m,
        // A unit quaternion keeps the length.
        direction: ray_in_lidar.rotation * DVec3::NEG_Z,
    };
    let _ = app.borrow_mut().anchor_at_ray(&ray);
}

/// Where a floor-space ray meets the panel, in its texture coordinates.
fn panel_hit(origin: DVec3, direction: DVec3) -> Option<[f64; 2]> {
    let centre = DVec3::from_array(PANEL_CENTRE_M);
    let (right, up, normal) = panel_axes();
    let denominator = direction.dot(normal);
    if denominator.abs() < 1e-9 {
        return None;
    }
    let t = (centre - origin).dot(normal) / denominator;
    if t <= 0.0 {
        return None;
    }
    let offset = origin + t * direction - centre;
    let u = offset.dot(right) / PANEL_SIZE_M[0] + 0.5;
    let v = 0.5 - offset.dot(up) / PANEL_SIZE_M[1];
    ((0.0..=1.0).contains(&u) && (0.0..=1.0).contains(&v)).then_some([u, v])
}

/// The panel's right, up and normal (towards the person) in the floor space: turned to face
/// the floor origin.
fn panel_axes() -> (DVec3, DVec3, DVec3) {
    let centre = DVec3::from_array(PANEL_CENTRE_M);
    let normal = DVec3::new(-centre.x, 0.0, -centre.z).normalize_or(DVec3::Z);
    let right = DVec3::Y.cross(normal).normalize_or(DVec3::X);
    (right, DVec3::Y, normal)
}

fn panel_quad(world: &WorldPlacement) -> [QuadVertex; 6] {
    let lidar_from_floor = world.floor_from_lidar().inverse();
    image_quad(&panel_corners_floor(0.0).map(|corner| lidar_from_floor.transform_point3(corner)))
}

/// Panel text: where the first line starts and each character's size, panel coordinates (a
/// 640 × 448 px panel with 14 × 26 px characters).
const TEXT_ORIGIN: [f64; 2] = [16.0 / 640.0, 10.0 / 448.0];
const TEXT_CHAR_SIZE: [f64; 2] = [14.0 / 640.0, 26.0 / 448.0];
/// Text lines and characters per line that fit above the buttons.
const TEXT_MAX_LINES: usize = 11;
const TEXT_MAX_CHARS: usize = 43;

/// The glyph atlas: white monospace glyphs on transparent cells.
fn glyph_atlas() -> Result<HtmlCanvasElement, JsValue> {
    let (canvas, context) = canvas_2d(text::atlas_size_px())?;
    context.set_fill_style_str("#e8ecf4");
    context.set_font("32px monospace");
    context.set_text_baseline("middle");
    context.set_text_align("center");
    for ch in text::ATLAS_CHARS.chars() {
        let (column, row) = text::cell_of(ch);
        let x = f64::from(column * text::CELL_PX[0]) + f64::from(text::CELL_PX[0]) / 2.0;
        let y = f64::from(row * text::CELL_PX[1]) + f64::from(text::CELL_PX[1]) / 2.0;
        context.fill_text(&ch.to_string(), x, y)?;
    }
    Ok(canvas)
}

/// The panel's corners (floor space), top-left first, clockwise, `lift_m` towards the person.
fn panel_corners_floor(lift_m: f64) -> [DVec3; 4] {
    let (right, up, normal) = panel_axes();
    let centre = DVec3::from_array(PANEL_CENTRE_M) + normal * lift_m;
    let half_w = right * PANEL_SIZE_M[0] / 2.0;
    let half_h = up * PANEL_SIZE_M[1] / 2.0;
    [
        centre - half_w + half_h,
        centre + half_w + half_h,
        centre + half_w - half_h,
        centre - half_w - half_h,
    ]
}

/// A detached canvas of `[width, height]` pixels with its 2D context (the panel's, made once per
/// session, and the glyph atlas).
fn canvas_2d(
    [width, height]: [u32; 2],
) -> Result<(HtmlCanvasElement, CanvasRenderingContext2d), JsValue> {
    let document = web_sys::window()
        .and_then(|w| w.document())
        .ok_or_else(|| JsValue::from_str("no document"))?;
    let canvas: HtmlCanvasElement = document.create_element("canvas")?.dyn_into()?;
    canvas.set_width(width);
    canvas.set_height(height);
    let context: CanvasRenderingContext2d = canvas
        .get_context("2d")?
        .ok_or_else(|| JsValue::from_str("no 2d context"))?
        .dyn_into()?;
    Ok((canvas, context))
}

/// Draws the panel's background and buttons into its canvas (the text is drawn over it from the
/// glyph atlas); returns the button rectangles.
fn draw_panel(
    context: &CanvasRenderingContext2d,
    actions: &[Action],
    precision: bool,
) -> Result<Vec<ButtonRect>, JsValue> {
    let [width, height] = PANEL_PX;
    context.clear_rect(0.0, 0.0, f64::from(width), f64::from(height));
    context.set_fill_style_str("rgba(20, 24, 32, 0.92)");
    context.fill_rect(0.0, 0.0, f64::from(width), f64::from(height));
    let mut rects = Vec::new();
    let (columns, button_w, button_h) = (4, 148.0, 48.0);
    let top = f64::from(height) - 2.0 * (button_h + 10.0) - 6.0;
    for (i, action) in actions.iter().enumerate() {
        let (column, row) = (i % columns, i / columns);
        let x = 12.0 + column as f64 * (button_w + 8.0);
        let y = top + row as f64 * (button_h + 10.0);
        let is_on = *action == Action::Precision && precision;
        context.set_fill_style_str(if is_on { "#3d7be0" } else { "#394256" });
        context.fill_rect(x, y, button_w, button_h);
        context.set_fill_style_str("#ffffff");
        context.set_font("20px sans-serif");
        context.fill_text(action.label(), x + 10.0, y + 31.0)?;
        rects.push(ButtonRect {
            action: *action,
            min: [x / f64::from(width), y / f64::from(height)],
            max: [
                (x + button_w) / f64::from(width),
                (y + button_h) / f64::from(height),
            ],
        });
    }
    Ok(rects)
}

/// One controller as the frame's start saw it.
struct HandInput {
    is_right: bool,
    /// Thumbstick deflection (x right, y back), dead zone applied.
    stick: (f64, f64),
    buttons: Vec<bool>,
    /// The pointing ray's pose, floor space.
    ray: Option<RigidTransform>,
    /// The grip's pose, floor space.
    grip: Option<RigidTransform>,
}

/// One eye as the frame's start saw it.
struct ViewInput {
    viewport: [i32; 4],
    projection: DMat4,
    view_from_floor: DMat4,
}

/// Everything a frame needs from the WebXR runtime, read once at its start, so the rest of the
/// frame is our own code (and its cost is measured apart from the runtime's: JavaScript under
/// IWER here, native code in a headset's browser).
struct FrameInput {
    head_m: DVec3,
    hands: Vec<HandInput>,
    views: Vec<ViewInput>,
    framebuffer: Option<web_sys::WebGlFramebuffer>,
}

fn read_hand(source: &XrInputSource, frame: &XrFrame, space: &XrReferenceSpace) -> HandInput {
    let (stick, buttons) = match source.gamepad() {
        Some(gamepad) => {
            let gamepad: web_sys::Gamepad = gamepad.unchecked_into();
            let axes = gamepad.axes();
            let axis = |i: u32| axes.get(i).as_f64().unwrap_or(0.0);
            let dead = |v: f64| if v.abs() < STICK_DEAD_ZONE { 0.0 } else { v };
            let buttons = gamepad
                .buttons()
                .iter()
                .map(|b| {
                    let button: web_sys::GamepadButton = b.unchecked_into();
                    button.pressed()
                })
                .collect();
            ((dead(axis(2)), dead(axis(3))), buttons)
        }
        None => ((0.0, 0.0), Vec::new()),
    };
    HandInput {
        is_right: source.handedness() == XrHandedness::Right,
        stick,
        buttons,
        ray: frame
            .get_pose(&source.target_ray_space(), space)
            .map(|pose| rigid_from_xr(&pose.transform())),
        grip: source
            .grip_space()
            .and_then(|grip| frame.get_pose(&grip, space))
            .map(|pose| rigid_from_xr(&pose.transform())),
    }
}

fn read_frame(xr: &XrState, frame: &XrFrame) -> Option<FrameInput> {
    let viewer: XrViewerPose = frame.get_viewer_pose(&xr.space)?;
    let sources = xr.session.input_sources();
    let hands = (0..sources.length())
        .filter_map(|i| sources.get(i))
        .map(|source| read_hand(&source.unchecked_into(), frame, &xr.space))
        .collect();
    let views = viewer
        .views()
        .iter()
        .filter_map(|view| {
            let view: XrView = view.unchecked_into();
            let viewport = xr.layer.get_viewport(&view)?;
            Some(ViewInput {
                viewport: [
                    viewport.x(),
                    viewport.y(),
                    viewport.width(),
                    viewport.height(),
                ],
                projection: mat4_from(&view.projection_matrix()),
                view_from_floor: mat4_from(&view.transform().inverse().matrix()),
            })
        })
        .collect();
    Some(FrameInput {
        head_m: rigid_from_xr(&viewer.transform()).translation_m,
        hands,
        views,
        framebuffer: xr.layer.framebuffer(),
    })
}

fn on_frame(app: &AppRef, state: &Rc<RefCell<XrState>>, time_ms: f64, frame: &XrFrame) {
    let mut timer = FrameTimer::start(now_ms());
    let mut xr = state.borrow_mut();
    let Some(input) = read_frame(&xr, frame) else {
        return;
    };
    timer.end(Phase::Runtime, now_ms());
    let dt_s = xr
        .last_time_ms
        .map_or(0.0, |last| ((time_ms - last) / 1000.0).clamp(0.0, 0.1));
    xr.last_time_ms = Some(time_ms);
    let head_m = input.head_m;

    // Input: poses, sticks, buttons.
    let mut pending_actions = Vec::new();
    xr.right_ray = None;
    for hand in &input.hands {
        let is_right = hand.is_right;
        let (stick_x, stick_y) = hand.stick;
        let buttons = &hand.buttons;
        if is_right && let Some(ray) = hand.ray {
            xr.right_ray = Some((ray.translation_m, ray.rotation * DVec3::NEG_Z));
        }
        let grip_pose = hand.grip;
        let offset = if is_right { 0 } else { 4 };
        for (button, slot) in [(BUTTON_A, 0), (BUTTON_B, 1)] {
            let pressed = buttons.get(button as usize).copied().unwrap_or(false);
            let was = xr.buttons_down[offset + slot];
            xr.buttons_down[offset + slot] = pressed;
            if pressed && !was && is_right {
                pending_actions.push(if slot == 0 {
                    Action::Precision
                } else {
                    Action::Undo
                });
            }
        }
        if is_right {
            if let (Some(grab), Some(floor_from_hand)) = (xr.camera_grab, grip_pose) {
                let lidar_from_hand = xr.world.lidar_from_floor_pose(&floor_from_hand);
                if xr.last_hand_in_lidar != Some(lidar_from_hand) {
                    xr.last_hand_in_lidar = Some(lidar_from_hand);
                    let mut this = app.borrow_mut();
                    let scale = if this.precision { PRECISION_SCALE } else { 1.0 };
                    let asked = grab.held(&lidar_from_hand, scale).inverse();
                    this.calibration.ask_pose(&asked);
                }
            }
            if stick_x != 0.0 || stick_y != 0.0 {
                let mut this = app.borrow_mut();
                let rate_rad =
                    2_f64.to_radians() * dt_s * if this.precision { PRECISION_SCALE } else { 1.0 };
                let pose = this.calibration.pose();
                let asked = nudge(
                    &nudge(&pose, Dof::Yaw, stick_x * rate_rad),
                    Dof::Pitch,
                    -stick_y * rate_rad,
                );
                this.calibration.ask_pose(&asked);
            }
        } else {
            if let (Some((hand_start, world_start)), Some(hand_now)) = (xr.world_grab, grip_pose) {
                let turned = hand_now.rotation * hand_start.rotation.inverse();
                xr.world = WorldPlacement {
                    rotation: (turned * world_start.rotation).normalize(),
                    origin_m: turned * (world_start.origin_m - hand_start.translation_m)
                        + hand_now.translation_m,
                    scale: world_start.scale,
                };
            }
            if stick_x != 0.0 {
                // Turn the world about the vertical through the head.
                let turn = DQuat::from_rotation_y(-stick_x * 45_f64.to_radians() * dt_s);
                xr.world.rotation = (turn * xr.world.rotation).normalize();
                xr.world.origin_m = head_m + turn * (xr.world.origin_m - head_m);
            }
            if stick_y != 0.0 {
                xr.world.scale_about((-stick_y * dt_s).exp(), head_m);
            }
        }
    }
    if let (Some(id), Some((origin, direction))) = (xr.anchor_grab.clone(), xr.right_ray) {
        let lidar_from_floor = xr.world.floor_from_lidar().inverse();
        let ray = Ray {
            origin_m: lidar_from_floor.transform_point3(origin),
            direction: lidar_from_floor
                .transform_vector3(direction)
                .normalize_or(DVec3::X),
        };
        let mut this = app.borrow_mut();
        if let Some((_, point)) = ray.hit(&this.calibration.ray_index) {
            let is_moved = this
                .calibration
                .anchors()
                .iter()
                .find(|a| a.id == id)
                .is_some_and(|a| (DVec3::from_array(a.point_in_lidar) - point).length() > 1e-3);
            if is_moved {
                this.calibration.move_anchor(&id, point);
            }
        }
    }
    drop(xr);
    timer.end(Phase::Input, now_ms());
    for action in pending_actions {
        App::act(app, action);
    }
    let mut xr = state.borrow_mut();
    let mut this = app.borrow_mut();
    this.pump();
    this.sync_scene();

    // The overlay with the controller ray (the rest of it is rebuilt only when the scene
    // changed), and the panel when its content changed.
    let mut lines = this.overlay_lines().to_vec();
    let lidar_from_floor = xr.world.floor_from_lidar().inverse();
    if let Some((origin, direction)) = xr.right_ray {
        let a = lidar_from_floor.transform_point3(origin);
        let b = lidar_from_floor.transform_point3(origin + direction * 3.0);
        push_segment(&mut lines, a, b, [0.9, 0.9, 1.0, 0.8]);
    }
    this.renderer.set_lines(&lines);
    // The panel: its background and buttons when they change, its text (glyph quads, cheap)
    // when the text or the world moved.
    let panel = this.panel();
    let precision = this.precision;
    let buttons_key = format!("{:?}{precision}", panel.buttons);
    if buttons_key != xr.panel_buttons_key
        && let Ok(rects) = draw_panel(&xr.panel_context, &panel.buttons, precision)
    {
        let quad = panel_quad(&xr.world);
        let _ = this.renderer.set_panel(&xr.panel_canvas, &quad);
        xr.panel_buttons = rects;
        xr.panel_buttons_key = buttons_key;
    }
    let lines: Vec<String> = panel
        .lines()
        .into_iter()
        .take(TEXT_MAX_LINES)
        .map(|line| line.chars().take(TEXT_MAX_CHARS).collect())
        .collect();
    let text_key = (lines.join("\n"), xr.world);
    if xr.panel_text.as_ref() != Some(&text_key) {
        let lidar_from_floor = xr.world.floor_from_lidar().inverse();
        let corners =
            panel_corners_floor(0.002).map(|corner| lidar_from_floor.transform_point3(corner));
        this.renderer
            .set_text(&text::layout(&lines, TEXT_ORIGIN, TEXT_CHAR_SIZE, &corners));
        if xr.panel_text.as_ref().map(|(_, world)| world) != Some(&xr.world) {
            this.renderer.move_panel(&panel_quad(&xr.world));
        }
        xr.panel_text = Some(text_key);
    }

    timer.end(Phase::Update, now_ms());

    // Both eyes.
    let gl = this.renderer.gl().clone();
    gl.bind_framebuffer(Gl::FRAMEBUFFER, input.framebuffer.as_ref());
    gl.clear_color(0.05, 0.06, 0.08, 1.0);
    gl.clear_depth(1.0);
    gl.clear(Gl::COLOR_BUFFER_BIT | Gl::DEPTH_BUFFER_BIT);
    let floor_from_lidar = xr.world.floor_from_lidar();
    let mut num_views = 0;
    for view in &input.views {
        let clip_from_lidar = view.projection * view.view_from_floor * floor_from_lidar;
        let draw = this.view_draw(clip_from_lidar, view.viewport, true);
        this.renderer.draw(&draw);
        this.draw_overlay(Some(clip_from_lidar), draw.viewport_px);
        this.draw_calls_per_view = this.draw_calls(&draw);
        num_views += 1;
    }
    xr.views_last_frame = num_views;
    xr.frames += 1;
    timer.end(Phase::Draw, now_ms());
    this.record_frame(timer);
}
