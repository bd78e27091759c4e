//! [`start`] loads a job into a canvas and returns a [`Client`]; the calibration page's buttons,
//! panel and tests go through its methods. [`xr_supported`] says whether the browser offers
//! `immersive-vr`.

use serde_json::json;
use wasm_bindgen::prelude::*;
use web_sys::HtmlCanvasElement;

use crate::app::{App, AppRef, submit};
use crate::input::keyboard::handle_key;
use crate::net::Api;
use crate::ui::panel::Action;

/// A running calibration client.
#[wasm_bindgen]
pub struct Client {
    app: AppRef,
}

/// Loads job `job_id` from the service at `origin` with a staff `token`, claims it, and runs
/// the client in `canvas`.
#[wasm_bindgen]
pub async fn start(
    canvas: HtmlCanvasElement,
    origin: String,
    job_id: String,
    token: String,
) -> Result<Client, JsValue> {
    let app = App::load(canvas, Api { origin, token }, job_id).await?;
    Ok(Client { app })
}

/// Whether the browser offers `immersive-vr`.
#[wasm_bindgen]
pub async fn xr_supported() -> bool {
    crate::xr::is_supported().await
}

fn action_named(name: &str) -> Option<Action> {
    Some(match name {
        "undo" => Action::Undo,
        "redo" => Action::Redo,
        "remove_anchor" => Action::RemoveAnchor,
        "refine" => Action::Refine,
        "accept" => Action::Accept,
        "reject" => Action::Reject,
        "precision" => Action::Precision,
        "submit" => Action::Submit,
        _ => return None,
    })
}

#[wasm_bindgen]
impl Client {
    /// The panel's content as JSON (the page renders it).
    pub fn panel_json(&self) -> String {
        serde_json::to_string(&self.app.borrow().panel()).unwrap_or_default()
    }

    /// Runs a panel button by its snake_case name (`undo`, `refine`, `submit`, …).
    pub fn act(&self, action: &str) -> Result<(), JsValue> {
        let action = action_named(action)
            .ok_or_else(|| JsValue::from_str(&format!("no action named {action}")))?;
        App::act(&self.app, action);
        Ok(())
    }

    /// A key press as the page's keyboard handler sees it; true if it was used.
    pub fn key(&self, key: &str, ctrl: bool) -> bool {
        handle_key(&self.app, key, ctrl)
    }

    /// Sets a layer toggle: `projected_image`, `points`, `points_by_intensity`, `wireframe`,
    /// `camera_model`, `overlay`.
    pub fn set_layer(&self, name: &str, on: bool) -> Result<(), JsValue> {
        let mut app = self.app.borrow_mut();
        let layers = &mut app.calibration.layers;
        match name {
            "projected_image" => layers.projected_image = on,
            "points" => layers.points = on,
            "points_by_intensity" => layers.points_by_intensity = on,
            "wireframe" => layers.wireframe = on,
            "camera_model" => layers.camera_model = on,
            "overlay" => layers.overlay = on,
            _ => return Err(JsValue::from_str(&format!("no layer named {name}"))),
        }
        Ok(())
    }

    /// Enters the immersive session (a promise).
    pub fn enter_xr(&self) -> js_sys::Promise {
        let app = self.app.clone();
        wasm_bindgen_futures::future_to_promise(async move {
            crate::xr::enter(&app).await?;
            Ok(JsValue::UNDEFINED)
        })
    }

    /// Whether an immersive session runs.
    pub fn in_xr(&self) -> bool {
        self.app.borrow().in_xr
    }

    /// Ends the immersive session.
    pub fn exit_xr(&self) {
        crate::xr::exit();
    }

    /// Submits the current pose once every edit is durable (a promise of the job's JSON).
    pub fn submit(&self) -> js_sys::Promise {
        let app = self.app.clone();
        wasm_bindgen_futures::future_to_promise(async move {
            let answer = submit(&app).await?;
            Ok(JsValue::from_str(&answer))
        })
    }

    /// Closes the WebSocket as a network failure would; the client reconnects by itself.
    pub fn drop_connection(&self) {
        self.app.borrow_mut().drop_connection();
    }

    /// The state as JSON, for tests and diagnosis: pose, anchors with residuals, the edit
    /// stream, frame costs, XR.
    pub fn debug_state(&self) -> String {
        let app = self.app.borrow();
        let calibration = &app.calibration;
        let solution = calibration.solution();
        let mut frames = app.frame_cost.summary();
        frames["draw_calls_per_view"] = json!(app.draw_calls_per_view);
        let xr = crate::xr::XR_STATE.with(|state| {
            state.borrow().as_ref().map(|state| {
                let state = state.borrow();
                json!({
                    "frames": state.frames,
                    "views_last_frame": state.views_last_frame,
                    "camera_grabbed": state.camera_grab.is_some(),
                    "world_scale": state.world.scale,
                    "floor_from_lidar": state.world.floor_from_lidar().to_cols_array(),
                    "buttons": state.panel_button_centres().iter().map(|(action, centre)| json!({
                        "action": action,
                        "centre_floor_m": centre.to_array(),
                    })).collect::<Vec<_>>(),
                })
            })
        });
        json!({
            "camera_from_lidar": calibration.pose_matrix(),
            "anchors": calibration.anchors(),
            "residuals_px": solution.residuals_px,
            "dof_left": solution.dof_left,
            "status": calibration.stream.status().label(),
            "unacknowledged": calibration.stream.unacknowledged(),
            "acked": calibration.stream.acked(),
            "has_state": calibration.has_state,
            "connections": app.socket.connections(),
            "precision": app.precision,
            "in_xr": app.in_xr,
            "last_error": calibration.last_error,
            "proposal": calibration.proposal,
            "mesh": {
                "vertices": calibration.mesh.vertices_m.len(),
                "triangles": calibration.mesh.triangles.len(),
            },
            "frames": frames,
            "xr": xr,
        })
        .to_string()
    }

    /// Where a lidar-frame point appears on the canvas in the desktop view, CSS pixels (tests
    /// aim the mouse with it); `null` if behind the viewer.
    pub fn screen_of(&self, x: f64, y: f64, z: f64) -> Option<Vec<f64>> {
        let app = self.app.borrow();
        let width = f64::from(app.canvas.client_width().max(1));
        let height = f64::from(app.canvas.client_height().max(1));
        let clip = app.orbit.clip_from_lidar(width / height) * glam::DVec4::new(x, y, z, 1.0);
        (clip.w > 0.0).then(|| {
            vec![
                (clip.x / clip.w + 1.0) / 2.0 * width,
                (1.0 - clip.y / clip.w) / 2.0 * height,
            ]
        })
    }
}
