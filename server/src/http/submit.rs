//! `POST /jobs/{id}/submit`: delivers exactly the pose the person submits.

use axum::Json;
use axum::body::Bytes;
use axum::extract::State;
use serde::Deserialize;
use xrcal_shared::pose::PoseMatrix;
use xrcal_shared::protocol::{JobResult, JobView};

use super::error::{ApiResult, AppError};
use super::extract::ApiPath;
use super::jobs::job_for_role;
use super::session::{check_holder, load_model};
use super::{AppState, now_ms};
use crate::auth::Principal;
use crate::storage::{Role, SubmitOutcome, rfc3339_ms};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SubmitBody {
    camera_from_lidar: PoseMatrix,
}

/// Submits a pose (the body's, or the session's current one for an empty body).
#[utoipa::path(post, path = "/jobs/{id}/submit", tag = "calibration", params(("id" = String, Path)),
    request_body(content_type = "application/json", description = "{\"camera_from_lidar\": [[4×4]]}, or empty for the session's current pose"),
    responses(
        (status = 200, description = "the delivered job"),
        (status = 400, description = "bad JSON or not a rigid transform"),
        (status = 409, description = "not the claim holder"),
    ))]
pub async fn submit(
    State(state): State<AppState>,
    principal: Principal,
    ApiPath(job_id): ApiPath<String>,
    body: Bytes,
) -> ApiResult<Json<JobView>> {
    let job = job_for_role(
        &state,
        &principal,
        &job_id,
        &[Role::Staff, Role::Admin],
        "submit results",
    )
    .await?;
    let now = now_ms();
    check_holder(&job, &principal, now)?;
    let camera_from_lidar = if body.iter().all(u8::is_ascii_whitespace) {
        load_model(&state, &job).await?.camera_from_lidar()
    } else {
        let parsed: SubmitBody = serde_json::from_slice(&body).map_err(|e| {
            AppError::bad_request("bad_json", format!("expected {{\"camera_from_lidar\": [[4×4 rigid transform]]}} or an empty body: {e}"))
        })?;
        parsed.camera_from_lidar
    };
    let result = JobResult {
        camera_from_lidar,
        uncertainty: None,
        method: "manual".to_owned(),
        delivered_at: rfc3339_ms(now),
    };
    match state
        .store
        .submit_job(&job_id, &principal.token_id, &result, now)
        .await?
    {
        SubmitOutcome::Delivered(job) => {
            state.notifier.job_changed(&job_id);
            Ok(Json(job.view()))
        }
        SubmitOutcome::NotHolder => Err(AppError::conflict(
            "not_holder",
            "this token does not hold the job's claim",
        )),
        SubmitOutcome::NotFound => Err(AppError::not_found("job")),
        SubmitOutcome::WrongStatus(status) => Err(AppError::conflict(
            "not_claimable",
            format!("the job is {}; it cannot be submitted", status.as_str()),
        )),
    }
}
