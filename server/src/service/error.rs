//! The one error type of the service's operations: a stable [`ErrorCode`], a message that says
//! what to do, and the HTTP status it is answered with (`http::error` writes it as
//! `{"error": {"code", "message"}}`). Internals never reach the caller.

use xrcal_shared::protocol::{ErrorBody, ErrorCode};

/// An error with a stable code and a message that says what to do.
#[derive(Debug)]
pub struct AppError {
    code: ErrorCode,
    message: String,
    /// Where the status is not the code's usual one (see [`ErrorCode::http_status`]).
    status_override: Option<u16>,
    retry_after_secs: Option<u64>,
}

impl AppError {
    /// An error answered with the code's usual status.
    pub fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        Self {
            code,
            message: message.into(),
            status_override: None,
            retry_after_secs: None,
        }
    }

    /// An error answered with another status than the code's usual one.
    pub fn with_status(status: u16, code: ErrorCode, message: impl Into<String>) -> Self {
        Self {
            status_override: Some(status),
            ..Self::new(code, message)
        }
    }

    /// 401: no or unknown token.
    pub fn unauthorized() -> Self {
        Self::new(
            ErrorCode::Unauthorized,
            "send a valid token as 'Authorization: Bearer <token>' (make one with `xrcal admin create-token`)",
        )
    }

    /// 403: the token's role may not do this.
    pub fn forbidden(what: &str) -> Self {
        Self::new(
            ErrorCode::Forbidden,
            format!("this token's role may not {what}"),
        )
    }

    /// 404 (also for another vehicle's job, so ids do not leak).
    pub fn not_found(what: &str) -> Self {
        Self::new(
            ErrorCode::NotFound,
            format!("no {what} with that id is visible to this token"),
        )
    }

    /// 429 with a Retry-After.
    pub fn rate_limited(retry_after_secs: u64) -> Self {
        Self {
            retry_after_secs: Some(retry_after_secs),
            ..Self::new(
                ErrorCode::RateLimited,
                format!("too many uploads with this token; retry after {retry_after_secs} s"),
            )
        }
    }

    /// 500/503: logged here once, with a generic message to the caller.
    pub fn internal(error: &anyhow::Error) -> Self {
        let is_database_outage = error.chain().any(|cause| {
            cause.downcast_ref::<sqlx::Error>().is_some_and(|e| {
                matches!(
                    e,
                    sqlx::Error::PoolTimedOut | sqlx::Error::PoolClosed | sqlx::Error::Io(_)
                )
            })
        });
        tracing::error!(error = format!("{error:#}"), "request failed");
        if is_storage_full(error) {
            Self::new(
                ErrorCode::StorageFull,
                "the server's disk is full, so nothing was stored; retry later (an operator must \
                 free space)",
            )
        } else if is_database_outage {
            Self::new(
                ErrorCode::Unavailable,
                "the database is unreachable; retry in a few seconds",
            )
        } else {
            Self::new(
                ErrorCode::Internal,
                "the server failed; it was logged — retry, and report it if it persists",
            )
        }
    }

    /// The HTTP status it is answered with.
    pub fn status(&self) -> u16 {
        self.status_override
            .unwrap_or_else(|| self.code.http_status())
    }

    /// The code.
    pub fn code(&self) -> ErrorCode {
        self.code
    }

    /// Seconds the caller should wait before retrying, when the answer says so.
    pub fn retry_after_secs(&self) -> Option<u64> {
        self.retry_after_secs
    }

    /// The wire body.
    pub fn body(&self) -> ErrorBody {
        ErrorBody {
            code: self.code,
            message: self.message.clone(),
        }
    }
}

/// Whether a failure is a full disk: `ENOSPC` or `EDQUOT` from a file write, SQLite's
/// `SQLITE_FULL` (13), PostgreSQL's `disk_full` (53100).
pub fn is_storage_full(error: &anyhow::Error) -> bool {
    error.chain().any(|cause| {
        if let Some(io) = cause.downcast_ref::<std::io::Error>() {
            return matches!(
                io.kind(),
                std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded
            );
        }
        if let Some(sqlx::Error::Database(database)) = cause.downcast_ref::<sqlx::Error>() {
            return matches!(database.code().as_deref(), Some("13" | "53100"))
                || database.message().contains("database or disk is full");
        }
        false
    })
}

impl From<anyhow::Error> for AppError {
    fn from(error: anyhow::Error) -> Self {
        Self::internal(&error)
    }
}

/// The result of a service operation.
pub type ApiResult<T> = Result<T, AppError>;
