//! Claims: one person at a time holds a job, on a lease that expires when abandoned.

use xrcal_shared::protocol::{ErrorCode, JobView};

use super::access::{CALIBRATORS, job_for_role};
use super::{ApiResult, AppError, AppState};
use crate::auth::Principal;
use crate::clock::{millis, now_ms};
use crate::storage::{ClaimOutcome, JobRecord};

/// Refuses unless `principal` holds the job's live claim at `now`.
pub fn check_holder(job: &JobRecord, principal: &Principal, now: i64) -> ApiResult<()> {
    let holds = job.claimed_by.as_deref() == Some(principal.token_id.as_str())
        && job.claim_expires_at_ms.is_some_and(|t| t > now);
    if holds {
        Ok(())
    } else {
        Err(AppError::new(
            ErrorCode::NotHolder,
            "claim the job first (POST /api/v1/jobs/{id}/claim); your claim may have expired",
        ))
    }
}

/// Claims a ready job (or renews one's own claim).
pub async fn claim(state: &AppState, principal: &Principal, job_id: &str) -> ApiResult<JobView> {
    job_for_role(state, principal, job_id, CALIBRATORS, "claim jobs").await?;
    let lease_ms = millis(state.config.session.claim_lease);
    match state
        .store
        .claim_job(
            job_id,
            &principal.token_id,
            &principal.name,
            now_ms(),
            lease_ms,
        )
        .await?
    {
        ClaimOutcome::Claimed(job) => {
            state.notifier.job_changed(job_id);
            Ok(job.view())
        }
        ClaimOutcome::HeldByOther {
            holder,
            expires_at_ms,
        } => {
            let minutes = (expires_at_ms - now_ms()).max(0) / 60_000;
            Err(AppError::new(
                ErrorCode::ClaimedByOther,
                format!(
                    "{holder} holds this job (the claim expires in {minutes} min unless renewed); pick another job"
                ),
            ))
        }
        ClaimOutcome::NotClaimable(status) => Err(AppError::new(
            ErrorCode::NotClaimable,
            format!(
                "the job is {}; only ready jobs can be claimed",
                status.as_str()
            ),
        )),
        ClaimOutcome::NotFound => Err(AppError::not_found("job")),
    }
}

/// Gives a claim back; the job is ready again.
pub async fn release(state: &AppState, principal: &Principal, job_id: &str) -> ApiResult<JobView> {
    job_for_role(state, principal, job_id, CALIBRATORS, "release jobs").await?;
    if !state
        .store
        .release_job(job_id, &principal.token_id, now_ms())
        .await?
    {
        return Err(AppError::new(
            ErrorCode::NotHolder,
            "this token does not hold the job's claim",
        ));
    }
    state.notifier.job_changed(job_id);
    let job = state
        .store
        .get_job(job_id)
        .await?
        .ok_or_else(|| AppError::not_found("job"))?;
    Ok(job.view())
}
