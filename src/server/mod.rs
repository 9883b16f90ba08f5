//! The place-recognition service over HTTP (`api/openapi.yaml`): axum on tokio, with
//! the work kept off the async runtime (decoding and Scan Context on the blocking pool,
//! the graphs on their own thread, the store's commits on the map writer's).
//!
//! One module per job: [`routes`] (the endpoints), [`extract`] (caller, map id and query
//! string as extractors), [`request`] (reading bodies), [`pipeline`] (scan to answer or
//! map scan, through [`crate::place`]), [`auth`] and [`keys`] (who may do what),
//! [`limits`] (bounds and the concurrency gate), `listen` (the accept loop and its
//! connection bounds), `slow_body` (the body's rate floor), [`metrics`] and `process`
//! (the process's own), [`recent`] (the last answers), [`logging`],
//! [`maps`] (the store behind its lock and writer), [`infer`] (the inference thread and
//! the [`infer::Graphs`] seam), [`state`], `web` (the operator page and the API
//! reference).
//!
//! A data folder holds `keys.json` (hashed keys) and `maps/` (a [`crate::map::Maps`]
//! directory). The listener is bound first and answers `/healthz` at once; the maps
//! and graphs load behind it, and `/readyz` says when they have.

pub mod auth;
pub mod encoding;
pub mod error;
pub mod extract;
pub mod infer;
pub mod keys;
pub mod limits;
mod listen;
pub mod logging;
pub mod maps;
pub mod metrics;
pub mod pipeline;
mod process;
pub mod recent;
pub mod request;
pub mod routes;
mod seed;
mod slow_body;
pub mod state;
mod web;

use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;

use axum::Router;
use axum::body::Body;
use axum::extract::{DefaultBodyLimit, Request, State};
use axum::http::{HeaderValue, header};
use axum::middleware::{Next, from_fn_with_state};
use axum::response::{IntoResponse, Response};
use axum::routing::{MethodRouter, get, post};
use thiserror::Error;
use tokio::net::TcpListener;

pub use seed::Seed;

use crate::map::MapError;
use crate::model::engine::{Engine, EngineError};
use crate::model::runtime::SessionConfig;
use encoding::Encoding;
use error::ApiError;
use infer::InferenceQueue;
use keys::{KeyError, Scope};
use limits::Limits;
use maps::MapService;
use metrics::Metrics;
use state::{AppState, Core};

/// Largest `POST /v1/maps` body: a map's spec is a few dozen bytes.
const MAX_SPEC_BYTES: usize = 64 << 10;

/// How to serve.
#[derive(Clone, Debug)]
pub struct Config {
    /// The data folder (`keys.json`, `maps/`), created if missing.
    pub data: PathBuf,
    /// The graphs' folder (`manifest.json`, `ldr.onnx`, `lpr.onnx`); `None` serves
    /// Scan Context maps only.
    pub models: Option<PathBuf>,
    /// ONNX Runtime sessions.
    pub session: SessionConfig,
    /// Bounds on requests.
    pub limits: Limits,
    /// A map to build on first start.
    pub seed: Option<Seed>,
    /// Reads need no key (`--open-reads`); writes always do.
    pub open_reads: bool,
}

