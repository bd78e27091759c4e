//! `GET /jobs/{id}/overlay.png?pose=initial|current|result`.

use axum::extract::State;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use xrcal_shared::camera::CameraModel;
use xrcal_shared::pose::RigidTransform;
use xrcal_shared::scan::{RgbImage, ScanLimits};

use super::AppState;
use super::error::{ApiResult, AppError};
use super::extract::{ApiPath, ApiQuery};
use super::jobs::job_for_role;
use super::session::load_model;
use crate::auth::Principal;
use crate::ingest::decode_mcap;
use crate::render::overlay::draw_overlay;
use crate::storage::Role;

/// Which pose to draw.
#[derive(Debug, Clone, Copy, Deserialize, Default, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum OverlayPose {
    /// The vehicle's guess.
    Initial,
    /// The session's current pose.
    Current,
    /// The delivered result (default when there is one).
    #[default]
    Result,
}

/// Query of the overlay endpoint.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
pub struct OverlayQuery {
    /// `initial`, `current` or `result`.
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
    let job = job_for_role(
        &state,
        &principal,
        &job_id,
        &[Role::Staff, Role::Operator, Role::Admin],
        "see overlays",
    )
    .await?;
    let image_key = job
        .image_blob_key
        .clone()
        .ok_or_else(|| AppError::conflict("not_ready", "the job is not meshed yet"))?;
    let pose: RigidTransform = match query.pose.unwrap_or_default() {
        OverlayPose::Initial => {
            serde_json::from_str(&job.initial_pose_json).map_err(anyhow::Error::from)?
        }
        OverlayPose::Current => load_model(&state, &job)
            .await?
            .camera_from_lidar()
            .transform(),
        OverlayPose::Result => job
            .result
            .as_ref()
            .map(|r| r.camera_from_lidar.transform())
            .ok_or_else(|| {
                AppError::conflict(
                    "not_delivered",
                    "no result yet; ask for pose=initial or pose=current",
                )
            })?,
    };
    let model: CameraModel =
        serde_json::from_str(&job.camera_model_json).map_err(anyhow::Error::from)?;
    let scan = state
        .store
        .get_scan(&job.scan_id)
        .await?
        .ok_or_else(|| anyhow::anyhow!("scan {} is missing", job.scan_id))?;
    let scan_bytes = state
        .blobs
        .get(&scan.blob_key)
        .await?
        .ok_or_else(|| anyhow::anyhow!("blob {} is missing", scan.blob_key))?;
    let png_bytes = state
        .blobs
        .get(&image_key)
        .await?
        .ok_or_else(|| anyhow::anyhow!("blob {image_key} is missing"))?;
    let png = tokio::task::spawn_blocking(move || -> anyhow::Result<Vec<u8>> {
        let scan = decode_mcap(&scan_bytes, &ScanLimits::default())?;
        let decoded =
            image::load_from_memory_with_format(&png_bytes, image::ImageFormat::Png)?.into_rgb8();
        let image = RgbImage {
            width: decoded.width(),
            height: decoded.height(),
            pixels: decoded.into_raw(),
        };
        let (picture, _) = draw_overlay(&image, &model, &scan.lidar, &pose);
        Ok(xrcal_shared::scan::encode::encode_png(&picture)?)
    })
    .await
    .map_err(anyhow::Error::from)??;
    let mut response = png.into_response();
    response
        .headers_mut()
        .insert(header::CONTENT_TYPE, HeaderValue::from_static("image/png"));
    Ok(response)
}
