//! The panel's actions (the buttons of both modes), placing an anchor, and the two requests that
//! wait for the server to hold every edit first: refine and submit.

use wasm_bindgen::JsValue;
use xrcal_shared::protocol::routes::{JobEndpoint, Route};

use super::{App, AppRef};
use crate::browser::sleep_ms;
use crate::input::interaction::Ray;
use crate::ui::panel::Action;

impl App {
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
                    let result = api
                        .post(&Route::JobPart(&job, JobEndpoint::Refine).path(), None)
                        .await;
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
    let answer = api
        .post(
            &Route::JobPart(&job, JobEndpoint::Submit).path(),
            Some(&body),
        )
        .await?;
    app.borrow_mut().calibration.last_error = Some("submitted: the vehicle has its pose".into());
    Ok(answer)
}
