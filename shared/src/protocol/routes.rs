//! The HTTP paths of the API, built in one place for every client (the browser, the command
//! line, the tests). The server's router declares the same templates; a server test checks that
//! every [`Route::template`] is one of its routes.

/// The prefix of the versioned API.
pub const API_PREFIX: &str = "/api/v1";

/// A part of a job that has its own endpoint under `/api/v1/jobs/{id}/`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum JobEndpoint {
    /// `mesh`: the surface mesh (GLB).
    Mesh,
    /// `image`: the camera image (PNG).
    Image,
    /// `camera`: the intrinsics.
    Camera,
    /// `initial`: the vehicle's guess.
    Initial,
    /// `claim`: take the lease.
    Claim,
    /// `release`: give it back.
    Release,
    /// `session`: the edit stream (WebSocket).
    Session,
    /// `refine`: queue automatic refinement.
    Refine,
    /// `submit`: deliver a pose.
    Submit,
    /// `result`: the delivered extrinsic (long-poll).
    Result,
    /// `overlay.png`: lidar points over the image.
    Overlay,
    /// `export`: the delivered extrinsic as a file.
    Export,
}

impl JobEndpoint {
    /// Every endpoint.
    pub const ALL: [JobEndpoint; 12] = [
        JobEndpoint::Mesh,
        JobEndpoint::Image,
        JobEndpoint::Camera,
        JobEndpoint::Initial,
        JobEndpoint::Claim,
        JobEndpoint::Release,
        JobEndpoint::Session,
        JobEndpoint::Refine,
        JobEndpoint::Submit,
        JobEndpoint::Result,
        JobEndpoint::Overlay,
        JobEndpoint::Export,
    ];

    /// The last path segment.
    pub fn segment(self) -> &'static str {
        match self {
            JobEndpoint::Mesh => "mesh",
            JobEndpoint::Image => "image",
            JobEndpoint::Camera => "camera",
            JobEndpoint::Initial => "initial",
            JobEndpoint::Claim => "claim",
            JobEndpoint::Release => "release",
            JobEndpoint::Session => "session",
            JobEndpoint::Refine => "refine",
            JobEndpoint::Submit => "submit",
            JobEndpoint::Result => "result",
            JobEndpoint::Overlay => "overlay.png",
            JobEndpoint::Export => "export",
        }
    }
}

/// One API route, with its path parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Route<'a> {
    /// `/api/v1/scans`: uploads.
    Scans,
    /// `/api/v1/jobs`: the job list.
    Jobs,
    /// `/api/v1/jobs/{id}`: one job.
    Job(&'a str),
    /// `/api/v1/jobs/{id}/…`: a part of one job.
    JobPart(&'a str, JobEndpoint),
    /// `/api/v1/openapi.json`.
    OpenApi,
    /// `/healthz`.
    Healthz,
    /// `/readyz`.
    Readyz,
    /// `/metrics`.
    Metrics,
}

impl Route<'_> {
    /// The path to request, path parameters percent-encoded (an id from a URL or a file cannot
    /// reach another route).
    pub fn path(&self) -> String {
        self.build(&encode_segment)
    }

    /// The path with its parameters as `{name}`, as the router declares it.
    pub fn template(&self) -> String {
        self.build(&|_| "{id}".to_owned())
    }

    fn build(&self, param: &dyn Fn(&str) -> String) -> String {
        match self {
            Route::Scans => format!("{API_PREFIX}/scans"),
            Route::Jobs => format!("{API_PREFIX}/jobs"),
            Route::Job(id) => format!("{API_PREFIX}/jobs/{}", param(id)),
            Route::JobPart(id, part) => {
                format!("{API_PREFIX}/jobs/{}/{}", param(id), part.segment())
            }
            Route::OpenApi => format!("{API_PREFIX}/openapi.json"),
            Route::Healthz => "/healthz".to_owned(),
            Route::Readyz => "/readyz".to_owned(),
            Route::Metrics => "/metrics".to_owned(),
        }
    }

    /// Every route (with a placeholder id), for checks against the router.
    pub fn all() -> Vec<Route<'static>> {
        let mut routes = vec![
            Route::Scans,
            Route::Jobs,
            Route::Job("{id}"),
            Route::OpenApi,
            Route::Healthz,
            Route::Readyz,
            Route::Metrics,
        ];
        routes.extend(JobEndpoint::ALL.map(|part| Route::JobPart("{id}", part)));
        routes
    }
}

/// Percent-encodes everything but RFC 3986's unreserved characters.
fn encode_segment(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for byte in text.bytes() {
        if byte.is_ascii_alphanumeric() || matches!(byte, b'-' | b'.' | b'_' | b'~') {
            out.push(char::from(byte));
        } else {
            out.push_str(&format!("%{byte:02X}"));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_encode_their_parameters() {
        assert_eq!(Route::Job("job_abc").path(), "/api/v1/jobs/job_abc");
        assert_eq!(
            Route::JobPart("a/../b c", JobEndpoint::Result).path(),
            "/api/v1/jobs/a%2F..%2Fb%20c/result"
        );
        assert_eq!(
            Route::JobPart("x", JobEndpoint::Overlay).template(),
            "/api/v1/jobs/{id}/overlay.png"
        );
        assert_eq!(Route::Healthz.path(), "/healthz");
    }

    #[test]
    fn every_route_has_its_own_template() {
        let mut templates: Vec<_> = Route::all().iter().map(Route::template).collect();
        templates.sort();
        templates.dedup();
        assert_eq!(templates.len(), Route::all().len());
    }
}
