//! Submission: delivers exactly the pose the person submits, with how it was made.

use xrcal_shared::pose::PoseMatrix;
use xrcal_shared::protocol::{
    AnchorResidual, ErrorCode, JobResult, JobView, PoseSource, RefinementUsed, ResultMethod,
    SessionModel,
};

use super::access::{CALIBRATORS, job_for_role};
use super::claims::check_holder;
use super::sessions::load_model;
use super::{ApiResult, AppError, AppState};
use crate::auth::Principal;
use crate::clock::now_ms;
use crate::storage::{JobRecord, RefinementState, SubmitOutcome};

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
    let pose = pose?;
    let model = load_model(state, &job).await?;
    let camera_from_lidar = pose.unwrap_or_else(|| model.camera_from_lidar());
    let result = made_how(state, &job, &model, camera_from_lidar).await?;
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

/// The result for `camera_from_lidar` with its provenance: the method from where the
/// session's pose came from (a pose in the body that is not the session's is the person's own,
/// `manual`), the refinement behind it, its uncertainty when the pose is exactly that
/// refinement's proposal, and every anchor's residual. `submitted_by` and `delivered_at` are
/// the store's to fill in.
async fn made_how(
    state: &AppState,
    job: &JobRecord,
    model: &SessionModel,
    camera_from_lidar: PoseMatrix,
) -> anyhow::Result<JobResult> {
    let source = if camera_from_lidar == model.camera_from_lidar() {
        model.pose_source().clone()
    } else if camera_from_lidar == job.initial_pose {
        PoseSource::Initial
    } else {
        PoseSource::Hand
    };
    let last_accepted = match &source {
        PoseSource::Proposal { refine_id } => Some(refine_id.as_str()),
        PoseSource::Hand if camera_from_lidar == model.camera_from_lidar() => model.last_accepted(),
        _ => None,
    };
    let refinement = match last_accepted {
        Some(refine_id) => state.store.get_refinement(refine_id).await?,
        None => None,
    };
    let proposal = refinement
        .as_ref()
        .filter(|r| r.state == RefinementState::Done)
        .and_then(|r| r.proposal.clone());
    let refined_from_guess = refinement
        .as_ref()
        .is_some_and(|r| r.request.start == job.initial_pose && r.request.anchors.is_empty());
    let method = ResultMethod::of_session(&source, last_accepted, refined_from_guess);
    // The refinement's uncertainty describes its proposal, not a pose moved by hand after it.
    let delivered_proposal = proposal.as_ref().filter(|p| {
        matches!(source, PoseSource::Proposal { .. }) && p.camera_from_lidar == camera_from_lidar
    });
    Ok(JobResult {
        camera_from_lidar,
        uncertainty: delivered_proposal.map(|p| p.uncertainty),
        covariance: delivered_proposal.and_then(|p| p.covariance),
        method,
        refinement: refinement
            .as_ref()
            .zip(proposal.as_ref())
            .map(|(r, p)| RefinementUsed {
                refine_id: r.refine_id.clone(),
                initial: r.request.start,
                anchors: r.request.anchors.len(),
                cost_initial: p.cost_initial,
                cost_final: p.cost_final,
            }),
        anchors: model
            .anchors()
            .iter()
            .map(|a| AnchorResidual::at(a, &job.camera_model, &camera_from_lidar))
            .collect(),
        submitted_by: None,
        delivered_at: String::new(),
    })
}
