//! `GET /api/v1/jobs` and `GET /api/v1/jobs/{id}`.

use axum::Json;
use axum::extract::State;
use serde::Deserialize;
use xrcal_shared::protocol::{JobList, JobStatus, JobView};

use super::AppState;
use super::error::{ApiResult, AppError};
use super::extract::{ApiPath, ApiQuery, require_role};
use crate::auth::Principal;
use crate::storage::{JobFilter, JobRecord, Role, StoreError};

/// Loads a job the principal may see: a vehicle only its own (another's is "not found").
pub(crate) async fn visible_job(
    state: &AppState,
    principal: &Principal,
    job_id: &str,
) -> ApiResult<JobRecord> {
    let job = state
        .store
        .get_job(job_id)
        .await?
        .ok_or_else(|| AppError::not_found("job"))?;
    let is_visible = match principal.role {
        Role::Vehicle => principal.vehicle_id.as_deref() == Some(job.vehicle_id.as_str()),
        Role::Staff | Role::Operator | Role::Admin => true,
    };
    if is_visible {
        Ok(job)
    } else {
        Err(AppError::not_found("job"))
    }
}

/// Loads a job for an action only some roles may take. Visibility is checked first, so another
/// vehicle's job is "not found" on every route, never "forbidden".
pub(crate) async fn job_for_role(
    state: &AppState,
    principal: &Principal,
    job_id: &str,
    allowed: &[Role],
    action: &str,
) -> ApiResult<JobRecord> {
    let job = visible_job(state, principal, job_id).await?;
    require_role(principal, allowed, action)?;
    Ok(job)
}

/// Query of `GET /jobs`.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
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
    require_role(
        &principal,
        &[Role::Staff, Role::Operator, Role::Admin],
        "list jobs",
    )?;
    let status = match query.status.as_deref() {
        None | Some("") => None,
        Some(name) => Some(JobStatus::parse(name).ok_or_else(|| {
            let names: Vec<_> = JobStatus::ALL.iter().map(|s| s.as_str()).collect();
            AppError::bad_request(
                "bad_status",
                format!("unknown status '{name}'; use one of {}", names.join(", ")),
            )
        })?),
    };
    let limit = query.limit.unwrap_or(50);
    if !(1..=200).contains(&limit) {
        return Err(AppError::bad_request(
            "bad_limit",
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
        Err(StoreError::BadCursor) => Err(AppError::bad_request(
            "bad_cursor",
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
