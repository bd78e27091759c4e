//! Removes what a crash left behind: scan blobs whose upload was killed between storing the blob
//! and committing its row (the row is the commit point, so such a blob is invisible garbage),
//! and staged upload files. Only leftovers older than `StorageConfig::orphan_age` are touched,
//! so an upload still in progress on another replica keeps its files.

use std::time::{Duration, SystemTime};

use crate::blobs::keys;
use crate::service::AppState;

/// How often the sweep runs after the one at start-up.
const SWEEP_PERIOD: Duration = Duration::from_secs(3600);

/// What one sweep removed.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Swept {
    /// Scan blobs without a row.
    pub orphan_scans: usize,
    /// Staged uploads.
    pub staged: usize,
}

/// Runs one sweep.
pub async fn sweep(state: &AppState) -> anyhow::Result<Swept> {
    let cutoff = SystemTime::now()
        .checked_sub(state.config.storage.orphan_age)
        .unwrap_or(SystemTime::UNIX_EPOCH);
    let mut swept = Swept::default();
    for (key, modified) in state.blobs.list(keys::SCANS_PREFIX).await? {
        if modified <= cutoff && !state.store.scan_blob_is_referenced(&key).await? {
            state.blobs.delete(&key).await?;
            swept.orphan_scans += 1;
        }
    }
    let mut staging = tokio::fs::read_dir(state.blobs.staging_dir()).await?;
    while let Some(entry) = staging.next_entry().await? {
        let metadata = entry.metadata().await?;
        if metadata.is_file() && metadata.modified()? <= cutoff {
            tokio::fs::remove_file(entry.path()).await?;
            swept.staged += 1;
        }
    }
    if swept != Swept::default() {
        tracing::info!(
            orphan_scans = swept.orphan_scans,
            staged = swept.staged,
            "removed what interrupted uploads left"
        );
    }
    Ok(swept)
}

/// Sweeps every [`SWEEP_PERIOD`] (the first sweep is the caller's, before serving).
pub fn spawn_periodic(state: AppState) {
    tokio::spawn(async move {
        loop {
            tokio::time::sleep(SWEEP_PERIOD).await;
            if let Err(e) = sweep(&state).await {
                tracing::warn!(error = format!("{e:#}"), "the blob sweep failed");
            }
        }
    });
}
