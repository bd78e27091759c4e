//! Refinement work: refine a session's pose against its scan and store the proposal, which
//! reaches the session (the person accepts it as a pose edit, or ignores it).

use xrcal_shared::pose::PoseMatrix;
use xrcal_shared::protocol::{PoseCovariance, Proposal};
use xrcal_shared::refine::{RefineInput, RefineOptions, refine};

use super::WorkError;
use crate::clock::now_ms;
use crate::service::AppState;
use crate::service::decoding::BudgetedScan;
use crate::service::scans::decode_stored_scan;
use crate::storage::RefinementState;

/// Refines the request `refine_id`.
pub async fn run(state: &AppState, refine_id: &str) -> Result<(), WorkError> {
    let refine_id = refine_id.to_owned();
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
    let request = request_row.request.clone();
    let job = state
        .store
        .get_job(&request_row.job_id)
        .await
        .map_err(transient)?
        .ok_or_else(|| permanent(anyhow::anyhow!("job {} is gone", request_row.job_id)))?;
    let decoded = decode_stored_scan(state, &job.scan_id).await?;
    let camera_name = job.camera.clone();
    let id = refine_id.clone();
    let proposal = tokio::task::spawn_blocking(move || -> anyhow::Result<Proposal> {
        // The reservation lives as long as the scan.
        let BudgetedScan {
            scan: decoded,
            reservation: _held,
        } = decoded;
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
            covariance: Some(PoseCovariance::from_covariance(outcome.covariance)),
            refused: outcome.refused,
        })
    })
    .await
    .map_err(|e| WorkError::Transient(e.into()))?
    .map_err(permanent)?;
    state
        .store
        .finish_refinement(&refine_id, Ok(&proposal), now_ms())
        .await
        .map_err(transient)?;
    state.notifier.job_changed(&request_row.job_id);
    Ok(())
}
