//! `xrcal upload --server URL --token T FILE.mcap [--wait SECS]`: uploads with safe retries (the
//! idempotency key is the file's SHA-256, so a retry can never create a second scan), then
//! optionally long-polls every job's result.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use base64::Engine as _;
use sha2::{Digest, Sha256};
use xrcal_shared::protocol::routes::{JobEndpoint, Route};
use xrcal_shared::protocol::{JobResult, JobStatus, PendingResult, UploadResponse};

use super::{Failure, server_error};

#[derive(Debug, clap::Args)]
pub(crate) struct UploadArgs {
    /// The server, e.g. http://127.0.0.1:8080.
    #[arg(long)]
    server: String,
    /// A vehicle token.
    #[arg(long, env = "XRCAL_TOKEN", hide_env_values = true)]
    token: String,
    /// The scan.
    file: PathBuf,
    /// Wait up to this many seconds for the delivered extrinsic and print it.
    #[arg(long)]
    wait: Option<f64>,
    /// Upload attempts before giving up.
    #[arg(long, default_value_t = 6)]
    attempts: u32,
}

fn is_retryable(status: reqwest::StatusCode) -> bool {
    status.is_server_error()
        || status == reqwest::StatusCode::TOO_MANY_REQUESTS
        || status == reqwest::StatusCode::REQUEST_TIMEOUT
}

/// What `--wait` prints per job.
#[derive(Debug, serde::Serialize)]
struct DeliveredJob<'a> {
    job_id: &'a str,
    camera: &'a str,
    result: JobResult,
}

/// The idempotency key (`sha256-<hex>`) and the `Content-Digest` of a file's bytes.
fn digests(bytes: &[u8]) -> (String, String) {
    let digest = Sha256::digest(bytes);
    let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
    let content_digest = format!(
        "sha-256=:{}:",
        base64::engine::general_purpose::STANDARD.encode(digest)
    );
    (format!("sha256-{hex}"), content_digest)
}

async fn upload(args: &UploadArgs) -> Result<(), Failure> {
    let bytes = tokio::fs::read(&args.file)
        .await
        .map_err(|e| Failure::io(&args.file, &e, false))?;
    let client = reqwest::Client::builder()
        .connect_timeout(Duration::from_secs(10))
        .build()
        .map_err(|e| Failure::internal(&e.into(), false))?;
    let base = args.server.trim_end_matches('/');
    let response = post_with_retries(&client, base, args, bytes).await?;
    println!("{}", serde_json::to_string(&response).unwrap_or_default());
    let Some(wait) = args.wait else { return Ok(()) };
    let deadline = Instant::now() + Duration::from_secs_f64(wait.max(0.0));
    let mut results = Vec::new();
    for job in &response.jobs {
        let result =
            wait_for_result(&client, base, &args.token, &job.job_id, deadline, wait).await?;
        results.push(DeliveredJob {
            job_id: &job.job_id,
            camera: &job.camera,
            result,
        });
    }
    println!(
        "{}",
        serde_json::to_string_pretty(&results).unwrap_or_default()
    );
    Ok(())
}

/// Posts the scan, retrying network errors, 5xx, 408 and 429 with exponential backoff (at
/// least `Retry-After`); the idempotency key makes every retry safe.
async fn post_with_retries(
    client: &reqwest::Client,
    base: &str,
    args: &UploadArgs,
    bytes: Vec<u8>,
) -> Result<UploadResponse, Failure> {
    let (key, content_digest) = digests(&bytes);
    let bytes = axum::body::Bytes::from(bytes);
    let mut delay = Duration::from_secs(1);
    let mut last_error = String::new();
    for attempt in 1..=args.attempts.max(1) {
        let sent = client
            .post(format!("{base}{}", Route::Scans.path()))
            .bearer_auth(&args.token)
            .header("Content-Type", "application/x-mcap")
            .header("Idempotency-Key", &key)
            .header("Content-Digest", &content_digest)
            .body(bytes.clone())
            .send()
            .await;
        match sent {
            Ok(r) if r.status().is_success() => {
                return r
                    .json()
                    .await
                    .map_err(|e| Failure::internal(&e.into(), false));
            }
            Ok(r) if is_retryable(r.status()) => {
                if let Some(secs) = r
                    .headers()
                    .get("retry-after")
                    .and_then(|v| v.to_str().ok()?.parse::<u64>().ok())
                {
                    delay = delay.max(Duration::from_secs(secs));
                }
                last_error = format!("{}: {}", r.status(), r.text().await.unwrap_or_default());
            }
            Ok(r) => {
                let status = r.status();
                let (code, message) = server_error(r).await;
                return Err(Failure::refused(format!(
                    "the server refused the scan ({status}, {code}): {message}"
                )));
            }
            Err(e) => last_error = e.to_string(),
        }
        if attempt < args.attempts {
            eprintln!(
                "upload attempt {attempt} failed ({last_error}); retrying in {} s",
                delay.as_secs()
            );
            tokio::time::sleep(delay).await;
            delay = (delay * 2).min(Duration::from_secs(60));
        }
    }
    // Only unreachable servers and retryable answers get here; a refusal returned above.
    Err(Failure::unreachable(format!(
        "upload failed after {} attempts: {last_error}",
        args.attempts
    )))
}

/// Long-polls a job's result until it is delivered, failed, or `deadline` passes.
async fn wait_for_result(
    client: &reqwest::Client,
    base: &str,
    token: &str,
    job_id: &str,
    deadline: Instant,
    wait_secs: f64,
) -> Result<JobResult, Failure> {
    let path = Route::JobPart(job_id, JobEndpoint::Result).path();
    loop {
        let remaining = deadline.saturating_duration_since(Instant::now());
        let poll = remaining.as_secs_f64().min(60.0);
        let r = client
            .get(format!("{base}{path}?wait={poll:.1}"))
            .bearer_auth(token)
            .send()
            .await;
        match r {
            Ok(r) if r.status() == reqwest::StatusCode::OK => {
                return r
                    .json()
                    .await
                    .map_err(|e| Failure::internal(&e.into(), false));
            }
            Ok(r) if r.status() == reqwest::StatusCode::ACCEPTED => {
                if let Ok(pending) = r.json::<PendingResult>().await
                    && pending.status == JobStatus::Failed
                {
                    return Err(Failure::refused(format!(
                        "job {job_id} failed: {}",
                        pending.error.unwrap_or_default()
                    )));
                }
            }
            Ok(r) if !is_retryable(r.status()) => {
                return Err(Failure::refused(format!(
                    "polling job {job_id} gave {}",
                    r.status()
                )));
            }
            Ok(_) | Err(_) => tokio::time::sleep(Duration::from_secs(1)).await,
        }
        if Instant::now() >= deadline {
            return Err(Failure::timeout(format!(
                "no result for job {job_id} within {wait_secs} s"
            )));
        }
    }
}

pub(crate) fn run(args: &UploadArgs) -> Result<(), Failure> {
    let runtime =
        tokio::runtime::Runtime::new().map_err(|e| Failure::internal(&e.into(), false))?;
    runtime.block_on(upload(args))
}
