//! The operator page (`/ui`) and the API reference (`/docs`): static files of `web/`,
//! embedded in the binary so that they work offline and always match the server. The
//! pages need no key; the data they show comes from the API, with the key the operator
//! types in.

use axum::extract::Path;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};

use super::error::ApiError;

/// What the pages may load: their own files, the API, inline styles (Redoc's and
/// uPlot's), and Redoc's search worker from a blob.
const POLICY: &str = "default-src 'self'; style-src 'self' 'unsafe-inline'; \
     img-src 'self' data:; worker-src 'self' blob:; frame-ancestors 'none'";

/// The files under `/assets/`: name, content type, bytes. Vendored libraries keep their
/// version in their folder's name, so a cached copy is never stale.
const ASSETS: &[(&str, &str, &[u8])] = &[
    (
        "ui.js",
        "text/javascript",
        include_bytes!("../../web/ui.js"),
    ),
    ("ui.css", "text/css", include_bytes!("../../web/ui.css")),
    (
        "uplot-1.6.32/uPlot.iife.min.js",
        "text/javascript",
        include_bytes!("../../web/vendor/uplot-1.6.32/uPlot.iife.min.js"),
    ),
    (
        "uplot-1.6.32/uPlot.min.css",
        "text/css",
        include_bytes!("../../web/vendor/uplot-1.6.32/uPlot.min.css"),
    ),
    (
        "redoc-2.5.4/redoc.standalone.js",
        "text/javascript",
        include_bytes!("../../web/vendor/redoc-2.5.4/redoc.standalone.js"),
    ),
];

fn page(html: &'static str) -> Response {
    (
        [
            (
                header::CONTENT_TYPE,
                HeaderValue::from_static("text/html; charset=utf-8"),
            ),
            (
                header::CONTENT_SECURITY_POLICY,
                HeaderValue::from_static(POLICY),
            ),
            (header::CACHE_CONTROL, HeaderValue::from_static("no-cache")),
        ],
        html,
    )
        .into_response()
}

/// `GET /ui`: the operator page.
pub async fn ui() -> Response {
    page(include_str!("../../web/ui.html"))
}

/// `GET /docs`: the API reference (Redoc over `/openapi.yaml`).
pub async fn docs() -> Response {
    page(include_str!("../../web/docs.html"))
}

/// `GET /assets/{*path}`: the pages' scripts, styles and vendored libraries.
pub async fn asset(Path(path): Path<String>) -> Result<Response, ApiError> {
    let (_, kind, bytes) = ASSETS
        .iter()
        .find(|(name, _, _)| *name == path)
        .ok_or_else(|| ApiError::not_found(format!("no asset '{path}'")))?;
    Ok((
        [
            (header::CONTENT_TYPE, HeaderValue::from_static(kind)),
            (
                header::CACHE_CONTROL,
                HeaderValue::from_static("public, max-age=3600"),
            ),
            (
                header::X_CONTENT_TYPE_OPTIONS,
                HeaderValue::from_static("nosniff"),
            ),
        ],
        *bytes,
    )
        .into_response())
}
