//! Every API path the client asks for, relative to [`super::API_PREFIX`] (INTERFACES.md): built
//! here only, so a shared route helper can replace them in one place.

/// `POST`: claims the job (or renews a claim this person holds).
pub fn claim(job_id: &str) -> String {
    format!("/jobs/{job_id}/claim")
}

/// `GET`: the camera model (JSON).
pub fn camera(job_id: &str) -> String {
    format!("/jobs/{job_id}/camera")
}

/// `GET`: the initial guess (JSON with `camera_from_lidar`).
pub fn initial(job_id: &str) -> String {
    format!("/jobs/{job_id}/initial")
}

/// `GET`: the surface mesh (GLB).
pub fn mesh(job_id: &str) -> String {
    format!("/jobs/{job_id}/mesh")
}

/// `GET`: the camera image (PNG or JPEG).
pub fn image(job_id: &str) -> String {
    format!("/jobs/{job_id}/image")
}

/// `POST`: asks the server to refine from its copy of the pose.
pub fn refine(job_id: &str) -> String {
    format!("/jobs/{job_id}/refine")
}

/// `POST`: delivers the pose to the vehicle.
pub fn submit(job_id: &str) -> String {
    format!("/jobs/{job_id}/submit")
}

/// The edit stream's WebSocket.
pub fn session(job_id: &str) -> String {
    format!("/jobs/{job_id}/session")
}
