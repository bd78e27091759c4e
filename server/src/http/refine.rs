//! `POST /jobs/{id}/refine`: queues automatic refinement from the session's current pose and
//! anchors; the proposal reaches the session (see `session.rs`).

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use xrcal_shared::protocol::RefineQueued;

use super::error::ApiResult;
use super::extract::ApiPath;
use super::jobs::job_for_role;
use super::session::{check_holder, load_model};
use super::{AppState, now_ms};
use crate::auth::{Principal, random_text};
use crate::jobs::refine::RefineRequest;
use crate::storage::Role;

/// Attempts for one refinement (it is cheap to ask again).
const REFINE_MAX_ATTEMPTS: i32 = 3;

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
    let job = job_for_role(
        &state,
        &principal,
        &job_id,
        &[Role::Staff, Role::Admin],
        "refine calibrations",
    )
    .await?;
    let now = now_ms();
    check_holder(&job, &principal, now)?;
    let model = load_model(&state, &job).await?;
    let request = RefineRequest {
        start: model.camera_from_lidar(),
        anchors: model.anchors().to_vec(),
        hand_aligned: Some(model.hand_aligned()),
    };
    let refine_id = format!("ref_{}", random_text(20)?);
    state
        .store
        .queue_refinement(
            &refine_id,
            &job_id,
            &principal.token_id,
            &serde_json::to_string(&request).map_err(anyhow::Error::from)?,
            REFINE_MAX_ATTEMPTS,
            now,
        )
        .await?;
    state.notifier.work_added();
    tracing::info!(job_id, refine_id, "refinement queued");
    Ok((
        StatusCode::ACCEPTED,
        Json(RefineQueued {
            refine_id,
            initial: request.start,
        }),
    ))
}