/// Why the server could not start or stopped.
#[derive(Debug, Error)]
pub enum ServeError {
    /// The key file.
    #[error(transparent)]
    Keys(#[from] KeyError),
    /// The map directory.
    #[error(transparent)]
    Maps(#[from] MapError),
    /// The graphs.
    #[error("the graphs in {dir}: {cause}")]
    Engine {
        /// Their folder.
        dir: PathBuf,
        /// The cause.
        #[source]
        cause: EngineError,
    },
    /// Serving, or a thread, failed.
    #[error("{what}: {cause}")]
    Io {
        /// What was being done.
        what: String,
        /// The cause.
        #[source]
        cause: std::io::Error,
    },
    /// A server thread failed.
    #[error("a server thread failed: {0}")]
    Thread(String),
    /// The first-start map could not be built.
    #[error("building the first-start map: {0}")]
    Seed(String),
}

/// The router: every endpoint of the contract with its layers.
pub fn app(state: AppState) -> Router {
    let limits = &state.limits;
    // The heavy routes: each behind the guard, with its body limit.
    let heavy = |path: &str, handler: MethodRouter<AppState>, max_body: usize, need: Scope| {
        Router::new()
            .route(path, handler.layer(DefaultBodyLimit::max(max_body)))
            .route_layer(from_fn_with_state((state.clone(), max_body, need), guard))
    };
    Router::new()
        .route("/healthz", get(routes::healthz))
        .route("/readyz", get(routes::readyz))
        .route("/metrics", get(routes::metrics))
        .route("/openapi.yaml", get(routes::openapi))
        .route("/ui", get(web::ui))
        .route("/docs", get(web::docs))
        .route("/assets/{*path}", get(web::asset))
        .route(
            "/v1/maps",
            get(routes::list_maps)
                .post(routes::create_map)
                .layer(DefaultBodyLimit::max(MAX_SPEC_BYTES)),
        )
        .route(
            "/v1/maps/{id}",
            get(routes::get_map).delete(routes::delete_map),
        )
        .route(
            "/v1/maps/{id}/calibration",
            post(routes::calibrate_map)
                .delete(routes::clear_calibration)
                .layer(DefaultBodyLimit::max(MAX_SPEC_BYTES)),
        )
        .route("/v1/maps/{id}/scans", get(routes::list_scans))
        .route(
            "/v1/maps/{id}/scans/{frame_id}",
            get(routes::get_scan).delete(routes::delete_scan),
        )
        .route("/v1/queries/recent", get(routes::recent_queries))
        .merge(heavy(
            "/v1/maps/{id}/scans",
            post(routes::upload),
            limits.max_upload_bytes,
            Scope::Write,
        ))
        .merge(heavy(
            "/v1/maps/{id}/batches",
            post(routes::upload_batch),
            limits.max_upload_bytes,
            Scope::Write,
        ))
        .merge(heavy(
            "/v1/maps/{id}/query",
            post(routes::query),
            limits.max_body_bytes,
            Scope::Read,
        ))
        .fallback(routes::not_found)
        .method_not_allowed_fallback(routes::method_not_allowed)
        .layer(from_fn_with_state(state.clone(), logging::access_log))
        .with_state(state)
}

/// The middleware of the heavy routes: the key is checked first, so that no unknown
/// caller holds any of the body budget; a declared body over the route's limit is refused
/// before anything is read; then the body is read whole, within the body budget and at
/// the floor rate ([`slow_body`], 408 past it), before the request asks the gate for a
/// slot, so a slow sender never holds one; then the handler, which inflates a gzip or zstd
/// body in the slot once the request's key is checked ([`request::bytes`], to at most the
/// same limit: an unknown caller cannot make the server inflate); all within the request's
/// deadline (504 past it). A timed-out upload may still commit: it is idempotent by frame
/// id, so the client's retry is safe. An error answer may leave the body unread in the
/// socket, so it closes the connection rather than read a stranger's bytes as the next
/// request.
async fn guard(
    State((state, max_body, need)): State<(AppState, usize, Scope)>,
    request: Request,
    next: Next,
) -> Response {
    let declared = request
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok()?.parse::<u64>().ok());
    let work = async {
        let core = extract::authorize(&state, request.headers(), need).await?;
        if let Some(length) = declared.filter(|n| *n > max_body as u64) {
            return Err(ApiError::too_large(format!(
                "the body declares {length} bytes; this endpoint takes at most {max_body}"
            ))
            .with_field("body"));
        }
        let encoding = Encoding::of(request.headers())?;
        // An encoded body is held twice: as sent, and inflated to at most the limit.
        let inflated = match encoding {
            Encoding::Identity => 0,
            _ => max_body as u64,
        };
        let _room = state
            .bodies
            .reserve(declared.unwrap_or(max_body as u64) + inflated)
            .await?;
        let (mut parts, body) = request.into_parts();
        let limits = &state.limits;
        let bytes = slow_body::read_whole(
            body,
            max_body,
            declared,
            limits.min_body_rate,
            limits.body_grace,
        )
        .await?;
        let _slot = state.gate.enter().await?;
        parts
            .headers
            .insert(header::CONTENT_LENGTH, bytes.len().into());
        parts
            .extensions
            .insert(request::Inflate { limit: max_body });
        parts
            .extensions
            .insert(extract::Checked { core, scope: need });
        Ok::<_, ApiError>(
            next.run(Request::from_parts(parts, Body::from(bytes)))
                .await,
        )
    };
    let mut response = match tokio::time::timeout(state.limits.timeout, work).await {
        Ok(Ok(response)) => response,
        Ok(Err(e)) => e.into_response(),
        Err(_) => ApiError::timeout(format!(
            "the request ran past its deadline of {} s",
            state.limits.timeout.as_secs_f64()
        ))
        .into_response(),
    };
    if !response.status().is_success() {
        response
            .headers_mut()
            .insert(header::CONNECTION, HeaderValue::from_static("close"));
    }
    response
}

/// Loads keys, maps and graphs (and builds the first-start map), then makes the
/// server ready.
async fn load(state: AppState, config: Config) -> Result<(), ServeError> {
    let metrics = state.metrics.clone();
    let limits = state.limits.clone();
    let (data, models, session, open_reads) = (
        config.data.clone(),
        config.models.clone(),
        config.session.clone(),
        config.open_reads,
    );
    let core = tokio::task::spawn_blocking(move || -> Result<Core, ServeError> {
        crate::fsutil::create_private_dir(&data).map_err(|cause| ServeError::Io {
            what: format!("creating {}", data.display()),
            cause,
        })?;
        let keys = auth::Keys::open(&data.join("keys.json"), open_reads)?;
        let maps = MapService::open(&data.join("maps"), metrics.clone())?;
        let engine = match models {
            None => None,
            Some(dir) => {
                let engines = (0..limits.inference_workers.max(1))
                    .map(|_| Engine::load(&dir, &session))
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|cause| ServeError::Engine { dir, cause })?;
                let queue = InferenceQueue::start(
                    engines,
                    limits.inference_queue,
                    limits.max_batch,
                    metrics,
                )
                .map_err(|cause| ServeError::Io {
                    what: "starting the inference thread".into(),
                    cause,
                })?;
                Some(Arc::new(queue) as Arc<dyn infer::Graphs>)
            }
        };
        Ok(Core { maps, keys, engine })
    })
    .await
    .map_err(|e| ServeError::Thread(e.to_string()))??;
    if let Some(seed) = &config.seed {
        seed::seed(&core, seed, &state).await?;
    }
    let maps = core.maps.sizes();
    tracing::info!(
        maps = maps.len(),
        scans = maps.iter().map(|(_, n)| n).sum::<usize>(),
        models = core
            .engine
            .as_ref()
            .map_or("none", |e| e.manifest().preset.as_str()),
        "ready"
    );
    state.set_core(core);
    Ok(())
}

