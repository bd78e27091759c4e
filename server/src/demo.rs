//! `xrcal serve --demo`: a synthetic scan as a ready job, and tokens to try it with.

use std::io::BufWriter;
use std::time::Duration;

use anyhow::Context;
use xrcal_shared::protocol::JobStatus;
use xrcal_shared::synth::{LidarPreset, SynthOptions, synthesize};

use crate::auth::{IssuedToken, issue_token};
use crate::clock::now_ms;
use crate::ids::random_text;
use crate::mcap_write::{ChunkCompression, write_mcap};
use crate::service::AppState;
use crate::service::scans::{CommitError, StagedScan, commit_scan};
use crate::storage::{JobFilter, Role};

/// The demo's vehicle.
pub const DEMO_VEHICLE: &str = "demo-vehicle";

/// What `--demo` prints.
#[derive(Debug)]
pub struct Demo {
    /// The ready demo job.
    pub job_id: String,
    /// A staff token.
    pub staff: IssuedToken,
    /// A vehicle token for [`DEMO_VEHICLE`].
    pub vehicle: IssuedToken,
}

/// Makes the demo job on an empty database (reusing it otherwise), waits until it is ready, and
/// issues a staff and a vehicle token.
pub async fn prepare(state: &AppState) -> anyhow::Result<Demo> {
    let existing = state
        .store
        .list_jobs(&JobFilter {
            status: None,
            vehicle_id: Some(DEMO_VEHICLE.to_owned()),
            limit: 1,
            cursor: None,
        })
        .await
        .map_err(anyhow::Error::from)?;
    let job_id = match existing.jobs.first() {
        Some(job) => job.job_id.clone(),
        None => {
            tracing::info!("synthesising the demo scan (a VLS-128 street)");
            let path = state
                .blobs
                .staging_dir()
                .join(format!("demo-{}.mcap", random_text(12)?));
            let write_path = path.clone();
            tokio::task::spawn_blocking(move || -> anyhow::Result<()> {
                let synthetic = synthesize(&SynthOptions::new(LidarPreset::Vls128, 1));
                let file = std::fs::File::create(&write_path)?;
                write_mcap(
                    &synthetic.scan,
                    1_700_000_000_000_000_000,
                    ChunkCompression::Zstd,
                    BufWriter::new(file),
                )?;
                Ok(())
            })
            .await??;
            let size_bytes = std::fs::metadata(&path)?.len();
            let staged = StagedScan {
                path,
                size_bytes,
                sha256_hex: String::new(),
            };
            let (response, _) = commit_scan(state, DEMO_VEHICLE, Some("xrcal-demo"), staged)
                .await
                .map_err(|e| match e {
                    CommitError::Invalid(e) => anyhow::anyhow!("the demo scan is invalid: {e}"),
                    CommitError::Internal(e) => e,
                })?;
            response
                .jobs
                .first()
                .context("the demo scan made no job")?
                .job_id
                .clone()
        }
    };
    let deadline = tokio::time::Instant::now() + Duration::from_secs(300);
    loop {
        let job = state
            .store
            .get_job(&job_id)
            .await?
            .context("the demo job vanished")?;
        match job.status {
            JobStatus::Received | JobStatus::Meshing => {}
            JobStatus::Failed => {
                anyhow::bail!("the demo job failed: {}", job.error.unwrap_or_default())
            }
            _ => break,
        }
        if tokio::time::Instant::now() > deadline {
            anyhow::bail!("the demo job was not meshed within 5 minutes");
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let staff = issue_token(
        &state.store,
        Role::Staff,
        None,
        Some("demo staff".to_owned()),
        None,
        now_ms(),
    )
    .await?;
    let vehicle = issue_token(
        &state.store,
        Role::Vehicle,
        Some(DEMO_VEHICLE.to_owned()),
        Some("demo vehicle".to_owned()),
        None,
        now_ms(),
    )
    .await?;
    Ok(Demo {
        job_id,
        staff,
        vehicle,
    })
}
