//! `GET /api/v1/jobs` and `GET /api/v1/jobs/{id}`.

use axum::Json;
use axum::extract::State;
use serde::Deserialize;
use xrcal_shared::protocol::{ErrorCode, JobList, JobStatus, JobView};

use super::extract::{ApiPath, ApiQuery};
use crate::auth::Principal;
use crate::service::access::{OBSERVERS, require_role, visible_job};
use crate::service::{ApiResult, AppError, AppState};
use crate::storage::{JobFilter, StoreError};

/// Query of `GET /jobs`.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ListQuery {
    /// Only jobs in this status.
    status: Option<String>,
    /// Only this vehicle's jobs.
    vehicle: Option<String>,
    /// Page size, 1–200 (default 50).
    limit: Option<u32>,
    /// `next_cursor` of the previous page.
    cursor: Option<String>,
}

/// Lists jobs, newest first.
#[utoipa::path(
    get,
    path = "/jobs",
    tag = "jobs",
    params(ListQuery),
    responses(
        (status = 200, description = "{\"jobs\": [job, …], \"next_cursor\": …}"),
        (status = 400, description = "bad status, limit or cursor"),
        (status = 403, description = "vehicle tokens may not list"),
    )
)]
pub async fn list_jobs(
    State(state): State<AppState>,
    principal: Principal,
    ApiQuery(query): ApiQuery<ListQuery>,
) -> ApiResult<Json<JobList>> {
    require_role(&principal, OBSERVERS, "list jobs")?;
    let status = match query.status.as_deref() {
        None | Some("") => None,
        Some(name) => Some(JobStatus::parse(name).ok_or_else(|| {
            let names: Vec<_> = JobStatus::ALL.iter().map(|s| s.as_str()).collect();
            AppError::new(
                ErrorCode::BadStatus,
                format!("unknown status '{name}'; use one of {}", names.join(", ")),
            )
        })?),
    };
    let limit = query.limit.unwrap_or(50);
    if !(1..=200).contains(&limit) {
        return Err(AppError::new(
            ErrorCode::BadLimit,
            "limit must be between 1 and 200",
        ));
    }
    let filter = JobFilter {
        status,
        vehicle_id: query.vehicle,
        limit,
        cursor: query.cursor,
    };
    match state.store.list_jobs(&filter).await {
        Ok(list) => Ok(Json(list)),
        Err(StoreError::BadCursor) => Err(AppError::new(
            ErrorCode::BadCursor,
            "cursor is not a next_cursor this server returned; pass it unchanged",
        )),
        Err(StoreError::Other(e)) => Err(AppError::internal(&e)),
    }
}

/// One job, with its history.
#[utoipa::path(
    get,
    path = "/jobs/{id}",
    tag = "jobs",
    params(("id" = String, Path, description = "job id")),
    responses(
        (status = 200, description = "{\"job_id\",\"vehicle_id\",\"camera\",\"status\",\"created_at\",\"updated_at\",\"error\",\"mesh\",\"result\",\"history\"}"),
        (status = 404, description = "unknown, or another vehicle's"),
    )
)]
pub async fn get_job(
    State(state): State<AppState>,
    principal: Principal,
    ApiPath(job_id): ApiPath<String>,
) -> ApiResult<Json<JobView>> {
    Ok(Json(visible_job(&state, &principal, &job_id).await?.view()))
}
