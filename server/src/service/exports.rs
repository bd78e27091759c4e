//! A delivered job's extrinsic as a file (`crate::export`), for `GET /jobs/{id}/export` and
//! `xrcal export`.

use xrcal_shared::protocol::{ErrorCode, JobStatus};

use super::access::visible_job;
use super::{ApiResult, AppError, AppState};
use crate::auth::Principal;
use crate::export::{ExportError, ExportFormat, ExportOptions, Extrinsic, render};
use crate::storage::JobRecord;

/// An export, ready to send.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExportFile {
    /// What it is.
    pub format: ExportFormat,
    /// Its name, for `Content-Disposition`.
    pub file_name: String,
    /// Its text.
    pub text: String,
}

/// Renders a delivered job in `format`; `not_delivered` before there is a result,
/// `lens_not_representable` where the format cannot hold the camera, `no_lidar_mount` for the
/// mount of a lidar the scan's TF tree does not hang from a frame of its own. The frames are the scan's
/// own (a scan without frame ids gets `lidar` and the camera's name).
pub fn export_job(
    job: &JobRecord,
    format: ExportFormat,
    options: ExportOptions,
) -> ApiResult<ExportFile> {
    let (Some(result), JobStatus::Delivered) = (&job.result, job.status) else {
        return Err(AppError::new(
            ErrorCode::NotDelivered,
            format!(
                "job {} is {}; it can be exported once it is delivered",
                job.job_id,
                job.status.as_str()
            ),
        ));
    };
    let non_empty = |text: &'_ str| -> Option<String> { (!text.is_empty()).then(|| text.into()) };
    let lidar_frame = non_empty(&job.frames.lidar_frame).unwrap_or_else(|| "lidar".into());
    let camera_frame = non_empty(&job.frames.camera_frame).unwrap_or_else(|| job.camera.clone());
    let extrinsic = Extrinsic {
        job_id: &job.job_id,
        lidar_frame: &lidar_frame,
        camera_frame: &camera_frame,
        result,
        camera: &job.camera_model,
        lidar_mount: job.frames.lidar_mount.as_ref(),
    };
    Ok(ExportFile {
        format,
        file_name: format.file_name(&job.job_id),
        text: render(format, &extrinsic, options).map_err(|e| {
            let code = match e {
                ExportError::NoLidarMount { .. } => ErrorCode::NoLidarMount,
                ExportError::DistortionDropped { .. } | ExportError::ModelUnsupported { .. } => {
                    ErrorCode::LensNotRepresentable
                }
            };
            AppError::new(code, e.to_string())
        })?,
    })
}

/// [`export_job`] of a job the principal may see (a vehicle its own, every other role all).
pub async fn export(
    state: &AppState,
    principal: &Principal,
    job_id: &str,
    format: ExportFormat,
    options: ExportOptions,
) -> ApiResult<ExportFile> {
    let job = visible_job(state, principal, job_id).await?;
    export_job(&job, format, options)
}
