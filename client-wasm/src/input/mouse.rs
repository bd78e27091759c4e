//! The mouse on the desktop canvas: drag to orbit, pan (middle button, or Shift), turn the
//! camera (right button, or Ctrl) or move it (with Shift too); a click places an anchor; the
//! wheel zooms, or with Alt moves the camera forward and back.

use glam::DVec2;
use wasm_bindgen::JsValue;
use wasm_bindgen::prelude::*;
use web_sys::{HtmlCanvasElement, PointerEvent, WheelEvent};

use crate::app::{App, AppRef, PRECISION_SCALE};
use crate::input::interaction::{Dof, Ray, nudge};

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

/// A press under way: what it does, where it started and where the pointer was last.
#[derive(Debug, Clone, Copy)]
pub struct Drag {
    mode: DragMode,
    start_px: DVec2,
    last_px: DVec2,
    moved: bool,
}

/// Pointer position in canvas CSS pixels and as NDC.
fn pointer_ndc(canvas: &HtmlCanvasElement, x: f64, y: f64) -> (f64, f64) {
    let width = f64::from(canvas.client_width().max(1));
    let height = f64::from(canvas.client_height().max(1));
    (2.0 * x / width - 1.0, 1.0 - 2.0 * y / height)
}

/// Listens on `canvas`: pointer down, move and up, the wheel, and no context menu.
pub(super) fn install(app: &AppRef, canvas: &HtmlCanvasElement) -> Result<(), JsValue> {
    let down = on_pointer_down(app);
    canvas.add_event_listener_with_callback("pointerdown", down.as_ref().unchecked_ref())?;
    down.forget();

    let moved = on_pointer_move(app);
    canvas.add_event_listener_with_callback("pointermove", moved.as_ref().unchecked_ref())?;
    moved.forget();

    let up = on_pointer_up(app);
    canvas.add_event_listener_with_callback("pointerup", up.as_ref().unchecked_ref())?;
    up.forget();

    let no_menu = Closure::<dyn FnMut(web_sys::Event)>::new(|event: web_sys::Event| {
        event.prevent_default();
    });
    canvas.add_event_listener_with_callback("contextmenu", no_menu.as_ref().unchecked_ref())?;
    no_menu.forget();

    let wheel = on_wheel(app);
    canvas.add_event_listener_with_callback("wheel", wheel.as_ref().unchecked_ref())?;
    wheel.forget();
    Ok(())
}

/// A press starts a drag; its button and modifiers say what it does.
fn on_pointer_down(app: &AppRef) -> Closure<dyn FnMut(PointerEvent)> {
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
}

/// A drag past [`CLICK_SLOP_PX`] moves the view or the camera with the pointer.
fn on_pointer_move(app: &AppRef) -> Closure<dyn FnMut(PointerEvent)> {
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
        drag_by(&mut this, drag.mode, delta, fine);
        this.pump();
    })
}

/// What a drag of `delta` pixels does in `mode`; `fine` scales the camera's motion.
fn drag_by(this: &mut App, mode: DragMode, delta: DVec2, fine: f64) {
    match mode {
        DragMode::Orbit => this.orbit.orbit(delta.x, delta.y),
        DragMode::Pan => {
            let height = f64::from(this.canvas.client_height().max(1));
            this.orbit.pan(delta.x, delta.y, height);
        }
        DragMode::RotateCamera => {
            // About 1 mrad per pixel: the image slides with the pointer.
            let k = 0.001 * fine;
            let pose = this.calibration.pose();
            let turned = nudge(&pose, Dof::Yaw, delta.x * k);
            let turned = nudge(&turned, Dof::Pitch, -delta.y * k);
            this.calibration.ask_pose(&turned);
        }
        DragMode::TranslateCamera => {
            let k = 0.002 * fine;
            let pose = this.calibration.pose();
            let moved = nudge(&pose, Dof::X, delta.x * k);
            let moved = nudge(&moved, Dof::Y, delta.y * k);
            this.calibration.ask_pose(&moved);
        }
    }
}

/// A left click that did not drag places an anchor where its ray meets the surface.
fn on_pointer_up(app: &AppRef) -> Closure<dyn FnMut(PointerEvent)> {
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
}

/// The wheel zooms; with Alt it moves the camera forward / back.
fn on_wheel(app: &AppRef) -> Closure<dyn FnMut(WheelEvent)> {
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
}
