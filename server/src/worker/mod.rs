//! Background work: workers claim items from the durable queue with a lease, keep it alive with
//! a heartbeat, and retry failures with exponential backoff. A worker that dies loses its lease
//! and another takes the item over. Each kind of [`Work`] has its module.

use std::time::Duration;

use crate::clock::{millis, now_ms};
use crate::service::AppState;
use crate::service::scans::StoredScanError;
use crate::storage::{Work, WorkFailure, WorkItem};

pub mod meshing;
pub mod refinement;

/// Longest sleep between queue checks when nothing wakes the worker (a missed notification
/// costs at most this).
const POLL_FALLBACK: Duration = Duration::from_secs(5);

/// Why a work item failed.
#[derive(Debug)]
pub enum WorkError {
    /// Worth retrying (IO, a database blip).
    Transient(anyhow::Error),
    /// Will never succeed (the scan cannot be meshed).
    Permanent(anyhow::Error),
}

impl From<StoredScanError> for WorkError {
    fn from(e: StoredScanError) -> Self {
        match e {
            StoredScanError::Missing(message) => WorkError::Permanent(anyhow::anyhow!(message)),
            StoredScanError::Unavailable(e) => WorkError::Transient(e),
            invalid @ StoredScanError::Invalid(_) => {
                WorkError::Permanent(anyhow::Error::new(invalid))
            }
        }
    }
}

/// Starts `state.config.queue.workers` worker tasks.
pub fn spawn_workers(state: &AppState) {
    for index in 0..state.config.queue.workers {
        let state = state.clone();
        let worker_id = format!("{}-{}-{index}", hostname(), std::process::id());
        tokio::spawn(async move { run_worker(state, worker_id).await });
    }
}

fn hostname() -> String {
    std::fs::read_to_string("/etc/hostname")
        .map(|h| h.trim().to_owned())
        .unwrap_or_else(|_| "xrcal".to_owned())
}

async fn run_worker(state: AppState, worker_id: String) {
    let lease_ms = millis(state.config.queue.lease);
    let wake = state.notifier.work();
    loop {
        // Register interest before looking, so work queued in between still wakes us.
        let notified = wake.notified();
        tokio::pin!(notified);
        notified.as_mut().enable();
        match state.store.claim_work(&worker_id, now_ms(), lease_ms).await {
            Ok(Some(item)) => {
                // The wait of an item's first claim: a takeover's is the dead worker's.
                if item.attempts == 1 {
                    let waited_ms = now_ms().saturating_sub(item.due_at_ms);
                    state
                        .metrics
                        .record_queue_wait(u64::try_from(waited_ms).unwrap_or(0));
                }
                run_item(&state, &worker_id, item).await;
                continue;
            }
            Ok(None) => {}
            Err(e) => tracing::warn!(error = format!("{e:#}"), "claiming work failed"),
        }
        let until_due = match state.store.next_work_due(now_ms()).await {
            Ok(Some(due)) => Duration::from_millis(u64::try_from(due - now_ms()).unwrap_or(0)),
            _ => POLL_FALLBACK,
        };
        let _woken_or_due = tokio::time::timeout(until_due.min(POLL_FALLBACK), notified).await;
    }
}

async fn run_item(state: &AppState, worker_id: &str, item: WorkItem) {
    let lease_ms = millis(state.config.queue.lease);
    let heartbeat = {
        let state = state.clone();
        let worker_id = worker_id.to_owned();
        let id = item.id;
        tokio::spawn(async move {
            let period = state.config.queue.lease / 3;
            loop {
                tokio::time::sleep(period).await;
                match state
                    .store
                    .heartbeat_work(id, &worker_id, now_ms(), lease_ms)
                    .await
                {
                    Ok(true) => {}
                    Ok(false) => {
                        tracing::warn!(work_id = id, "lost the lease on a work item");
                        return;
                    }
                    Err(e) => tracing::warn!(error = format!("{e:#}"), "heartbeat failed"),
                }
            }
        })
    };
    if item.is_exhausted() {
        // Earlier attempts died without reporting (a killed process): do not run a poisonous
        // scan again.
        heartbeat.abort();
        let message = format!(
            "gave up after {} attempts that did not finish",
            item.max_attempts
        );
        if let Ok(WorkFailure::GaveUp) = state
            .store
            .fail_work(item.id, worker_id, &message, None)
            .await
        {
            gave_up(state, &item, &message).await;
        }
        return;
    }
    let (kind, subject) = match &item.work {
        Ok(work) => (work.kind(), work.subject()),
        Err(unknown) => (unknown.kind.as_str(), unknown.subject.as_str()),
    };
    let span = tracing::info_span!("work", id = item.id, kind = %kind, subject = %subject, attempt = item.attempts);
    let _entered = span.enter();
    let outcome = match &item.work {
        Ok(Work::MeshScan { scan_id }) => meshing::run(state, scan_id).await,
        Ok(Work::Refine { refine_id }) => refinement::run(state, refine_id).await,
        Err(unknown) => Err(WorkError::Permanent(anyhow::anyhow!("{unknown}"))),
    };
    heartbeat.abort();
    match outcome {
        Ok(()) => {
            state.metrics.record_work(true);
            if let Err(e) = state.store.complete_work(item.id, worker_id).await {
                tracing::warn!(error = format!("{e:#}"), "completing work failed");
            }
            tracing::info!("work done");
        }
        Err(error) => {
            state.metrics.record_work(false);
            let (error, retry_at) = match error {
                WorkError::Transient(e) => {
                    let backoff = state
                        .config
                        .queue
                        .retry_base
                        .saturating_mul(1u32 << item.attempts.clamp(0, 16));
                    (e, Some(now_ms() + millis(backoff)))
                }
                WorkError::Permanent(e) => (e, None),
            };
            let message = format!("{error:#}");
            tracing::warn!(error = %message, "work failed");
            match state
                .store
                .fail_work(item.id, worker_id, &message, retry_at)
                .await
            {
                Ok(WorkFailure::GaveUp) => gave_up(state, &item, &message).await,
                Ok(WorkFailure::Retrying) => {}
                Ok(WorkFailure::LeaseLost) => tracing::warn!("another worker took the item over"),
                Err(e) => {
                    tracing::warn!(error = format!("{e:#}"), "recording a work failure failed");
                }
            }
        }
    }
}

/// The last attempt of `item` failed: record it where people look (the jobs of a scan that
/// cannot be meshed; the session that asked for a refinement).
async fn gave_up(state: &AppState, item: &WorkItem, message: &str) {
    match &item.work {
        Ok(Work::MeshScan { scan_id }) => {
            if let Err(e) = state.store.fail_scan_jobs(scan_id, message, now_ms()).await {
                tracing::warn!(error = format!("{e:#}"), "marking jobs failed failed");
            }
            state.announce_scan_jobs(scan_id).await;
        }
        Ok(Work::Refine { refine_id }) => {
            crate::service::refinements::record_failure(state, refine_id, message).await;
        }
        Err(_) => {}
    }
}
