//! `GET /jobs/{id}/export?format=…[&drop_distortion=true]`.

use axum::extract::State;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;

use super::extract::{ApiPath, ApiQuery};
use crate::auth::Principal;
use crate::export::{ExportFormat, ExportOptions};
use crate::service::exports::export;
use crate::service::{ApiResult, AppError, AppState};

/// Query of the export endpoint.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ExportQuery {
    /// `json`, `tf-static`, `tf-static-mount`, `urdf`, `opencv-yaml`, `kitti`, `autoware` or
    /// `dvlc-calib`.
    #[param(inline)]
    format: ExportFormat,
    /// `kitti` only: write it for a lens with distortion, which it drops.
    #[serde(default)]
    drop_distortion: bool,
}

/// A delivered extrinsic as a file a vehicle stack reads.
#[utoipa::path(get, path = "/jobs/{id}/export", tag = "jobs", params(("id" = String, Path), ExportQuery),
    responses((status = 200, description = "the file (Content-Disposition: attachment)"),
        (status = 400, description = "no or an unknown format"),
        (status = 409, description = "not delivered yet"),
        (status = 422, description = "the format cannot hold the camera's lens")))]
pub async fn get_export(
    State(state): State<AppState>,
    principal: Principal,
    ApiPath(job_id): ApiPath<String>,
    ApiQuery(query): ApiQuery<ExportQuery>,
) -> ApiResult<Response> {
    let options = ExportOptions {
        drop_distortion: query.drop_distortion,
    };
    let file = export(&state, &principal, &job_id, query.format, options).await?;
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
