//! Accepting a scan: a staged upload is decoded and validated, then its blob and its rows (the
//! scan, one job per camera, the meshing work) are committed, the blob first. Nothing is
//! stored for a refused scan.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use xrcal_shared::pose::PoseMatrix;
use xrcal_shared::protocol::UploadResponse;
use xrcal_shared::scan::tf::{self, LidarMount};
use xrcal_shared::scan::{Scan, ScanLimits};

use super::decoding::{BudgetedScan, decode_within_budget};
use super::{AppError, AppState};
use crate::blobs::keys;
use crate::clock::now_ms;
use crate::ids::{IdKind, new_id};
use crate::ingest::IngestError;
use crate::storage::{InsertScan, JobFrames, NewJob, NewScan};

/// A scan streamed to a staging file, not yet committed.
#[derive(Debug)]
pub struct StagedScan {
    /// The staging file; deleted or moved by [`commit_scan`].
    pub path: PathBuf,
    /// Its size.
    pub size_bytes: u64,
    /// Its SHA-256, hex.
    pub sha256_hex: String,
}

/// Why a scan was not stored.
#[derive(Debug)]
pub enum CommitError {
    /// The scan is unusable (4xx).
    Invalid(IngestError),
    /// The server failed (5xx).
    Internal(anyhow::Error),
}

impl From<CommitError> for AppError {
    fn from(e: CommitError) -> Self {
        match e {
            CommitError::Invalid(e) => AppError::with_status(422, e.code(), e.to_string()),
            CommitError::Internal(e) => AppError::internal(&e),
        }
    }
}

/// Removes a staging file, logging (not failing) when that does not work.
pub fn remove_quietly(path: &Path) {
    if let Err(e) = std::fs::remove_file(path)
        && e.kind() != std::io::ErrorKind::NotFound
    {
        tracing::warn!(path = %path.display(), error = %e, "could not remove a staging file");
    }
}

fn jobs_for(scan: &Scan) -> Result<Vec<NewJob>, anyhow::Error> {
    scan.cameras
        .iter()
        .map(|camera| {
            Ok(NewJob {
                job_id: new_id(IdKind::Job)?,
                camera: camera.name.clone(),
                camera_model: camera.model,
                initial_pose: PoseMatrix::from(camera.camera_from_lidar_guess),
                frames: JobFrames {
                    lidar_frame: scan.lidar.frame_id.clone(),
                    camera_frame: camera.name.clone(),
                    lidar_topic: scan.lidar_topic.clone(),
                    image_topic: camera.image_topic.clone(),
                    lidar_mount: tf::lidar_mount(
                        &scan.transforms,
                        &scan.lidar.frame_id,
                        &camera.name,
                    )
                    .map(|mount| LidarMount {
                        parent_frame: mount.parent_frame.to_owned(),
                        parent_from_camera: mount.parent_from_camera,
                    }),
                },
            })
        })
        .collect()
}

/// Decodes a staged scan and, when valid, stores it with one job per camera. With an
/// idempotency key seen before, returns the first answer and stores nothing new.
/// Returns the answer and whether it created the scan.
pub async fn commit_scan(
    state: &AppState,
    vehicle_id: &str,
    idempotency_key: Option<&str>,
    staged: StagedScan,
) -> Result<(UploadResponse, bool), CommitError> {
    let limits = ScanLimits {
        max_file_bytes: state.config.upload.max_bytes,
        ..ScanLimits::default()
    };
    let path = staged.path.clone();
    let budget = Arc::clone(&state.scan_memory);
    let size_bytes = staged.size_bytes;
    let decoded = tokio::task::spawn_blocking(move || {
        decode_within_budget(&budget, size_bytes, || Ok(std::fs::read(&path)?), &limits)
    })
    .await
    .map_err(|e| CommitError::Internal(e.into()))
    .and_then(|r| r.map_err(CommitError::Internal));
    let decoded = match decoded {
        Ok(Ok(decoded)) => decoded,
        Ok(Err(invalid)) => {
            remove_quietly(&staged.path);
            return Err(CommitError::Invalid(invalid));
        }
        Err(e) => {
            remove_quietly(&staged.path);
            return Err(e);
        }
    };
    let result = store_scan(state, vehicle_id, idempotency_key, &staged, &decoded.scan).await;
    drop(decoded);
    remove_quietly(&staged.path);
    result.map_err(CommitError::Internal)
}

