//! `POST /jobs/{id}/submit`: delivers exactly the pose the person submits.

use axum::Json;
use axum::extract::State;
use serde::Deserialize;
use xrcal_shared::pose::PoseMatrix;
use xrcal_shared::protocol::{ErrorCode, JobView, check_pose};

use super::extract::{ApiBytes, ApiPath};
use crate::auth::Principal;
use crate::service::{ApiResult, AppError, AppState, submissions};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SubmitBody {
    camera_from_lidar: PoseMatrix,
}

/// The submitted pose, or `None` for an empty body (the session's current pose).
fn submitted_pose(body: &[u8]) -> Result<Option<PoseMatrix>, AppError> {
    if body.iter().all(u8::is_ascii_whitespace) {
        return Ok(None);
    }
    let parsed: SubmitBody = serde_json::from_slice(body).map_err(|e| {
        AppError::new(
            ErrorCode::BadJson,
            format!(
                "expected {{\"camera_from_lidar\": [[4×4 rigid transform]]}} or an empty body: {e}"
            ),
        )
    })?;
    check_pose(&parsed.camera_from_lidar)
        .map_err(|e| AppError::new(ErrorCode::BadJson, e.to_string()))?;
    Ok(Some(parsed.camera_from_lidar))
}

/// Submits a pose (the body's, or the session's current one for an empty body).
#[utoipa::path(post, path = "/jobs/{id}/submit", tag = "calibration", params(("id" = String, Path)),
    request_body(content_type = "application/json", description = "{\"camera_from_lidar\": [[4×4]]}, or empty for the session's current pose"),
    responses(
        (status = 200, description = "the delivered job"),
        (status = 400, description = "bad JSON or not a rigid transform"),
        (status = 409, description = "not the claim holder"),
        (status = 413, description = "a body over 2 MiB"),
    ))]
pub async fn submit(
    State(state): State<AppState>,
    principal: Principal,
    ApiPath(job_id): ApiPath<String>,
    ApiBytes(body): ApiBytes,
) -> ApiResult<Json<JobView>> {
    let view = submissions::submit(&state, &principal, &job_id, submitted_pose(&body)).await?;
    Ok(Json(view))
}
