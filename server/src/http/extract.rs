//! Request extractors whose rejections are JSON errors: the bearer token, JSON bodies, paths
//! and queries.

use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::request::Parts;
use axum::http::{HeaderMap, header};
use serde::de::DeserializeOwned;

use xrcal_shared::protocol::ErrorCode;

use crate::auth::{Principal, authenticate};
use crate::clock::now_ms;
use crate::service::{AppError, AppState};

/// The subprotocol prefix a browser uses to send its token on a WebSocket, where it cannot set
/// headers and a query string would end up in access logs: `Sec-WebSocket-Protocol: xrcal,
/// bearer.<token>`.
pub const WS_BEARER_PREFIX: &str = "bearer.";

fn bearer_secret(headers: &HeaderMap) -> Option<String> {
    if let Some(value) = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
    {
        let (scheme, token) = value.trim().split_once(' ')?;
        return scheme
            .eq_ignore_ascii_case("bearer")
            .then(|| token.trim().to_owned());
    }
    // The subprotocol carries a token only where a browser cannot send a header: a WebSocket
    // upgrade. On any other request it is not a credential.
    let is_upgrade = headers
        .get(header::UPGRADE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.eq_ignore_ascii_case("websocket"));
    if !is_upgrade {
        return None;
    }
    let protocols = headers.get(header::SEC_WEBSOCKET_PROTOCOL)?.to_str().ok()?;
    protocols
        .split(',')
        .map(str::trim)
        .find_map(|p| p.strip_prefix(WS_BEARER_PREFIX))
        .map(str::to_owned)
}

impl FromRequestParts<AppState> for Principal {
    type Rejection = AppError;

    async fn from_request_parts(
        parts: &mut Parts,
        state: &AppState,
    ) -> Result<Self, Self::Rejection> {
        let secret = bearer_secret(&parts.headers).ok_or_else(AppError::unauthorized)?;
        authenticate(&state.store, &secret, now_ms())
            .await?
            .map_err(|refusal| AppError::new(ErrorCode::Unauthorized, refusal.message()))
    }
}

/// A JSON body whose rejection is a JSON error.
#[derive(Debug)]
pub struct ApiJson<T>(pub T);

impl<T: DeserializeOwned, S: Send + Sync> FromRequest<S> for ApiJson<T> {
    type Rejection = AppError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        match axum::Json::<T>::from_request(req, state).await {
            Ok(axum::Json(value)) => Ok(Self(value)),
            Err(rejection) => Err(AppError::with_status(
                rejection.status().as_u16(),
                ErrorCode::BadJson,
                format!(
                    "the request body is not the expected JSON: {}",
                    rejection.body_text()
                ),
            )),
        }
    }
}

/// A raw body whose rejection (over the body limit, a broken stream) is a JSON error with the
/// rejection's status, as every error is; axum's own answers in plain text.
#[derive(Debug)]
pub struct ApiBytes(pub axum::body::Bytes);

impl<S: Send + Sync> FromRequest<S> for ApiBytes {
    type Rejection = AppError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        match axum::body::Bytes::from_request(req, state).await {
            Ok(bytes) => Ok(Self(bytes)),
            Err(rejection) => Err(AppError::with_status(
                rejection.status().as_u16(),
                ErrorCode::BadJson,
                format!(
                    "the request body could not be read: {}; a pose body is a few hundred bytes",
                    rejection.body_text()
                ),
            )),
        }
    }
}

/// Path parameters whose rejection is a JSON error.
#[derive(Debug)]
pub struct ApiPath<T>(pub T);

impl<T: DeserializeOwned + Send, S: Send + Sync> FromRequestParts<S> for ApiPath<T> {
    type Rejection = AppError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        match axum::extract::Path::<T>::from_request_parts(parts, state).await {
            Ok(axum::extract::Path(value)) => Ok(Self(value)),
            Err(rejection) => Err(AppError::new(ErrorCode::BadPath, rejection.body_text())),
        }
    }
}

/// Query parameters whose rejection is a JSON error.
#[derive(Debug)]
pub struct ApiQuery<T>(pub T);

impl<T: DeserializeOwned, S: Send + Sync> FromRequestParts<S> for ApiQuery<T> {
    type Rejection = AppError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        match axum::extract::Query::<T>::from_request_parts(parts, state).await {
            Ok(axum::extract::Query(value)) => Ok(Self(value)),
            Err(rejection) => Err(AppError::new(
                ErrorCode::BadQuery,
                format!("the query string is not valid: {}", rejection.body_text()),
            )),
        }
    }
}
