//! Liveness, readiness, metrics and the OpenAPI document.

use axum::Json;
use axum::extract::State;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};

use xrcal_shared::protocol::{ErrorCode, HealthStatus};

use crate::blobs::free_bytes_at;
use crate::service::{AppError, AppState};

/// The process is up.
#[utoipa::path(get, path = "/healthz", tag = "operations", security(()), responses((status = 200, description = "{\"status\": \"ok\"}")))]
pub async fn healthz() -> Json<HealthStatus> {
    Json(HealthStatus {
        status: "ok".to_owned(),
    })
}

/// The database is reachable and the staging folder has room for uploads.
#[utoipa::path(get, path = "/readyz", tag = "operations", security(()),
    responses((status = 200, description = "ready"),
        (status = 503, description = "the database is unreachable (`unavailable`), or the disk is full (`storage_full`)")))]
pub async fn readyz(State(state): State<AppState>) -> Response {
    if !state.store.ping().await {
        return AppError::new(ErrorCode::Unavailable, "the database is unreachable")
            .into_response();
    }
    let staging = state.blobs.staging_dir().to_path_buf();
    let free = tokio::task::spawn_blocking(move || free_bytes_at(&staging)).await;
    let min_free = state.config.storage.min_free_bytes;
    match free {
        Ok(Ok(free_bytes)) if free_bytes < min_free => AppError::with_status(
            503,
            ErrorCode::StorageFull,
            format!(
                "only {free_bytes} bytes are free for uploads, below the {min_free} this server \
                 needs (XRCAL_MIN_FREE_DISK_MIB); an operator must free space"
            ),
        )
        .into_response(),
        _ => Json(HealthStatus {
            status: "ready".to_owned(),
        })
        .into_response(),
    }
}

/// Prometheus text.
#[utoipa::path(get, path = "/metrics", tag = "operations", security(()), responses((status = 200, description = "text/plain; version=0.0.4")))]
pub async fn metrics(State(state): State<AppState>) -> Response {
    let jobs = state.store.count_jobs_by_status().await.unwrap_or_default();
    let depth = state.store.queue_depth().await.unwrap_or(-1);
    let mut response = state.metrics.render(&jobs, depth).into_response();
    response.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("text/plain; version=0.0.4"),
    );
    response
}

/// This document.
#[utoipa::path(get, path = "/openapi.json", tag = "operations", security(()), responses((status = 200, description = "OpenAPI 3.1")))]
pub async fn openapi_json() -> Json<utoipa::openapi::OpenApi> {
    Json(super::openapi())
}
