//! The desktop view: drawn every animation frame while no XR session runs.

use std::cell::RefCell;
use std::rc::Rc;

use wasm_bindgen::prelude::*;
use web_sys::{HtmlCanvasElement, WebGl2RenderingContext as Gl};

use super::{App, AppRef};
use crate::browser::now_ms;
use crate::ui::frame_cost::{FrameTimer, Phase};

impl App {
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

pub(super) fn start_desktop_loop(app: &AppRef) {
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