/// Why a stored scan's bytes could not be read.
#[derive(Debug, thiserror::Error)]
pub enum StoredScanError {
    /// The row or its blob is gone: reading again will not help.
    #[error("{0}")]
    Missing(String),
    /// The database or the blob store failed: worth retrying.
    #[error(transparent)]
    Unavailable(#[from] anyhow::Error),
    /// The stored file no longer decodes (it did at upload): reading again will not help.
    #[error("the stored scan does not decode: {0}")]
    Invalid(IngestError),
}

/// A stored scan, decoded within the server's memory budget (waiting for its share).
pub async fn decode_stored_scan(
    state: &AppState,
    scan_id: &str,
) -> Result<BudgetedScan, StoredScanError> {
    let scan = state
        .store
        .get_scan(scan_id)
        .await?
        .ok_or_else(|| StoredScanError::Missing(format!("scan {scan_id} has no row")))?;
    let blobs = Arc::clone(&state.blobs);
    let budget = Arc::clone(&state.scan_memory);
    let runtime = tokio::runtime::Handle::current();
    let size_hint = u64::try_from(scan.size_bytes).unwrap_or(0);
    let key = scan.blob_key.clone();
    let decoded = tokio::task::spawn_blocking(move || {
        decode_within_budget(
            &budget,
            size_hint,
            || {
                runtime
                    .block_on(blobs.get(&key))?
                    .ok_or_else(|| anyhow::Error::new(MissingBlob(key.clone())))
            },
            &ScanLimits::default(),
        )
    })
    .await
    .map_err(|e| StoredScanError::Unavailable(e.into()))?;
    match decoded {
        Ok(Ok(decoded)) => Ok(decoded),
        Ok(Err(invalid)) => Err(StoredScanError::Invalid(invalid)),
        Err(e) => Err(match e.downcast::<MissingBlob>() {
            Ok(MissingBlob(key)) => {
                StoredScanError::Missing(format!("the blob {key} of scan {scan_id} is missing"))
            }
            Err(e) => StoredScanError::Unavailable(e),
        }),
    }
}

/// A scan row whose blob is gone.
#[derive(Debug, thiserror::Error)]
#[error("the blob {0} is missing")]
struct MissingBlob(String);

/// Commits a decoded scan: its blob first (a crash after it leaves an orphan file, never a row
/// without its blob), then its rows in one transaction.
async fn store_scan(
    state: &AppState,
    vehicle_id: &str,
    idempotency_key: Option<&str>,
    staged: &StagedScan,
    scan: &Scan,
) -> anyhow::Result<(UploadResponse, bool)> {
    let scan_id = new_id(IdKind::Scan)?;
    let blob_key = keys::scan(&scan_id);
    let new_scan = NewScan {
        scan_id,
        vehicle_id: vehicle_id.to_owned(),
        idempotency_key: idempotency_key.map(str::to_owned),
        blob_key: blob_key.clone(),
        size_bytes: i64::try_from(staged.size_bytes)?,
        sha256_hex: staged.sha256_hex.clone(),
        lidar_frame: scan.lidar.frame_id.clone(),
        points: i64::try_from(scan.lidar.len())?,
        created_at_ms: now_ms(),
        jobs: jobs_for(scan)?,
        mesh_max_attempts: state.config.queue.max_attempts,
    };
    state.blobs.put_file(&blob_key, &staged.path).await?;
    match state.store.insert_scan(&new_scan).await {
        Ok(InsertScan::Created(response)) => {
            state.metrics.record_upload(staged.size_bytes);
            state.notifier.work_added();
            Ok((response, true))
        }
        Ok(InsertScan::Existing { response, .. }) => {
            state.blobs.delete(&blob_key).await?;
            Ok((response, false))
        }
        Err(e) => {
            if let Err(cleanup) = state.blobs.delete(&blob_key).await {
                tracing::warn!(
                    error = format!("{cleanup:#}"),
                    "could not remove the blob of a failed upload"
                );
            }
            Err(e)
        }
    }
}