/// Serves on `listener` until `shutdown` resolves, then drains the requests in flight
/// and snapshots the maps. A failure to load is returned at once.
pub async fn serve(
    listener: TcpListener,
    config: Config,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    let state = AppState::new(config.limits.clone(), Arc::new(Metrics::default()));
    let (failed, load_failed) = tokio::sync::oneshot::channel();
    {
        let state = state.clone();
        tokio::spawn(async move {
            if let Err(e) = load(state, config).await {
                let _ = failed.send(e);
            }
        });
    }
    // Readiness turns 503 first, so that a load balancer stops sending, then the requests
    // in flight drain.
    let draining = {
        let state = state.clone();
        async move {
            shutdown.await;
            state.set_draining();
        }
    };
    let limits = state.limits.clone();
    tokio::select! {
        () = listen::serve(listener, app(state.clone()), &limits, draining) => {}
        Ok(e) = load_failed => return Err(e),
    }
    tracing::info!("drained; closing the maps");
    tokio::task::spawn_blocking(move || {
        if let Ok(core) = state.core() {
            core.maps.close();
        }
    })
    .await
    .map_err(|e| ServeError::Thread(e.to_string()))?;
    Ok(())
}

/// Resolves on ctrl-c or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        if tokio::signal::ctrl_c().await.is_err() {
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {},
        () = term => {},
    }
    tracing::info!("shutdown signal: draining the requests in flight");
}
