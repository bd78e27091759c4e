//! `POST /jobs/{id}/refine`: queues automatic refinement from the session's current pose and
//! anchors; the proposal reaches the session (see `session.rs`).

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use xrcal_shared::protocol::RefineQueued;

use super::extract::ApiPath;
use crate::auth::Principal;
use crate::service::{ApiResult, AppState, refinements};

/// Queues refinement of the session's current pose.
#[utoipa::path(post, path = "/jobs/{id}/refine", tag = "calibration", params(("id" = String, Path)),
    responses(
        (status = 202, description = "queued: {\"refine_id\", \"initial\"}; the proposal arrives on the session's WebSocket"),
        (status = 409, description = "not the claim holder"),
        (status = 404, description = "unknown job"),
    ))]
pub async fn refine(
    State(state): State<AppState>,
    principal: Principal,
    ApiPath(job_id): ApiPath<String>,
) -> ApiResult<(StatusCode, Json<RefineQueued>)> {
    let queued = refinements::request(&state, &principal, &job_id).await?;
    Ok((StatusCode::ACCEPTED, Json(queued)))
}
