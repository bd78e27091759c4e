//! Overlay pictures: the scan's lidar points drawn over the job's camera image through a pose.

use serde::Deserialize;
use xrcal_shared::pose::RigidTransform;
use xrcal_shared::protocol::ErrorCode;
use xrcal_shared::scan::RgbImage;

use super::access::{OBSERVERS, job_for_role};
use super::decoding::BudgetedScan;
use super::scans::decode_stored_scan;
use super::sessions::load_model;
use super::{ApiResult, AppError, AppState};
use crate::auth::Principal;
use crate::render::overlay::draw_overlay;

/// Which pose to draw through.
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

/// The overlay of job `job_id` through `pose`, as PNG bytes.
pub async fn overlay_png(
    state: &AppState,
    principal: &Principal,
    job_id: &str,
    pose: OverlayPose,
) -> ApiResult<Vec<u8>> {
    let job = job_for_role(state, principal, job_id, OBSERVERS, "see overlays").await?;
    let image_key = job
        .image_blob_key
        .clone()
        .ok_or_else(|| AppError::new(ErrorCode::NotReady, "the job is not meshed yet"))?;
    let pose: RigidTransform = match pose {
        OverlayPose::Initial => job.initial_pose.transform(),
        OverlayPose::Current => load_model(state, &job)
            .await?
            .camera_from_lidar()
            .transform(),
        OverlayPose::Result => job
            .result
            .as_ref()
            .map(|r| r.camera_from_lidar.transform())
            .ok_or_else(|| {
                AppError::new(
                    ErrorCode::NotDelivered,
                    "no result yet; ask for pose=initial or pose=current",
                )
            })?,
    };
    let model = job.camera_model;
    let decoded = decode_stored_scan(state, &job.scan_id)
        .await
        .map_err(|e| AppError::internal(&e.into()))?;
    let png_bytes = state
        .blobs
        .get(&image_key)
        .await?
        .ok_or_else(|| anyhow::anyhow!("blob {image_key} is missing"))?;
    let png = tokio::task::spawn_blocking(move || -> anyhow::Result<Vec<u8>> {
        // The reservation lives as long as the scan.
        let BudgetedScan {
            scan,
            reservation: _held,
        } = decoded;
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
    Ok(png)
}
