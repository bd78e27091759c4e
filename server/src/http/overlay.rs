//! `GET /jobs/{id}/overlay.png?pose=initial|current|result`.

use axum::extract::State;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;

use super::extract::{ApiPath, ApiQuery};
use crate::auth::Principal;
use crate::service::overlays::{OverlayPose, overlay_png};
use crate::service::{ApiResult, AppState};

/// Query of the overlay endpoint.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct OverlayQuery {
    /// `initial`, `current` or `result`.
    #[param(inline)]
    pose: Option<OverlayPose>,
}

/// Lidar points over the camera image.
#[utoipa::path(get, path = "/jobs/{id}/overlay.png", tag = "jobs", params(("id" = String, Path), OverlayQuery),
    responses((status = 200, description = "image/png"), (status = 409, description = "no such pose yet")))]
pub async fn get_overlay(
    State(state): State<AppState>,
    principal: Principal,
    ApiPath(job_id): ApiPath<String>,
    ApiQuery(query): ApiQuery<OverlayQuery>,
) -> ApiResult<Response> {
    let pose = query.pose.unwrap_or_default();
    let png = overlay_png(&state, &principal, &job_id, pose).await?;
    let mut response = png.into_response();
    response
        .headers_mut()
        .insert(header::CONTENT_TYPE, HeaderValue::from_static("image/png"));
    Ok(response)
}
