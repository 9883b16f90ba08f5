//! What every handler shares: metrics, limits, the body budget and the concurrency gate
//! from the start,
//! and the loaded maps, keys and graphs (the "core") once loading has finished.

use std::ops::Deref;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

use super::auth::Keys;
use super::error::ApiError;
use super::infer::Graphs;
use super::limits::{BodyBudget, Gate, Limits};
use super::maps::MapService;
use super::metrics::Metrics;
use super::recent::RecentQueries;
use crate::model::manifest::Manifest;

/// What loading makes: the server answers maps and queries only with it.
pub struct Core {
    /// The maps of the data folder.
    pub maps: MapService,
    /// The accepted keys.
    pub keys: Keys,
    /// The ITDNet graphs' thread; `None` on a server started without graphs.
    pub engine: Option<Arc<dyn Graphs>>,
}

impl Core {
    /// The served graphs' manifest, if the server has graphs.
    pub fn manifest(&self) -> Option<&Manifest> {
        self.engine.as_deref().map(|g| g.manifest())
    }
}

/// The shared state; cheap to clone.
#[derive(Clone)]
pub struct AppState(Arc<Shared>);

/// The state's contents.
pub struct Shared {
    /// The metrics.
    pub metrics: Arc<Metrics>,
    /// The limits.
    pub limits: Limits,
    /// The concurrency limit of the heavy routes.
    pub gate: Gate,
    /// The bytes of heavy routes' bodies in memory at once.
    pub bodies: BodyBudget,
    /// The last queries' answers (the operator page's).
    pub recent: RecentQueries,
    core: OnceLock<Arc<Core>>,
    draining: AtomicBool,
    storage_full: AtomicBool,
}

impl Deref for AppState {
    type Target = Shared;
    fn deref(&self) -> &Shared {
        &self.0
    }
}

impl AppState {
    /// A state whose core is still loading.
    pub fn new(limits: Limits, metrics: Arc<Metrics>) -> Self {
        Self(Arc::new(Shared {
            gate: Gate::new(limits.concurrency, limits.queue),
            bodies: BodyBudget::new(
                limits
                    .max_buffered_bytes
                    .max(limits.max_upload_bytes)
                    .max(limits.max_body_bytes),
            ),
            metrics,
            limits,
            recent: RecentQueries::default(),
            core: OnceLock::new(),
            draining: AtomicBool::new(false),
            storage_full: AtomicBool::new(false),
        }))
    }

    /// The loaded core, or 503 with Retry-After while it loads.
    pub fn core(&self) -> Result<&Arc<Core>, ApiError> {
        self.0.core.get().ok_or_else(|| {
            ApiError::unavailable("the server is loading its maps and graphs").with_retry_after(1)
        })
    }

    /// Marks the server as shutting down: `/readyz` answers 503 from now on.
    pub fn set_draining(&self) {
        self.0.draining.store(true, Ordering::Relaxed);
    }

    /// Whether the server is shutting down.
    pub fn is_draining(&self) -> bool {
        self.0.draining.load(Ordering::Relaxed)
    }

    /// Records whether the last upload found the disk full (`/readyz` says so).
    pub fn set_storage_full(&self, full: bool) {
        self.0.storage_full.store(full, Ordering::Relaxed);
    }

    /// Whether the last upload found the disk full.
    pub fn storage_full(&self) -> bool {
        self.0.storage_full.load(Ordering::Relaxed)
    }

    /// Installs the core: from now on the server is ready.
    pub fn set_core(&self, core: Core) {
        if self.0.core.set(Arc::new(core)).is_err() {
            tracing::error!("the core was loaded twice; keeping the first");
        }
    }
}
