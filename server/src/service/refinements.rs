//! Automatic refinement as the session sees it: a request queued from the session's current
//! pose and anchors, its proposal (or failure) offered to the session once.

use xrcal_shared::protocol::{ErrorCode, RefineQueued, ServerFrame};

use super::access::{CALIBRATORS, job_for_role};
use super::claims::check_holder;
use super::sessions::{error_frame, load_model};
use super::{ApiResult, AppState};
use crate::auth::Principal;
use crate::clock::now_ms;
use crate::ids::{IdKind, new_id};
use crate::storage::{RefineRequest, RefinementState};

/// Queues refinement of the session's current pose, with its anchors and the pose the person
/// aligned by hand before pinning them.
pub async fn request(
    state: &AppState,
    principal: &Principal,
    job_id: &str,
) -> ApiResult<RefineQueued> {
    let job = job_for_role(state, principal, job_id, CALIBRATORS, "refine calibrations").await?;
    let now = now_ms();
    check_holder(&job, principal, now)?;
    let model = load_model(state, &job).await?;
    let request = RefineRequest {
        start: model.camera_from_lidar(),
        anchors: model.anchors().to_vec(),
        hand_aligned: Some(model.hand_aligned()),
    };
    let refine_id = new_id(IdKind::Refinement)?;
    state
        .store
        .queue_refinement(&refine_id, job_id, &principal.token_id, &request, now)
        .await?;
    state.notifier.work_added();
    tracing::info!(job_id, refine_id, "refinement queued");
    Ok(RefineQueued {
        refine_id,
        initial: request.start,
    })
}

/// Records that a refinement gave up, so the session can say so.
pub async fn record_failure(state: &AppState, refine_id: &str, message: &str) {
    match state
        .store
        .finish_refinement(refine_id, Err(message), now_ms())
        .await
    {
        Ok(_) => {
            if let Ok(Some(row)) = state.store.get_refinement(refine_id).await {
                state.notifier.job_changed(&row.job_id);
            }
        }
        Err(e) => tracing::warn!(
            error = format!("{e:#}"),
            "recording a refinement failure failed"
        ),
    }
}

/// Offers each finished refinement of a job to one session once: a proposal, or an error
/// frame when it could not run.
#[derive(Debug, Default)]
pub struct ProposalFeed {
    last_sent: Option<String>,
}

impl ProposalFeed {
    /// The frame to send when a refinement finished since the session's last edit and was not
    /// sent on this connection yet.
    pub async fn next_frame(
        &mut self,
        state: &AppState,
        job_id: &str,
    ) -> anyhow::Result<Option<ServerFrame>> {
        let Some(row) = state.store.pending_refinement(job_id).await? else {
            return Ok(None);
        };
        if self.last_sent.as_deref() == Some(row.refine_id.as_str()) {
            return Ok(None);
        }
        let frame = match (row.state, row.proposal) {
            (RefinementState::Done, Some(proposal)) => ServerFrame::Proposal(Box::new(proposal)),
            _ => error_frame(
                ErrorCode::RefineFailed,
                format!(
                    "refinement {} did not run: {}; ask again, or go on by hand",
                    row.refine_id,
                    row.error.as_deref().unwrap_or("unknown error")
                ),
            ),
        };
        self.last_sent = Some(row.refine_id);
        Ok(Some(frame))
    }
}
