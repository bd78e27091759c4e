//! Submission: delivers exactly the pose the person submits.

use xrcal_shared::pose::PoseMatrix;
use xrcal_shared::protocol::{ErrorCode, JobResult, JobView};

use super::access::{CALIBRATORS, job_for_role};
use super::claims::check_holder;
use super::sessions::load_model;
use super::{ApiResult, AppError, AppState};
use crate::auth::Principal;
use crate::clock::now_ms;
use crate::storage::{SubmitOutcome, rfc3339_ms};

/// Delivers `pose`, or the session's current pose when it is `None`. A `pose` that could not be
/// read is refused only after the claim is checked: a caller without the claim hears that first.
pub async fn submit(
    state: &AppState,
    principal: &Principal,
    job_id: &str,
    pose: ApiResult<Option<PoseMatrix>>,
) -> ApiResult<JobView> {
    let job = job_for_role(state, principal, job_id, CALIBRATORS, "submit results").await?;
    let now = now_ms();
    check_holder(&job, principal, now)?;
    let camera_from_lidar = match pose? {
        Some(pose) => pose,
        None => load_model(state, &job).await?.camera_from_lidar(),
    };
    let result = JobResult {
        camera_from_lidar,
        uncertainty: None,
        method: "manual".to_owned(),
        delivered_at: rfc3339_ms(now),
    };
    match state
        .store
        .submit_job(job_id, &principal.token_id, &result, now)
        .await?
    {
        SubmitOutcome::Delivered(job) => {
            state.notifier.job_changed(job_id);
            Ok(job.view())
        }
        SubmitOutcome::NotHolder => Err(AppError::new(
            ErrorCode::NotHolder,
            "this token does not hold the job's claim",
        )),
        SubmitOutcome::NotFound => Err(AppError::not_found("job")),
        SubmitOutcome::WrongStatus(status) => Err(AppError::new(
            ErrorCode::NotClaimable,
            format!("the job is {}; it cannot be submitted", status.as_str()),
        )),
    }
}
