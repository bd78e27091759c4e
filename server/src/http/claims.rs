//! `POST /jobs/{id}/claim` and `/release`: one person at a time, expiring when abandoned.

use axum::Json;
use axum::extract::State;
use xrcal_shared::protocol::JobView;

use super::extract::ApiPath;
use crate::auth::Principal;
use crate::service::{ApiResult, AppState, claims};

/// Claims a ready job (or renews one's own claim).
#[utoipa::path(post, path = "/jobs/{id}/claim", tag = "calibration", params(("id" = String, Path)),
    responses(
        (status = 200, description = "the claimed job"),
        (status = 409, description = "claimed_by_other (the message names the holder) or not_claimable"),
        (status = 404, description = "unknown job"),
    ))]
pub async fn claim(
    State(state): State<AppState>,
    principal: Principal,
    ApiPath(job_id): ApiPath<String>,
) -> ApiResult<Json<JobView>> {
    Ok(Json(claims::claim(&state, &principal, &job_id).await?))
}

/// Gives a claim back; the job is ready again.
#[utoipa::path(post, path = "/jobs/{id}/release", tag = "calibration", params(("id" = String, Path)),
    responses((status = 200, description = "the job, ready again"), (status = 409, description = "not held by this token")))]
pub async fn release(
    State(state): State<AppState>,
    principal: Principal,
    ApiPath(job_id): ApiPath<String>,
) -> ApiResult<Json<JobView>> {
    Ok(Json(claims::release(&state, &principal, &job_id).await?))
}
