//! Every error code the service sends, one enum for the server that writes them and the clients
//! that act on them.

use serde::{Deserialize, Serialize};

/// The stable, snake_case code of an error (`{"error": {"code", "message"}}` over HTTP, and the
/// edit stream's error frames). A code this build does not know (a newer server) reads as
/// [`ErrorCode::Other`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    // Who may call.
    /// No token, or one the server does not know (401).
    Unauthorized,
    /// The token's role may not do this (403).
    Forbidden,
    /// No such object visible to this token (404; also another vehicle's).
    NotFound,
    /// No such endpoint (404).
    NoRoute,
    /// The endpoint does not take that method (405).
    MethodNotAllowed,
    /// Too many requests with this token (429, with `Retry-After`).
    RateLimited,
    /// The server failed; it was logged (500).
    Internal,
    /// A dependency (the database) is unreachable (503).
    Unavailable,
    /// The server's disk (blobs or database) is full: nothing was stored (507).
    StorageFull,

    // Requests the server cannot read.
    /// The body is not the expected JSON.
    BadJson,
    /// A path parameter is malformed.
    BadPath,
    /// The query string is malformed.
    BadQuery,
    /// An unknown job status in a filter.
    BadStatus,
    /// A page size out of range.
    BadLimit,
    /// A cursor this server did not hand out.
    BadCursor,
    /// An `Idempotency-Key` that is empty, too long or not ASCII.
    BadIdempotencyKey,
    /// A `Content-Digest` header that cannot be read.
    BadDigest,
    /// The body does not match its `Content-Digest`.
    DigestMismatch,
    /// The body is not `application/octet-stream` or `application/x-mcap` (415).
    UnsupportedMediaType,
    /// The upload was cut off before its end.
    UploadInterrupted,
    /// The session endpoint was called without a WebSocket upgrade (426).
    WebsocketRequired,
    /// The job or the token has as many open sessions as the server allows (429).
    TooManySessions,

    // Scans that are not usable.
    /// Over the upload size limit (413).
    ScanTooLarge,
    /// Not an MCAP file.
    NotMcap,
    /// The MCAP file ends before its footer.
    ScanTruncated,
    /// An MCAP chunk claims more than the decompression cap.
    ChunkTooLarge,
    /// The MCAP container is damaged.
    ScanDamaged,
    /// No usable `PointCloud2`.
    NoPointCloud,
    /// A camera without its `CameraInfo`.
    NoCameraInfo,
    /// No camera image, or an image without a camera.
    NoCamera,
    /// No `/tf_static` path between the lidar and a camera.
    NoTransform,
    /// Any other reason the content is not a usable scan.
    ScanInvalid,

    // Calibration jobs and their sessions.
    /// The job is not meshed yet (409).
    NotReady,
    /// The job's status does not allow this (409).
    NotClaimable,
    /// Another person holds the claim (409).
    ClaimedByOther,
    /// This token does not hold the job's live claim (409).
    NotHolder,
    /// The job has no delivered result yet (409).
    NotDelivered,
    /// The export format cannot hold the job's camera (its distortion or model) (422).
    LensNotRepresentable,
    /// The scan's TF tree gives the lidar no mount of its own to correct (422).
    NoLidarMount,
    /// An edit's `seq` skips ahead of the session.
    SeqGap,
    /// An edit's `seq` holds another edit (written by another connection of the claim).
    SeqConflict,
    /// An edit that cannot be applied (unknown anchor, …); it used no `seq`.
    BadEdit,
    /// A WebSocket frame that is not an edit frame.
    BadFrame,
    /// A queued refinement could not run.
    RefineFailed,

    /// A code this build does not know.
    #[serde(other)]
    Other,
}

impl ErrorCode {
    /// Every code the service sends ([`ErrorCode::Other`] is only read).
    pub const ALL: [ErrorCode; 44] = [
        ErrorCode::Unauthorized,
        ErrorCode::Forbidden,
        ErrorCode::NotFound,
        ErrorCode::NoRoute,
        ErrorCode::MethodNotAllowed,
        ErrorCode::RateLimited,
        ErrorCode::Internal,
        ErrorCode::Unavailable,
        ErrorCode::StorageFull,
        ErrorCode::BadJson,
        ErrorCode::BadPath,
        ErrorCode::BadQuery,
        ErrorCode::BadStatus,
        ErrorCode::BadLimit,
        ErrorCode::BadCursor,
        ErrorCode::BadIdempotencyKey,
        ErrorCode::BadDigest,
        ErrorCode::DigestMismatch,
        ErrorCode::UnsupportedMediaType,
        ErrorCode::UploadInterrupted,
        ErrorCode::WebsocketRequired,
        ErrorCode::TooManySessions,
        ErrorCode::ScanTooLarge,
        ErrorCode::NotMcap,
        ErrorCode::ScanTruncated,
        ErrorCode::ChunkTooLarge,
        ErrorCode::ScanDamaged,
        ErrorCode::NoPointCloud,
        ErrorCode::NoCameraInfo,
        ErrorCode::NoCamera,
        ErrorCode::NoTransform,
        ErrorCode::ScanInvalid,
        ErrorCode::NotReady,
        ErrorCode::NotClaimable,
        ErrorCode::ClaimedByOther,
        ErrorCode::NotHolder,
        ErrorCode::NotDelivered,
        ErrorCode::LensNotRepresentable,
        ErrorCode::NoLidarMount,
        ErrorCode::SeqGap,
        ErrorCode::SeqConflict,
        ErrorCode::BadEdit,
        ErrorCode::BadFrame,
        ErrorCode::RefineFailed,
    ];

