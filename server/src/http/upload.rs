//! `POST /api/v1/scans`: the checks that need no body, then the body streamed to a staging file
//! (size cap, SHA-256), then the service commits it (`service::scans`). Nothing is stored for a
//! failed upload.

use axum::body::Body;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use base64::Engine as _;
use futures::StreamExt;
use sha2::{Digest, Sha256};
use tokio::io::AsyncWriteExt;
use xrcal_shared::protocol::{ErrorCode, UploadResponse};

use crate::auth::Principal;
use crate::ids::random_text;
use crate::service::access::require_role;
use crate::service::scans::{StagedScan, commit_scan, remove_quietly};
use crate::service::{ApiResult, AppError, AppState};
use crate::storage::Role;

/// Parses `Content-Digest: sha-256=:BASE64:` (RFC 9530); other algorithms are ignored.
fn expected_sha256(headers: &HeaderMap) -> Result<Option<Vec<u8>>, AppError> {
    let Some(value) = headers.get("content-digest") else {
        return Ok(None);
    };
    let text = value
        .to_str()
        .map_err(|_| AppError::new(ErrorCode::BadDigest, "Content-Digest is not ASCII"))?;
    for entry in text.split(',') {
        let Some((algorithm, encoded)) = entry.trim().split_once('=') else {
            continue;
        };
        if !algorithm.trim().eq_ignore_ascii_case("sha-256") {
            continue;
        }
        let encoded = encoded.trim().trim_matches(':');
        let digest = base64::engine::general_purpose::STANDARD
            .decode(encoded)
            .map_err(|_| {
                AppError::new(
                    ErrorCode::BadDigest,
                    "Content-Digest sha-256 must be base64 between colons: sha-256=:…:",
                )
            })?;
        if digest.len() != 32 {
            return Err(AppError::new(
                ErrorCode::BadDigest,
                "a SHA-256 digest has 32 bytes",
            ));
        }
        return Ok(Some(digest));
    }
    Ok(None)
}

/// Streams a request body to a staging file, hashing it and enforcing the size cap.
/// Reads and discards a body the answer does not need (a replay, a refusal): a client still
/// sending gets the answer, not a reset connection. Stops after `max_bytes` or
/// [`DRAIN_TIMEOUT`] (hyper then closes the connection), so it never reads more than allowed.
async fn drain_body(body: Body, max_bytes: u64) {
    drain_body_stream(&mut body.into_data_stream(), max_bytes).await;
}

/// How long a drain may take.
const DRAIN_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);

async fn drain_body_stream(stream: &mut axum::body::BodyDataStream, max_bytes: u64) {
    let drain = async {
        let mut read: u64 = 0;
        while let Some(Ok(chunk)) = stream.next().await {
            read = read.saturating_add(chunk.len() as u64);
            if read > max_bytes {
                break;
            }
        }
    };
    let _drained_or_timed_out = tokio::time::timeout(DRAIN_TIMEOUT, drain).await;
}

/// How slow an upload may be: a slow or stalled client must not hold a connection and a
/// staging file for ever (a slowloris), so a body that sends nothing for the idle timeout, or
/// averages less than the minimum rate after it, is refused with 408.
struct UploadPace {
    started: std::time::Instant,
    idle: std::time::Duration,
    min_bytes_per_sec: f64,
}

impl UploadPace {
    fn new(config: &crate::config::UploadConfig) -> Self {
        Self {
            started: std::time::Instant::now(),
            idle: config.body_idle_timeout,
            min_bytes_per_sec: config.min_bytes_per_sec,
        }
    }

    fn too_slow(why: &str) -> AppError {
        AppError::with_status(
            408,
            ErrorCode::UploadInterrupted,
            format!("{why}; send it again with the same Idempotency-Key over a better link"),
        )
    }

    /// The next chunk, or 408 when none came within the idle timeout.
    async fn next_chunk<S: futures::Stream + Unpin>(
        &self,
        stream: &mut S,
        received_bytes: u64,
    ) -> ApiResult<Option<S::Item>> {
        tokio::time::timeout(self.idle, stream.next())
            .await
            .map_err(|_| {
                Self::too_slow(&format!(
                    "the upload sent nothing for {:.0} s after {received_bytes} bytes",
                    self.idle.as_secs_f64()
                ))
            })
    }

