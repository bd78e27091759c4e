//! Who may see and act on what: a vehicle sees only its own jobs (another's is "not found" on
//! every route, never "forbidden"), and each action names the roles that may take it.

use super::{ApiResult, AppError, AppState};
use crate::auth::Principal;
use crate::storage::{JobRecord, Role};

/// Roles that calibrate: claim, edit, refine, submit, load the calibration data.
pub const CALIBRATORS: &[Role] = &[Role::Staff, Role::Admin];

/// Roles that follow the fleet: list jobs, see overlays.
pub const OBSERVERS: &[Role] = &[Role::Staff, Role::Operator, Role::Admin];

/// Refuses roles outside `allowed` with 403.
pub fn require_role(principal: &Principal, allowed: &[Role], action: &str) -> ApiResult<()> {
    if allowed.contains(&principal.role) {
        Ok(())
    } else {
        Err(AppError::forbidden(action))
    }
}

/// Loads a job the principal may see: a vehicle only its own.
pub async fn visible_job(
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

/// Loads a job for an action only some roles may take. Visibility is checked first.
pub async fn job_for_role(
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