    /// The snake_case name on the wire.
    pub fn as_str(self) -> &'static str {
        match self {
            ErrorCode::Unauthorized => "unauthorized",
            ErrorCode::Forbidden => "forbidden",
            ErrorCode::NotFound => "not_found",
            ErrorCode::NoRoute => "no_route",
            ErrorCode::MethodNotAllowed => "method_not_allowed",
            ErrorCode::RateLimited => "rate_limited",
            ErrorCode::Internal => "internal",
            ErrorCode::Unavailable => "unavailable",
            ErrorCode::StorageFull => "storage_full",
            ErrorCode::BadJson => "bad_json",
            ErrorCode::BadPath => "bad_path",
            ErrorCode::BadQuery => "bad_query",
            ErrorCode::BadStatus => "bad_status",
            ErrorCode::BadLimit => "bad_limit",
            ErrorCode::BadCursor => "bad_cursor",
            ErrorCode::BadIdempotencyKey => "bad_idempotency_key",
            ErrorCode::BadDigest => "bad_digest",
            ErrorCode::DigestMismatch => "digest_mismatch",
            ErrorCode::UnsupportedMediaType => "unsupported_media_type",
            ErrorCode::UploadInterrupted => "upload_interrupted",
            ErrorCode::WebsocketRequired => "websocket_required",
            ErrorCode::TooManySessions => "too_many_sessions",
            ErrorCode::ScanTooLarge => "scan_too_large",
            ErrorCode::NotMcap => "not_mcap",
            ErrorCode::ScanTruncated => "scan_truncated",
            ErrorCode::ChunkTooLarge => "chunk_too_large",
            ErrorCode::ScanDamaged => "scan_damaged",
            ErrorCode::NoPointCloud => "no_point_cloud",
            ErrorCode::NoCameraInfo => "no_camera_info",
            ErrorCode::NoCamera => "no_camera",
            ErrorCode::NoTransform => "no_transform",
            ErrorCode::ScanInvalid => "scan_invalid",
            ErrorCode::NotReady => "not_ready",
            ErrorCode::NotClaimable => "not_claimable",
            ErrorCode::ClaimedByOther => "claimed_by_other",
            ErrorCode::NotHolder => "not_holder",
            ErrorCode::NotDelivered => "not_delivered",
            ErrorCode::LensNotRepresentable => "lens_not_representable",
            ErrorCode::NoLidarMount => "no_lidar_mount",
            ErrorCode::SeqGap => "seq_gap",
            ErrorCode::SeqConflict => "seq_conflict",
            ErrorCode::BadEdit => "bad_edit",
            ErrorCode::BadFrame => "bad_frame",
            ErrorCode::RefineFailed => "refine_failed",
            ErrorCode::Other => "other",
        }
    }

    /// The HTTP status this code is sent with when it answers a request (the edit stream's
    /// frames carry no status). The `bad_json` of a body the server cannot take at all may come
    /// with the status the body's framing calls for instead (413, 415).
    pub fn http_status(self) -> u16 {
        match self {
            ErrorCode::Unauthorized => 401,
            ErrorCode::Forbidden => 403,
            ErrorCode::NotFound | ErrorCode::NoRoute => 404,
            ErrorCode::MethodNotAllowed => 405,
            ErrorCode::RateLimited | ErrorCode::TooManySessions => 429,
            ErrorCode::Internal | ErrorCode::Other => 500,
            ErrorCode::Unavailable => 503,
            ErrorCode::StorageFull => 507,
            ErrorCode::UnsupportedMediaType => 415,
            ErrorCode::WebsocketRequired => 426,
            ErrorCode::ScanTooLarge => 413,
            ErrorCode::BadJson
            | ErrorCode::BadPath
            | ErrorCode::BadQuery
            | ErrorCode::BadStatus
            | ErrorCode::BadLimit
            | ErrorCode::BadCursor
            | ErrorCode::BadIdempotencyKey
            | ErrorCode::BadDigest
            | ErrorCode::DigestMismatch
            | ErrorCode::UploadInterrupted
            | ErrorCode::SeqGap
            | ErrorCode::SeqConflict
            | ErrorCode::BadEdit
            | ErrorCode::BadFrame => 400,
            ErrorCode::NotMcap
            | ErrorCode::ScanTruncated
            | ErrorCode::ChunkTooLarge
            | ErrorCode::ScanDamaged
            | ErrorCode::NoPointCloud
            | ErrorCode::NoCameraInfo
            | ErrorCode::NoCamera
            | ErrorCode::NoTransform
            | ErrorCode::ScanInvalid
            | ErrorCode::LensNotRepresentable
            | ErrorCode::NoLidarMount
            | ErrorCode::RefineFailed => 422,
            ErrorCode::NotReady
            | ErrorCode::NotClaimable
            | ErrorCode::ClaimedByOther
            | ErrorCode::NotHolder
            | ErrorCode::NotDelivered => 409,
        }
    }
}

impl std::fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_match_serde_and_unknown_codes_read_as_other() {
        for code in ErrorCode::ALL {
            let json = serde_json::to_string(&code).unwrap();
            assert_eq!(json, format!("\"{}\"", code.as_str()));
            assert_eq!(serde_json::from_str::<ErrorCode>(&json).unwrap(), code);
        }
        let unknown: ErrorCode = serde_json::from_str("\"from_a_newer_server\"").unwrap();
        assert_eq!(unknown, ErrorCode::Other);
    }

    #[test]
    fn every_code_is_listed_once() {
        let mut names: Vec<_> = ErrorCode::ALL.iter().map(|c| c.as_str()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), ErrorCode::ALL.len());
    }
}
