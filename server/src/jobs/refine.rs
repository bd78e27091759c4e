//! The refinement job: refine a session's pose against its scan and store the proposal, which
//! reaches the session (the person accepts it as a pose edit, or ignores it).

use serde::{Deserialize, Serialize};
use xrcal_shared::pose::PoseMatrix;
use xrcal_shared::protocol::{Anchor, Proposal};
use xrcal_shared::refine::{RefineInput, RefineOptions, refine};
use xrcal_shared::scan::ScanLimits;

use super::WorkError;
use crate::http::{AppState, now_ms};
use crate::ingest::decode_mcap;
use crate::storage::{RefinementState, WorkItem};

/// What a refinement starts from: the session's pose and anchors when it was asked for.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RefineRequest {
    /// The pose to refine.
    pub start: PoseMatrix,
    /// The person's anchors (a prior the result must respect).
    pub anchors: Vec<Anchor>,
    /// The pose the person aligned by hand before pinning the anchors (absent in requests
    /// queued before it was recorded).
    #[serde(default)]
    pub hand_aligned: Option<PoseMatrix>,
}

/// Refines the request `item.subject` (a `refine_id`).
pub async fn run(state: &AppState, item: &WorkItem) -> Result<(), WorkError> {
    let refine_id = item.subject.clone();
    let transient = WorkError::Transient;
    let permanent = |e: anyhow::Error| WorkError::Permanent(e);
    let request_row = state
        .store
        .get_refinement(&refine_id)
        .await
        .map_err(transient)?
        .ok_or_else(|| permanent(anyhow::anyhow!("refinement {refine_id} has no row")))?;
    if request_row.state != RefinementState::Queued {
        return Ok(()); // finished by an earlier attempt that died before completing its work
    }
    let request: RefineRequest =
        serde_json::from_str(&request_row.request_json).map_err(|e| permanent(e.into()))?;
    let job = state
        .store
        .get_job(&request_row.job_id)
        .await
        .map_err(transient)?
        .ok_or_else(|| permanent(anyhow::anyhow!("job {} is gone", request_row.job_id)))?;
    let scan = state
        .store
        .get_scan(&job.scan_id)
        .await
        .map_err(transient)?
        .ok_or_else(|| permanent(anyhow::anyhow!("scan {} has no row", job.scan_id)))?;
    let bytes = state
        .blobs
        .get(&scan.blob_key)
        .await
        .map_err(transient)?
        .ok_or_else(|| {
            permanent(anyhow::anyhow!(
                "the blob {} of scan {} is missing",
                scan.blob_key,
                job.scan_id
            ))
        })?;
    let camera_name = job.camera.clone();
    let id = refine_id.clone();
    let proposal = tokio::task::spawn_blocking(move || -> anyhow::Result<Proposal> {
        let decoded = decode_mcap(&bytes, &ScanLimits::default())?;
        let camera = decoded
            .cameras
            .iter()
            .find(|c| c.name == camera_name)
            .ok_or_else(|| anyhow::anyhow!("the scan has no camera '{camera_name}'"))?;
        let outcome = refine(
            &RefineInput {
                cloud: &decoded.lidar,
                image: &camera.image,
                camera: &camera.model,
                start: request.start.transform(),
                anchors: &request.anchors,
                hand_aligned: request.hand_aligned.map(|p| p.transform()),
            },
            &RefineOptions::default(),
        );
        Ok(Proposal {
            refine_id: id,
            initial: request.start,
            // Where refinement returns the start (a refusal, no improvement), the proposal is
            // exactly the matrix asked about, not its round trip through a quaternion.
            camera_from_lidar: if outcome.camera_from_lidar == request.start.transform() {
                request.start
            } else {
                PoseMatrix::from(outcome.camera_from_lidar)
            },
            cost_initial: outcome.cost_initial,
            cost_final: outcome.cost_final,
            uncertainty: outcome.uncertainty,
            refused: outcome.refused,
        })
    })
    .await
    .map_err(|e| WorkError::Transient(e.into()))?
    .map_err(permanent)?;
    let proposal_json = serde_json::to_string(&proposal).map_err(|e| permanent(e.into()))?;
    state
        .store
        .finish_refinement(&refine_id, Ok(&proposal_json), now_ms())
        .await
        .map_err(transient)?;
    state.notifier.job_changed(&request_row.job_id);
    Ok(())
}

/// Records that a refinement gave up, so the session can say so.
pub async fn fail(state: &AppState, refine_id: &str, message: &str) {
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
