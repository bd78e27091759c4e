//! `POST /jobs/{id}/claim` and `/release`: one person at a time, expiring when abandoned.

use axum::Json;
use axum::extract::State;
use xrcal_shared::protocol::JobView;

use super::error::{ApiResult, AppError};
use super::extract::ApiPath;
use super::jobs::job_for_role;
use super::{AppState, millis, now_ms};
use crate::auth::Principal;
use crate::storage::{ClaimOutcome, Role};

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
    job_for_role(
        &state,
        &principal,
        &job_id,
        &[Role::Staff, Role::Admin],
        "claim jobs",
    )
    .await?;
    let lease_ms = millis(state.config.session.claim_lease);
    match state
        .store
        .claim_job(
            &job_id,
            &principal.token_id,
            &principal.name,
            now_ms(),
            lease_ms,
        )
        .await?
    {
        ClaimOutcome::Claimed(job) => {
            state.notifier.job_changed(&job_id);
            Ok(Json(job.view()))
        }
        ClaimOutcome::HeldByOther {
            holder,
            expires_at_ms,
        } => {
            let minutes = (expires_at_ms - now_ms()).max(0) / 60_000;
            Err(AppError::conflict(
                "claimed_by_other",
                format!(
                    "{holder} holds this job (the claim expires in {minutes} min unless renewed); pick another job"
                ),
            ))
        }
        ClaimOutcome::NotClaimable(status) => Err(AppError::conflict(
            "not_claimable",
            format!(
                "the job is {}; only ready jobs can be claimed",
                status.as_str()
            ),
        )),
        ClaimOutcome::NotFound => Err(AppError::not_found("job")),
    }
}

/// Gives a claim back; the job is ready again.
#[utoipa::path(post, path = "/jobs/{id}/release", tag = "calibration", params(("id" = String, Path)),
    responses((status = 200, description = "the job, ready again"), (status = 409, description = "not held by this token")))]
pub async fn release(
    State(state): State<AppState>,
    principal: Principal,
    ApiPath(job_id): ApiPath<String>,
) -> ApiResult<Json<JobView>> {
    job_for_role(
        &state,
        &principal,
        &job_id,
        &[Role::Staff, Role::Admin],
        "release jobs",
    )
    .await?;
    if !state
        .store
        .release_job(&job_id, &principal.token_id, now_ms())
        .await?
    {
        return Err(AppError::conflict(
            "not_holder",
            "this token does not hold the job's claim",
        ));
    }
    state.notifier.job_changed(&job_id);
    let job = state
        .store
        .get_job(&job_id)
        .await?
        .ok_or_else(|| AppError::not_found("job"))?;
    Ok(Json(job.view()))
}
