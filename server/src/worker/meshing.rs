//! Meshing work: decode the stored scan, mesh the lidar sweep once for all its cameras, store
//! the GLB and each camera's image, and mark the jobs ready.

use xrcal_shared::mesh::{MeshingParams, build_mesh, write_glb};
use xrcal_shared::protocol::{JobStatus, MeshCounts};
use xrcal_shared::scan::encode::encode_png;

use super::WorkError;
use crate::blobs::keys;
use crate::clock::now_ms;
use crate::service::AppState;
use crate::service::decoding::BudgetedScan;
use crate::service::scans::decode_stored_scan;

/// Meshes the scan `scan_id`.
pub async fn run(state: &AppState, scan_id: &str) -> Result<(), WorkError> {
    let scan_id = scan_id.to_owned();
    let transient = WorkError::Transient;
    state
        .store
        .set_scan_jobs_status(
            &scan_id,
            &[JobStatus::Received],
            JobStatus::Meshing,
            None,
            now_ms(),
        )
        .await
        .map_err(transient)?;
    state.announce_scan_jobs(&scan_id).await;
    let decoded = decode_stored_scan(state, &scan_id).await?;
    let delay = state.config.queue.fault_mesh_delay;
    if !delay.is_zero() {
        tokio::time::sleep(delay).await;
    }
    let computed = tokio::task::spawn_blocking(move || -> anyhow::Result<_> {
        // The reservation lives as long as the scan.
        let BudgetedScan {
            scan: decoded,
            reservation: _held,
        } = decoded;
        let mesh = build_mesh(&decoded.lidar, &MeshingParams::default())?;
        let glb = write_glb(&mesh);
        let images = decoded
            .cameras
            .iter()
            .map(|c| Ok((c.name.clone(), encode_png(&c.image)?)))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let counts = MeshCounts {
            vertices: mesh.vertices_m.len() as u64,
            triangles: mesh.triangles.len() as u64,
        };
        Ok((counts, glb, images))
    })
    .await
    .map_err(|e| WorkError::Transient(e.into()))?;
    let (counts, glb, images) = computed.map_err(WorkError::Permanent)?;
    state
        .blobs
        .put_bytes(&keys::mesh(&scan_id), glb)
        .await
        .map_err(transient)?;
    let jobs = state
        .store
        .jobs_for_scan(&scan_id)
        .await
        .map_err(transient)?;
    let mut image_keys = Vec::new();
    for (camera, png) in images {
        if let Some(job) = jobs.iter().find(|j| j.camera == camera) {
            let key = keys::image(&job.job_id);
            state.blobs.put_bytes(&key, png).await.map_err(transient)?;
            image_keys.push((job.job_id.clone(), key));
        }
    }
    state
        .store
        .finish_meshing(&scan_id, counts, &image_keys, now_ms())
        .await
        .map_err(transient)?;
    state.announce_scan_jobs(&scan_id).await;
    tracing::info!(
        vertices = counts.vertices,
        triangles = counts.triangles,
        "meshed"
    );
    Ok(())
}
