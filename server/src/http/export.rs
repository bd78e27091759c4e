//! `GET /jobs/{id}/export?format=json|tf-static|urdf|opencv-yaml|kitti`.

use axum::extract::State;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;

use super::extract::{ApiPath, ApiQuery};
use crate::auth::Principal;
use crate::export::ExportFormat;
use crate::service::exports::export;
use crate::service::{ApiResult, AppError, AppState};

/// Query of the export endpoint.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
pub struct ExportQuery {
    /// `json`, `tf-static`, `urdf`, `opencv-yaml` or `kitti`.
    format: ExportFormat,
}

/// A delivered extrinsic as a file a vehicle stack reads.
#[utoipa::path(get, path = "/jobs/{id}/export", tag = "jobs", params(("id" = String, Path), ExportQuery),
    responses((status = 200, description = "the file (Content-Disposition: attachment)"),
        (status = 400, description = "no or an unknown format"),
        (status = 409, description = "not delivered yet")))]
pub async fn get_export(
    State(state): State<AppState>,
    principal: Principal,
    ApiPath(job_id): ApiPath<String>,
    ApiQuery(query): ApiQuery<ExportQuery>,
) -> ApiResult<Response> {
    let file = export(&state, &principal, &job_id, query.format).await?;
    let disposition = format!("attachment; filename=\"{}\"", file.file_name);
    let disposition = HeaderValue::from_str(&disposition)
        .map_err(|e| AppError::internal(&anyhow::anyhow!("a file name header: {e}")))?;
    let mut response = file.text.into_response();
    let headers = response.headers_mut();
    headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static(file.format.media_type()),
    );
    headers.insert(header::CONTENT_DISPOSITION, disposition);
    Ok(response)
}
