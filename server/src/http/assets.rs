//! What the calibration client loads: the mesh, the image, the intrinsics and the initial pose.

use axum::Json;
use axum::extract::State;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use xrcal_shared::camera::CameraModel;
use xrcal_shared::protocol::{ErrorCode, InitialPose};

use super::extract::ApiPath;
use crate::auth::Principal;
use crate::blobs::keys;
use crate::service::access::{CALIBRATORS, job_for_role};
use crate::service::{ApiResult, AppError, AppState};
use crate::storage::JobRecord;

async fn staff_job(state: &AppState, principal: &Principal, job_id: &str) -> ApiResult<JobRecord> {
    job_for_role(
        state,
        principal,
        job_id,
        CALIBRATORS,
        "load calibration data",
    )
    .await
}

fn not_ready(job: &JobRecord) -> AppError {
    AppError::new(
        ErrorCode::NotReady,
        format!(
            "job {} is {}; its mesh and image exist once it is ready",
            job.job_id,
            job.status.as_str()
        ),
    )
}

async fn blob_response(
    state: &AppState,
    key: &str,
    content_type: &'static str,
) -> ApiResult<Response> {
    let bytes = state
        .blobs
        .get(key)
        .await?
        .ok_or_else(|| AppError::internal(&anyhow::anyhow!("blob {key} is missing")))?;
    let mut response = bytes.into_response();
    response
        .headers_mut()
        .insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    // Blobs never change once written.
    response.headers_mut().insert(
        header::CACHE_CONTROL,
        HeaderValue::from_static("private, max-age=86400, immutable"),
    );
    Ok(response)
}

/// The surface mesh (binary glTF, lidar frame).
#[utoipa::path(get, path = "/jobs/{id}/mesh", tag = "calibration", params(("id" = String, Path)),
    responses((status = 200, description = "model/gltf-binary"), (status = 409, description = "not meshed yet")))]
pub async fn get_mesh(
    State(state): State<AppState>,
    principal: Principal,
    ApiPath(job_id): ApiPath<String>,
) -> ApiResult<Response> {
    let job = staff_job(&state, &principal, &job_id).await?;
    if job.mesh.is_none() {
        return Err(not_ready(&job));
    }
    blob_response(&state, &keys::mesh(&job.scan_id), "model/gltf-binary").await
}

/// The camera image (PNG).
#[utoipa::path(get, path = "/jobs/{id}/image", tag = "calibration", params(("id" = String, Path)),
    responses((status = 200, description = "image/png"), (status = 409, description = "not meshed yet")))]
pub async fn get_image(
    State(state): State<AppState>,
    principal: Principal,
    ApiPath(job_id): ApiPath<String>,
) -> ApiResult<Response> {
    let job = staff_job(&state, &principal, &job_id).await?;
    let key = job.image_blob_key.clone().ok_or_else(|| not_ready(&job))?;
    blob_response(&state, &key, "image/png").await
}

/// The intrinsics (`CameraModel` JSON: width, height, fx, fy, cx, cy, distortion).
#[utoipa::path(get, path = "/jobs/{id}/camera", tag = "calibration", params(("id" = String, Path)),
    responses((status = 200, description = "{\"width\",\"height\",\"fx\",\"fy\",\"cx\",\"cy\",\"distortion\":{\"model\",…}}")))]
pub async fn get_camera(
    State(state): State<AppState>,
    principal: Principal,
    ApiPath(job_id): ApiPath<String>,
) -> ApiResult<Json<CameraModel>> {
    let job = staff_job(&state, &principal, &job_id).await?;
    Ok(Json(job.camera_model))
}

/// The vehicle's initial guess.
#[utoipa::path(get, path = "/jobs/{id}/initial", tag = "calibration", params(("id" = String, Path)),
    responses((status = 200, description = "{\"camera_from_lidar\": [[4×4]]}")))]
pub async fn get_initial(
    State(state): State<AppState>,
    principal: Principal,
    ApiPath(job_id): ApiPath<String>,
) -> ApiResult<Json<InitialPose>> {
    let job = staff_job(&state, &principal, &job_id).await?;
    Ok(Json(InitialPose {
        camera_from_lidar: job.initial_pose,
    }))
}