    /// 408 when, past the idle timeout, the average rate is below the minimum.
    fn check_rate(&self, received_bytes: u64) -> ApiResult<()> {
        let elapsed_s = self.started.elapsed().as_secs_f64();
        let rate = received_bytes as f64 / elapsed_s.max(f64::MIN_POSITIVE);
        if elapsed_s > self.idle.as_secs_f64() && rate < self.min_bytes_per_sec {
            return Err(Self::too_slow(&format!(
                "the upload averaged {rate:.0} bytes/s over {elapsed_s:.0} s, below the {:.0} \
                 bytes/s this server requires",
                self.min_bytes_per_sec
            )));
        }
        Ok(())
    }
}

async fn stage_body(state: &AppState, body: Body) -> ApiResult<StagedScan> {
    let limit = state.config.upload.max_bytes;
    let path = state
        .blobs
        .staging_dir()
        .join(format!("upload-{}", random_text(20)?));
    let mut file = tokio::fs::File::create(&path)
        .await
        .map_err(|e| AppError::internal(&e.into()))?;
    let mut hasher = Sha256::new();
    let mut size_bytes = 0u64;
    let mut stream = body.into_data_stream();
    let pace = UploadPace::new(&state.config.upload);
    let outcome: ApiResult<()> = async {
        while let Some(chunk) = pace.next_chunk(&mut stream, size_bytes).await? {
            let chunk = chunk.map_err(|e| {
                AppError::new(
                    ErrorCode::UploadInterrupted,
                    format!(
                        "the upload was cut off ({e}); send it again with the same Idempotency-Key"
                    ),
                )
            })?;
            size_bytes += chunk.len() as u64;
            pace.check_rate(size_bytes)?;
            if size_bytes > limit {
                // Nothing more is stored; read a little further so the client gets the answer.
                drain_body_stream(&mut stream, REFUSED_DRAIN_BYTES).await;
                return Err(AppError::new(
                    ErrorCode::ScanTooLarge,
                    format!("the scan exceeds the {limit}-byte limit; send one static scan"),
                ));
            }
            hasher.update(&chunk);
            file.write_all(&chunk)
                .await
                .map_err(|e| AppError::internal(&e.into()))?;
        }
        file.flush()
            .await
            .map_err(|e| AppError::internal(&e.into()))?;
        Ok(())
    }
    .await;
    drop(file);
    if let Err(e) = outcome {
        remove_quietly(&path);
        return Err(e);
    }
    let sha256_hex = hasher
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    Ok(StagedScan {
        path,
        size_bytes,
        sha256_hex,
    })
}

fn hex_to_bytes(hex: &str) -> Vec<u8> {
    (0..hex.len() / 2)
        .filter_map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).ok())
        .collect()
}

/// Uploads a scan.
#[utoipa::path(
    post,
    path = "/scans",
    tag = "vehicle",
    request_body(content_type = "application/octet-stream", description = "the MCAP file"),
    params(
        ("Idempotency-Key" = Option<String>, Header, description = "repeat it on retries: the same key returns the first answer"),
        ("Content-Digest" = Option<String>, Header, description = "sha-256=:BASE64: of the body; a mismatch is refused"),
    ),
    responses(
        (status = 201, description = "stored; one job per camera: {\"scan_id\", \"jobs\": [{\"job_id\", \"camera\", \"status\"}]}"),
        (status = 400, description = "bad Content-Digest or a digest mismatch"),
        (status = 401, description = "no or unknown token"),
        (status = 403, description = "not a vehicle token"),
        (status = 413, description = "over the size limit"),
        (status = 415, description = "not application/octet-stream or application/x-mcap"),
        (status = 422, description = "not a usable scan; the code says why (not_mcap, scan_truncated, no_point_cloud, no_camera_info, …)"),
        (status = 429, description = "rate limited"),
    )
)]
pub async fn post_scan(
    State(state): State<AppState>,
    principal: Result<Principal, AppError>,
    headers: HeaderMap,
    body: Body,
) -> ApiResult<Response> {
    let (vehicle_id, idempotency_key, expected) = match admit(&state, principal, &headers).await {
        Ok(Admitted::New {
            vehicle_id,
            idempotency_key,
            expected_sha256,
        }) => (vehicle_id, idempotency_key, expected_sha256),
        Ok(Admitted::Replay(previous)) => {
            drain_body(body, state.config.upload.max_bytes).await;
            return Ok(created(&previous, true));
        }
        Err(refused) => {
            drain_body(body, REFUSED_DRAIN_BYTES).await;
            return Err(refused);
        }
    };
    let staged = stage_body(&state, body).await?;
    if let Some(expected) = expected
        && hex_to_bytes(&staged.sha256_hex) != expected
    {
        remove_quietly(&staged.path);
        return Err(AppError::new(
            ErrorCode::DigestMismatch,
            "the body's SHA-256 does not match Content-Digest; the upload was damaged, send it again",
        ));
    }
    let (response, was_created) =
        commit_scan(&state, &vehicle_id, idempotency_key.as_deref(), staged).await?;
    Ok(created(&response, !was_created))
}

