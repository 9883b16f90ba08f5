//! The service's one error shape: `{"code": ..., "message": ..., "field": ...}` with the
//! status that fits. A client's mistake is a 4xx that says what and where; a server fault
//! is a 500 whose message is generic and whose cause goes to the log only.

use axum::Json;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use crate::map::MapError;

/// The code of an error response, for the access log and the rejection counter.
#[derive(Clone, Copy, Debug)]
pub struct ErrorCode(pub &'static str);

/// An error answered to a client.
#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    code: &'static str,
    message: String,
    field: Option<String>,
    retry_after_s: Option<u64>,
}

#[derive(Serialize)]
struct Body<'a> {
    code: &'a str,
    message: &'a str,
    #[serde(skip_serializing_if = "Option::is_none")]
    field: Option<&'a str>,
}

impl ApiError {
    fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> Self {
        Self {
            status,
            code,
            message: message.into(),
            field: None,
            retry_after_s: None,
        }
    }

    /// 400: the request is malformed.
    pub fn bad_request(message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, "bad_request", message)
    }

    /// 401: no key, or an unknown key.
    pub fn unauthorized(message: impl Into<String>) -> Self {
        Self::new(StatusCode::UNAUTHORIZED, "unauthorized", message)
    }

    /// 403: the key lacks the scope.
    pub fn forbidden(message: impl Into<String>) -> Self {
        Self::new(StatusCode::FORBIDDEN, "forbidden", message)
    }

    /// 404: no such map or scan.
    pub fn not_found(message: impl Into<String>) -> Self {
        Self::new(StatusCode::NOT_FOUND, "not_found", message)
    }

    /// 409: the request conflicts with what exists.
    pub fn conflict(message: impl Into<String>) -> Self {
        Self::new(StatusCode::CONFLICT, "conflict", message)
    }

    /// 413: the body or the scan is too large.
    pub fn too_large(message: impl Into<String>) -> Self {
        Self::new(StatusCode::PAYLOAD_TOO_LARGE, "too_large", message)
    }

    /// 415: a content type the endpoint does not take.
    pub fn unsupported_media_type(message: impl Into<String>) -> Self {
        Self::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
            message,
        )
    }

    /// 422: well-formed, but a value is not acceptable.
    pub fn unprocessable(message: impl Into<String>) -> Self {
        Self::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid", message)
    }

    /// 503 with Retry-After: the queue is full; come back later.
    pub fn overloaded(retry_after_s: u64) -> Self {
        let mut e = Self::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "overloaded",
            "the server is at its concurrency limit and its queue is full",
        );
        e.retry_after_s = Some(retry_after_s);
        e
    }

    /// 507 with Retry-After: the disk is full; nothing was stored.
    pub fn insufficient_storage(message: impl Into<String>) -> Self {
        let mut e = Self::new(
            StatusCode::INSUFFICIENT_STORAGE,
            "insufficient_storage",
            message,
        );
        e.retry_after_s = Some(60);
        e
    }

    /// 503: not ready (graphs or maps still loading).
    pub fn unavailable(message: impl Into<String>) -> Self {
        Self::new(StatusCode::SERVICE_UNAVAILABLE, "unavailable", message)
    }

    /// 408: the body arrived too slowly.
    pub fn too_slow(message: impl Into<String>) -> Self {
        Self::new(StatusCode::REQUEST_TIMEOUT, "too_slow", message)
    }

    /// 504: the request ran past its deadline.
    pub fn timeout(message: impl Into<String>) -> Self {
        Self::new(StatusCode::GATEWAY_TIMEOUT, "timeout", message)
    }

    /// 500: a fault of the server; the cause is logged, never sent.
    pub fn internal(cause: impl std::fmt::Display) -> Self {
        tracing::error!(%cause, "internal error");
        Self::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal",
            "internal error; the cause is in the server log",
        )
    }

    /// Tells the client when to try again.
    pub fn with_retry_after(mut self, seconds: u64) -> Self {
        self.retry_after_s = Some(seconds);
        self
    }

    /// 405: the path exists, the method does not.
    pub fn method_not_allowed() -> Self {
        Self::new(
            StatusCode::METHOD_NOT_ALLOWED,
            "method_not_allowed",
            "this path does not take this method (see /openapi.yaml)",
        )
    }

    /// The same error about a field inside `outer` (`manifest` + `[0].pose`).
    pub fn in_field(mut self, outer: &str) -> Self {
        self.field = Some(match self.field.take() {
            Some(f) if f == "body" => outer.to_owned(),
            Some(f) if f.starts_with('[') => format!("{outer}{f}"),
            Some(f) => format!("{outer}.{f}"),
            None => outer.to_owned(),
        });
        self
    }

    /// Names the request field the error is about.
    pub fn with_field(mut self, field: impl Into<String>) -> Self {
        self.field = Some(field.into());
        self
    }

    /// The HTTP status.
    pub fn status(&self) -> StatusCode {
        self.status
    }

    /// The request field the error is about, if one.
    pub fn field(&self) -> Option<&str> {
        self.field.as_deref()
    }

    /// The error code (`bad_request`, `overloaded`, ...), for logs and metrics.
    pub fn code(&self) -> &'static str {
        self.code
    }
}

