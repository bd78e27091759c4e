//! `GET /jobs/{id}/result[?wait=SECS]`: 200 once delivered, 202 before; long-polls.

use std::time::Duration;

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use xrcal_shared::protocol::{ErrorCode, JobStatus, PendingResult};

use super::extract::{ApiPath, ApiQuery};
use crate::auth::Principal;
use crate::service::access::visible_job;
use crate::service::{ApiResult, AppError, AppState};

/// Query of the result endpoint.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ResultQuery {
    /// Seconds to wait for delivery (capped by the server, 60 by default).
    wait: Option<f64>,
}

/// How often a long-poll re-reads the job even without a notification (the fallback for a
/// lost `NOTIFY`).
const POLL_FALLBACK: Duration = Duration::from_secs(2);

/// The delivered extrinsic.
#[utoipa::path(get, path = "/jobs/{id}/result", tag = "vehicle", params(("id" = String, Path), ResultQuery),
    responses(
        (status = 200, description = "{\"camera_from_lidar\",\"uncertainty\",\"method\",\"delivered_at\"}"),
        (status = 202, description = "not delivered yet: {\"status\", \"error\"}"),
        (status = 404, description = "unknown, or another vehicle's"),
    ))]
pub async fn get_result(
    State(state): State<AppState>,
    principal: Principal,
    ApiPath(job_id): ApiPath<String>,
    ApiQuery(query): ApiQuery<ResultQuery>,
) -> ApiResult<Response> {
    let wait = long_poll_wait(query.wait, state.config.http.max_long_poll)?;
    let deadline = tokio::time::Instant::now() + wait;
    // Subscribe before reading, so a delivery between the read and the wait is not missed.
    let mut changes = state.notifier.subscribe_jobs();
    loop {
        let job = visible_job(&state, &principal, &job_id).await?;
        if let Some(result) = &job.result
            && job.status == JobStatus::Delivered
        {
            return Ok(Json(result).into_response());
        }
        let now = tokio::time::Instant::now();
        if now >= deadline || job.status == JobStatus::Failed {
            let body = PendingResult {
                status: job.status,
                error: job.error,
            };
            return Ok((StatusCode::ACCEPTED, Json(body)).into_response());
        }
        let sleep = (deadline - now).min(POLL_FALLBACK);
        let wake = async {
            loop {
                match changes.recv().await {
                    Ok(id) if id == job_id || id == "*" => return,
                    Ok(_) => {}
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => return,
                    Err(tokio::sync::broadcast::error::RecvError::Closed) => {
                        std::future::pending::<()>().await;
                    }
                }
            }
        };
        let _woken_or_timed_out = tokio::time::timeout(sleep, wake).await;
    }
}

/// The long-poll's wait: `requested` seconds (none: 0) up to `cap`. NaN, infinities and negative
/// numbers are refused (`Duration` cannot hold them).
fn long_poll_wait(requested: Option<f64>, cap: Duration) -> Result<Duration, AppError> {
    let seconds = requested.unwrap_or(0.0);
    if !seconds.is_finite() || seconds < 0.0 {
        return Err(AppError::new(
            ErrorCode::BadQuery,
            format!(
                "wait must be a number of seconds from 0 to {} (got {seconds}); omit it not to wait",
                cap.as_secs_f64()
            ),
        ));
    }
    Ok(Duration::from_secs_f64(seconds.min(cap.as_secs_f64())))
}
