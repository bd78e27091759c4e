//! The HTTP API (INTERFACES.md): one file per action, the router lists them, and the OpenAPI
//! document is generated from the same route list.

use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::extract::{MatchedPath, Request, State};
use axum::http::{HeaderName, StatusCode};
use axum::middleware::{self, Next};
use axum::response::Response;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::services::ServeDir;
use tower_http::trace::TraceLayer;
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::blobs::BlobStore;
use crate::config::ServiceConfig;
use crate::metrics::{Metrics, RateLimiter};
use crate::notify::Notifier;
use crate::storage::Store;

pub mod assets;
mod claims;
pub mod error;
pub mod extract;
mod health;
mod jobs;
mod overlay;
mod refine;
mod result;
pub mod session;
mod submit;
pub mod upload;

pub use error::{ApiResult, AppError};

/// Everything a handler needs.
#[derive(Debug, Clone)]
pub struct AppState {
    /// Jobs, sessions, queue, tokens.
    pub store: Store,
    /// Scans, meshes, images.
    pub blobs: Arc<dyn BlobStore>,
    /// Configuration.
    pub config: Arc<ServiceConfig>,
    /// Wake-ups.
    pub notifier: Notifier,
    /// Counters.
    pub metrics: Arc<Metrics>,
    /// Upload rate limit per token.
    pub upload_limiter: Arc<RateLimiter>,
}

#[derive(OpenApi)]
#[openapi(
    info(
        title = "xrcal",
        description = "Remote camera-to-lidar calibration. Transforms are row-major 4×4 arrays named by \
                       direction: camera_from_lidar maps lidar points into the camera optical frame \
                       (x right, y down, z forward). Errors are {\"error\": {\"code\", \"message\"}}."
    ),
    modifiers(&BearerAuth)
)]
struct ApiDoc;

struct BearerAuth;

impl utoipa::Modify for BearerAuth {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{
            HttpAuthScheme, HttpBuilder, SecurityRequirement, SecurityScheme,
        };
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(HttpBuilder::new().scheme(HttpAuthScheme::Bearer).build()),
        );
        openapi.security = Some(vec![SecurityRequirement::new(
            "bearer",
            Vec::<String>::new(),
        )]);
    }
}

/// The versioned API routes and their OpenAPI document.
fn api_routes() -> (Router<AppState>, utoipa::openapi::OpenApi) {
    let api = OpenApiRouter::<AppState>::new()
        .routes(routes!(upload::post_scan))
        .routes(routes!(jobs::list_jobs))
        .routes(routes!(jobs::get_job))
        .routes(routes!(assets::get_mesh))
        .routes(routes!(assets::get_image))
        .routes(routes!(assets::get_camera))
        .routes(routes!(assets::get_initial))
        .routes(routes!(claims::claim))
        .routes(routes!(claims::release))
        .routes(routes!(session::session))
        .routes(routes!(refine::refine))
        .routes(routes!(submit::submit))
        .routes(routes!(result::get_result))
        .routes(routes!(overlay::get_overlay))
        .routes(routes!(health::openapi_json));
    let (router, mut doc) = OpenApiRouter::with_openapi(ApiDoc::openapi())
        .nest("/api/v1", api)
        .split_for_parts();
    let (health, health_doc) = OpenApiRouter::<AppState>::new()
        .routes(routes!(health::healthz))
        .routes(routes!(health::readyz))
        .routes(routes!(health::metrics))
        .split_for_parts();
    doc.merge(health_doc);
    (router.merge(health), doc)
}

/// The OpenAPI document (also served at `/api/v1/openapi.json`).
pub fn openapi() -> utoipa::openapi::OpenApi {
    api_routes().1
}

async fn count_requests(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_owned(), |p| p.as_str().to_owned());
    let response = next.run(request).await;
    state
        .metrics
        .record_request(&route, response.status().as_u16());
    response
}

async fn not_found() -> AppError {
    AppError::new(
        StatusCode::NOT_FOUND,
        "no_route",
        "no such endpoint; see /api/v1/openapi.json",
    )
}

/// The whole service: API, pages, health, with request ids, tracing and metrics.
pub fn app(state: AppState) -> Router {
    let (api, _doc) = api_routes();
    let request_id = HeaderName::from_static("x-request-id");
    let mut router = api.fallback(not_found);
    if let Some(web_dir) = &state.config.http.web_dir {
        router =
            router.fallback_service(ServeDir::new(web_dir).fallback(axum::routing::any(not_found)));
    }
    router
        .method_not_allowed_fallback(|| async {
            AppError::new(StatusCode::METHOD_NOT_ALLOWED, "method_not_allowed", "this endpoint does not take that method")
        })
        .layer(middleware::from_fn_with_state(state.clone(), count_requests))
        .layer(
            TraceLayer::new_for_http().make_span_with(|request: &Request| {
                // Only the path: query strings and headers may carry secrets.
                let id = request.headers().get("x-request-id").and_then(|v| v.to_str().ok()).unwrap_or("");
                tracing::info_span!("request", method = %request.method(), path = %request.uri().path(), request_id = %id)
            }),
        )
        .layer(PropagateRequestIdLayer::new(request_id.clone()))
        .layer(SetRequestIdLayer::new(request_id, MakeRequestUuid))
        .with_state(state)
}

/// Milliseconds since the Unix epoch.
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_millis()).unwrap_or(i64::MAX))
}

/// A duration in milliseconds for the store.
pub fn millis(duration: Duration) -> i64 {
    i64::try_from(duration.as_millis()).unwrap_or(i64::MAX)
}