impl std::fmt::Display for ApiError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} {}: {}",
            self.status.as_u16(),
            self.code,
            self.message
        )
    }
}

impl From<MapError> for ApiError {
    /// A map's refusal as the client's mistake where it is one; faults of the store or
    /// the index are 500s whose cause is logged.
    fn from(e: MapError) -> Self {
        if e.is_disk_full() {
            tracing::error!(error = %e, "disk full");
            return Self::insufficient_storage(
                "the server's disk is full: nothing was stored; retry later",
            );
        }
        match &e {
            MapError::NoSuchMap { name, .. } => Self::not_found(format!("no map '{name}'")),
            MapError::SpecMismatch { .. }
            | MapError::OtherGraphs { .. }
            | MapError::NoKeptScans { .. } => Self::conflict(e.to_string()),
            MapError::BadSpec { .. } => Self::unprocessable(e.to_string()),
            MapError::BadVector { .. } => Self::unprocessable(e.to_string()).with_field("body"),
            MapError::Conflict { .. } => Self::conflict(e.to_string()).with_field("frame_id"),
            MapError::Unavailable { .. } | MapError::Locked { .. } => {
                Self::unavailable(e.to_string())
            }
            // faiss refusing to build an index of these keys (a factory of the CLI's that
            // trains on more vectors than the map holds): what the upload brought.
            MapError::Index {
                operation: "build", ..
            } => Self::unprocessable(e.to_string()).with_field("body"),
            MapError::Index { .. }
            | MapError::Store { .. }
            | MapError::StoreUnusable { .. }
            | MapError::Io { .. } => Self::internal(e),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = Body {
            code: self.code,
            message: &self.message,
            field: self.field.as_deref(),
        };
        let mut response = (self.status, Json(body)).into_response();
        response.extensions_mut().insert(ErrorCode(self.code));
        if let Some(seconds) = self.retry_after_s {
            response
                .headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(seconds));
        }
        response
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_disk_is_507_with_retry_after() {
        let full = MapError::Store {
            path: "store.sqlite".into(),
            cause: rusqlite::Error::SqliteFailure(
                rusqlite::ffi::Error::new(rusqlite::ffi::SQLITE_FULL),
                None,
            ),
        };
        let response = ApiError::from(full).into_response();
        assert_eq!(response.status(), StatusCode::INSUFFICIENT_STORAGE);
        assert_eq!(response.headers()[header::RETRY_AFTER], "60");
        let no_space = MapError::Io(crate::fsutil::IoError {
            path: "snapshots".into(),
            source: std::io::Error::from(std::io::ErrorKind::StorageFull),
        });
        assert_eq!(ApiError::from(no_space).status(), 507);
    }
}
