//! The HTTP API (`docs/api.md`): one file per action, each translating HTTP to a call of the
//! service layer (`crate::service`) and back; the router lists them, and the OpenAPI document
//! is generated from the same route list. Nothing below this layer imports it.

use axum::Router;
use axum::extract::{MatchedPath, Request, State};
use axum::http::{HeaderName, HeaderValue, header};
use axum::middleware::{self, Next};
use axum::response::Response;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::services::ServeDir;
use tower_http::trace::TraceLayer;
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use xrcal_shared::protocol::ErrorCode;

use crate::service::{AppError, AppState};

mod assets;
mod claims;
mod error;
mod export;
pub mod extract;
mod health;
mod jobs;
pub mod listener;
mod overlay;
mod refine;
mod result;
pub mod session;
mod submit;
mod upload;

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
        .routes(routes!(export::get_export))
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

/// The Content-Security-Policy of every response: scripts, styles and connections from this
/// origin only (the wasm client needs `wasm-unsafe-eval`; the pages have no inline script), no
/// plugins, and no framing by other sites.
const CONTENT_SECURITY_POLICY: &str = "default-src 'self'; script-src 'self' 'wasm-unsafe-eval'; \
     style-src 'self' 'unsafe-inline'; img-src 'self' blob: data:; connect-src 'self'; \
     worker-src 'self' blob:; object-src 'none'; base-uri 'none'; frame-ancestors 'none'";

/// Headers that keep a browser from framing the pages, guessing content types or sending the
/// page's URL (which can hold a job id) elsewhere.
async fn security_headers(request: Request, next: Next) -> Response {
    let mut response = next.run(request).await;
    let headers = response.headers_mut();
    for (name, value) in [
        (header::CONTENT_SECURITY_POLICY, CONTENT_SECURITY_POLICY),
        (header::X_FRAME_OPTIONS, "DENY"),
        (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
        (header::REFERRER_POLICY, "no-referrer"),
    ] {
        headers
            .entry(name)
            .or_insert(HeaderValue::from_static(value));
    }
    response
}

async fn not_found() -> AppError {
    AppError::new(
        ErrorCode::NoRoute,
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
            AppError::new(ErrorCode::MethodNotAllowed, "this endpoint does not take that method")
        })
        .layer(middleware::from_fn_with_state(state.clone(), count_requests))
        .layer(middleware::from_fn(security_headers))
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

#[cfg(test)]
mod tests {
    use std::collections::BTreeSet;

    use xrcal_shared::protocol::ErrorCode;
    use xrcal_shared::protocol::routes::Route;

    const METHODS: [&str; 5] = ["get", "post", "put", "patch", "delete"];

    /// `METHOD /path` of every operation in the OpenAPI document the router is built from.
    fn router_routes() -> BTreeSet<String> {
        let doc = serde_json::to_value(super::openapi()).unwrap();
        let mut routes = BTreeSet::new();
        for (path, item) in doc["paths"].as_object().unwrap() {
            for method in METHODS {
                if item.get(method).is_some() {
                    routes.insert(format!("{} {path}", method.to_uppercase()));
                }
            }
        }
        routes
    }

    fn api_doc() -> String {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/api.md");
        std::fs::read_to_string(path).unwrap()
    }

    /// The rows of the first table under `heading`, split into cells.
    fn table(doc: &str, heading: &str) -> Vec<Vec<String>> {
        let section = doc
            .split(&format!("\n{heading}\n"))
            .nth(1)
            .unwrap_or_else(|| panic!("docs/api.md has no '{heading}'"));
        section
            .lines()
            .skip_while(|l| !l.starts_with('|'))
            .take_while(|l| l.starts_with('|'))
            .skip(2)
            .map(|l| {
                l.trim_matches('|')
                    .split(" | ")
                    .map(|cell| cell.trim().trim_matches('`').to_owned())
                    .collect()
            })
            .collect()
    }

    #[test]
    fn docs_api_lists_exactly_the_routes_of_the_router() {
        let documented: BTreeSet<String> = table(&api_doc(), "## HTTP routes")
            .into_iter()
            .map(|row| row[0].clone())
            .collect();
        assert_eq!(documented, router_routes());
    }

    #[test]
    fn the_shared_route_helper_builds_the_router_paths() {
        let helper: BTreeSet<String> = Route::all().iter().map(Route::template).collect();
        let router: BTreeSet<String> = router_routes()
            .iter()
            .map(|route| route.split_once(' ').unwrap().1.to_owned())
            .collect();
        assert_eq!(helper, router);
    }

    #[test]
    fn docs_api_names_every_error_code_with_its_status() {
        let doc = api_doc();
        for code in ErrorCode::ALL {
            assert!(
                doc.contains(&format!("`{code}`")),
                "docs/api.md does not name the error code `{code}`"
            );
        }
        let rows = table(&doc, "## Error codes");
        assert!(rows.len() > 20, "the error table has {} rows", rows.len());
        for row in rows {
            let code = ErrorCode::ALL
                .into_iter()
                .find(|c| c.as_str() == row[0])
                .unwrap_or_else(|| panic!("docs/api.md lists an unknown code `{}`", row[0]));
            assert_eq!(
                row[1],
                code.http_status().to_string(),
                "the status of `{code}`"
            );
        }
    }
}
