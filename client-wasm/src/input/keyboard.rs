//! The keyboard (README.md, "Calibrating"): nudges, the step, undo and redo, anchors, layers,
//! precision. The page's own fields keep their keys.

use wasm_bindgen::JsValue;
use wasm_bindgen::prelude::*;
use web_sys::{KeyboardEvent, Window};

use crate::app::{App, AppRef, NUDGE_STEPS};
use crate::input::interaction::Dof;
use crate::session::calibration::Layers;
use crate::ui::panel::Action;

/// Listens for keys on `window` (outside the page's own fields).
pub(super) fn install(app: &AppRef, window: &Window) -> Result<(), JsValue> {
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

/// The keyboard map (README.md, "Calibrating"): W/S forward/back, A/D left/right, R/F up/down,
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
pub fn toggle(app: &AppRef, change: impl FnOnce(&mut Layers)) {
    change(&mut app.borrow_mut().calibration.layers);
}
