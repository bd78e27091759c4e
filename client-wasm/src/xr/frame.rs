//! The XR frame loop: each frame reads the WebXR runtime once, applies the controllers, runs the
//! actions they pressed, brings the scene, the controller's ray and the panel up to date, and
//! draws both eyes; each phase's CPU time goes to the benchmark.

use std::cell::RefCell;
use std::rc::Rc;

use wasm_bindgen::prelude::*;
use web_sys::{WebGl2RenderingContext as Gl, XrFrame};

use super::runtime::{FrameInput, read_frame};
use super::{XR_STATE, XrState, controllers, panel};
use crate::app::{App, AppRef};
use crate::browser::now_ms;
use crate::render::geometry::push_segment;
use crate::ui::frame_cost::{FrameTimer, Phase};

/// Asks for the next frame; each frame asks for the one after while the session runs.
pub(super) fn request_frame(app: &AppRef, state: &Rc<RefCell<XrState>>) {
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

    // Input: poses, sticks, buttons.
    let pending_actions = controllers::apply_hands(app, &mut xr, &input.hands, input.head_m, dt_s);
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
    set_lines_with_ray(&mut this, &xr);
    panel::update(&mut this, &mut xr);
    timer.end(Phase::Update, now_ms());

    draw_views(&mut this, &mut xr, &input);
    timer.end(Phase::Draw, now_ms());
    this.record_frame(timer);
}

/// The line overlay as of the last scene update, with the right controller's ray added.
fn set_lines_with_ray(this: &mut App, xr: &XrState) {
    let mut lines = this.overlay_lines().to_vec();
    let lidar_from_floor = xr.world.floor_from_lidar().inverse();
    if let Some((origin, direction)) = xr.right_ray {
        let a = lidar_from_floor.transform_point3(origin);
        let b = lidar_from_floor.transform_point3(origin + direction * 3.0);
        push_segment(&mut lines, a, b, [0.9, 0.9, 1.0, 0.8]);
    }
    this.renderer.set_lines(&lines);
}

/// Both eyes, into the layer's framebuffer.
fn draw_views(this: &mut App, xr: &mut XrState, input: &FrameInput) {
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
}
