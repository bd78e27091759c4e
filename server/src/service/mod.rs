//! The service's operations, one module per concern. The HTTP layer, the workers, the janitor
//! and the demo all call these; none of them calls another's. Each operation takes the
//! [`AppState`] and returns an [`AppError`] with a stable code where it refuses.

pub mod access;
pub mod claims;
pub mod decoding;
pub mod error;
pub mod exports;
pub mod overlays;
pub mod refinements;
pub mod scans;
pub mod sessions;
pub mod submissions;

use std::sync::Arc;

pub use error::{ApiResult, AppError};

use crate::blobs::BlobStore;
use crate::budget::MemoryBudget;
use crate::config::ServiceConfig;
use crate::metrics::{Metrics, RateLimiter};
use crate::notify::Notifier;
use crate::storage::Store;

/// Everything an operation needs: the database, the blobs, the configuration, wake-ups and
/// counters. Cheap to clone.
#[derive(Debug, Clone)]
pub struct AppState {
    /// Jobs, sessions, queue, tokens.
    pub store: Store,
    /// Scans, meshes, images.
    pub blobs: Arc<dyn BlobStore>,
    /// Configuration.
    pub config: Arc<ServiceConfig>,
    /// Wake-ups.
    pub notifier: Notifier,
    /// Counters.
    pub metrics: Arc<Metrics>,
    /// Upload rate limit per token.
    pub upload_limiter: Arc<RateLimiter>,
    /// The calibration sessions open in this process, by job and token.
    pub sessions: Arc<sessions::OpenSessions>,
    /// The heap that work on whole scans may hold together.
    pub scan_memory: Arc<MemoryBudget>,
}

impl AppState {
    /// Wakes long-polls and sessions on every job of a scan.
    pub async fn announce_scan_jobs(&self, scan_id: &str) {
        if let Ok(jobs) = self.store.jobs_for_scan(scan_id).await {
            for job in jobs {
                self.notifier.job_changed(&job.job_id);
            }
        }
    }
}