/// What the checks before reading the body decided.
enum Admitted {
    /// Read and store the body.
    New {
        vehicle_id: String,
        idempotency_key: Option<String>,
        expected_sha256: Option<Vec<u8>>,
    },
    /// A repeat of a stored upload: its first answer.
    Replay(UploadResponse),
}

/// A refused upload's body is read (and dropped) up to this many bytes before the answer, so
/// a client still sending gets the answer and not a reset connection; beyond it the connection
/// is closed (a client that sends more than this without `Expect: 100-continue` may see a reset).
const REFUSED_DRAIN_BYTES: u64 = 8 << 20;

/// The checks that need no body: token, role, media type, idempotency key (a replay), size
/// announced, rate limit, digest header.
async fn admit(
    state: &AppState,
    principal: Result<Principal, AppError>,
    headers: &HeaderMap,
) -> ApiResult<Admitted> {
    let principal = principal?;
    require_role(
        &principal,
        &[Role::Vehicle],
        "upload scans (use a vehicle token)",
    )?;
    let vehicle_id = principal
        .vehicle_id
        .clone()
        .ok_or_else(|| AppError::forbidden("upload without a vehicle id"))?;
    let content_type = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    let media_type = content_type.split(';').next().unwrap_or("").trim();
    if !matches!(
        media_type,
        "application/octet-stream" | "application/x-mcap"
    ) {
        return Err(AppError::new(
            ErrorCode::UnsupportedMediaType,
            format!(
                "send the MCAP bytes as application/octet-stream or application/x-mcap, not '{content_type}'"
            ),
        ));
    }
    let idempotency_key = match headers.get("idempotency-key") {
        None => None,
        Some(v) => {
            let key = v
                .to_str()
                .ok()
                .map(str::trim)
                .filter(|k| !k.is_empty() && k.len() <= 200)
                .ok_or_else(|| {
                    AppError::new(
                        ErrorCode::BadIdempotencyKey,
                        "Idempotency-Key must be 1–200 visible ASCII characters",
                    )
                })?;
            Some(key.to_owned())
        }
    };
    if let Some(key) = &idempotency_key
        && let Some(previous) = state.store.find_upload(&vehicle_id, key).await?
    {
        return Ok(Admitted::Replay(previous));
    }
    if let Some(length) = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok()?.parse::<u64>().ok())
        && length > state.config.upload.max_bytes
    {
        return Err(AppError::new(
            ErrorCode::ScanTooLarge,
            format!(
                "the scan has {length} bytes; the limit is {}",
                state.config.upload.max_bytes
            ),
        ));
    }
    state
        .upload_limiter
        .try_take(&principal.token_id)
        .map_err(AppError::rate_limited)?;
    let expected = expected_sha256(headers)?;
    Ok(Admitted::New {
        vehicle_id,
        idempotency_key,
        expected_sha256: expected,
    })
}

fn created(response: &UploadResponse, is_replay: bool) -> Response {
    let mut http = (StatusCode::CREATED, axum::Json(response)).into_response();
    if is_replay {
        http.headers_mut().insert(
            "idempotent-replayed",
            axum::http::HeaderValue::from_static("true"),
        );
    }
    http
}
