//! The accept loop: HTTP/1 connections with the bounds `axum::serve` lacks. A connection
//! must send each request's headers within [`Limits::header_timeout`], and is closed when
//! idle that long, so slow or silent clients hold neither slots nor file descriptors for
//! long; at most [`Limits::max_connections`] are open at once (fewer where the process's
//! file-descriptor limit is lower, see [`connection_cap`]); when a new client arrives at
//! the cap, the connection that has gone longest without a request in flight (idle
//! between requests, or still sending its headers) is closed for it, so a crowd of silent
//! clients cannot lock out a real one; a shutdown waits for the requests in flight at most [`Limits::grace`],
//! whatever the clients do.

use std::collections::HashMap;
use std::future::Future;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::Router;
use hyper::server::conn::http1;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::server::graceful::GracefulShutdown;
use tokio::net::TcpListener;
use tokio::sync::{Notify, Semaphore};
use tower::ServiceExt;

use super::limits::Limits;
use crate::map::lock;

/// File descriptors kept for what is not a connection: the store, snapshots, the graphs,
/// the log, the runtime's own.
const RESERVED_FDS: u64 = 64;

/// How many connections may be open at once: `wanted`, or fewer where the process may not
/// open that many files. The soft file-descriptor limit is first raised to the hard one.
pub fn connection_cap(wanted: usize) -> usize {
    let limit = raise_fd_limit();
    let room = limit.saturating_sub(RESERVED_FDS).max(1) as usize;
    if room < wanted {
        tracing::warn!(
            wanted,
            fd_limit = limit,
            cap = room,
            "the file-descriptor limit bounds the open connections"
        );
    }
    wanted.min(room).max(1)
}

/// Raises the soft limit on open files to the hard one; returns the limit now in force.
fn raise_fd_limit() -> u64 {
    let Some(limit) = super::process::open_files_limit() else {
        return u64::MAX;
    };
    if limit.rlim_cur < limit.rlim_max {
        let raised = libc::rlimit {
            rlim_cur: limit.rlim_max,
            rlim_max: limit.rlim_max,
        };
        // SAFETY: setrlimit reads the one struct we own.
        if unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &raised) } == 0 {
            return raised.rlim_cur;
        }
    }
    limit.rlim_cur
}

/// What the accept loop knows of one open connection.
#[derive(Default)]
struct Activity {
    /// Inside a request: between its headers and its answer.
    busy: AtomicBool,
    /// When it last finished a request, or opened: milliseconds since the loop started.
    idle_since_ms: AtomicU64,
}

/// Marks a connection busy for one request, and idle again once it is answered or dropped.
struct InRequest {
    activity: Arc<Activity>,
    epoch: Instant,
}

impl InRequest {
    fn start(activity: Arc<Activity>, epoch: Instant) -> Self {
        activity.busy.store(true, Ordering::Release);
        Self { activity, epoch }
    }
}

impl Drop for InRequest {
    fn drop(&mut self) {
        let now = self.epoch.elapsed().as_millis() as u64;
        self.activity.idle_since_ms.store(now, Ordering::Release);
        self.activity.busy.store(false, Ordering::Release);
    }
}

/// An open connection: what it is doing, and what closes it.
type Open = (Arc<Activity>, Arc<Notify>);

/// The open connections, by id (the last id given out first).
#[derive(Default)]
struct Connections {
    open: Mutex<(u64, HashMap<u64, Open>)>,
}

impl Connections {
    /// Registers a connection; its id, and what closes it.
    fn add(&self, activity: Arc<Activity>) -> (u64, Arc<Notify>) {
        let evict = Arc::new(Notify::new());
        let mut open = lock(&self.open);
        open.0 += 1;
        let id = open.0;
        open.1.insert(id, (activity, evict.clone()));
        (id, evict)
    }

    fn remove(&self, id: u64) {
        let mut open = lock(&self.open);
        open.1.remove(&id);
    }

    /// Closes the connection that has gone longest without a request in flight (idle
    /// between requests, or still sending its headers); none when all are inside one.
    fn evict_longest_idle(&self) {
        let mut open = lock(&self.open);
        let idle = open
            .1
            .iter()
            .filter(|(_, (a, _))| !a.busy.load(Ordering::Acquire))
            .min_by_key(|(_, (a, _))| a.idle_since_ms.load(Ordering::Acquire))
            .map(|(id, _)| *id);
        if let Some((_, evict)) = idle.and_then(|id| open.1.remove(&id)) {
            evict.notify_one();
        }
    }
}

/// Serves `app` on `listener` until `shutdown` resolves, then drains within the grace.
pub async fn serve(
    listener: TcpListener,
    app: Router,
    limits: &Limits,
    shutdown: impl Future<Output = ()>,
) {
    let slots = Arc::new(Semaphore::new(connection_cap(limits.max_connections)));
    let connections = Arc::new(Connections::default());
    let epoch = Instant::now();
    let graceful = GracefulShutdown::new();
    let mut http = http1::Builder::new();
    http.timer(TokioTimer::new())
        .header_read_timeout(limits.header_timeout);
    tokio::pin!(shutdown);
    loop {
        let stream = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok((stream, _)) => stream,
                Err(e) => {
                    // Out of file descriptors, or a connection reset while queued: the
                    // listener itself is fine, so wait a moment and go on.
                    tracing::warn!(error = %e, "accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            () = &mut shutdown => break,
        };
        let slot = match slots.clone().try_acquire_owned() {
            Ok(slot) => slot,
            Err(_) => {
                // At the cap: make room by closing an idle connection, or wait for one
                // to end when every connection is inside a request.
                connections.evict_longest_idle();
                tokio::select! {
                    slot = slots.clone().acquire_owned() => match slot {
                        Ok(slot) => slot,
                        Err(_) => break,
                    },
                    () = &mut shutdown => break,
                }
            }
        };
        let _ = stream.set_nodelay(true);
        let activity = Arc::new(Activity::default());
        activity
            .idle_since_ms
            .store(epoch.elapsed().as_millis() as u64, Ordering::Release);
        let (id, evict) = connections.add(activity.clone());
        let service = {
            let app = app.clone();
            hyper::service::service_fn(move |request: hyper::Request<hyper::body::Incoming>| {
                let in_request = InRequest::start(activity.clone(), epoch);
                let app = app.clone();
                async move {
                    let response = app.oneshot(request.map(axum::body::Body::new)).await;
                    drop(in_request);
                    response
                }
            })
        };
        let connection = graceful.watch(http.serve_connection(TokioIo::new(stream), service));
        let connections = connections.clone();
        tokio::spawn(async move {
            tokio::select! {
                ended = connection => if let Err(e) = ended {
                    tracing::debug!(error = %e, "connection ended with an error");
                },
                () = evict.notified() => tracing::debug!("idle connection closed for a new one"),
            }
            connections.remove(id);
            drop(slot);
        });
    }
    drop(listener);
    tokio::select! {
        () = graceful.shutdown() => {}
        () = tokio::time::sleep(limits.grace) => {
            tracing::warn!(grace_s = limits.grace.as_secs_f64(), "grace period over; closing the connections left");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn activity(busy: bool, idle_since_ms: u64) -> Arc<Activity> {
        Arc::new(Activity {
            busy: AtomicBool::new(busy),
            idle_since_ms: AtomicU64::new(idle_since_ms),
        })
    }

    #[tokio::test]
    async fn at_the_cap_the_longest_idle_connection_goes_and_one_in_a_request_stays() {
        let connections = Connections::default();
        let (_, recent) = connections.add(activity(false, 900));
        let (_, working) = connections.add(activity(true, 0));
        let (_, silent) = connections.add(activity(false, 100));
        connections.evict_longest_idle();
        let closed = |n: &Arc<Notify>| {
            let n = n.clone();
            async move {
                tokio::time::timeout(Duration::from_millis(20), n.notified())
                    .await
                    .is_ok()
            }
        };
        assert!(closed(&silent).await, "the one silent since 100 ms");
        assert!(!closed(&recent).await && !closed(&working).await);
        connections.evict_longest_idle();
        assert!(closed(&recent).await);
        connections.evict_longest_idle();
        assert!(
            !closed(&working).await,
            "a connection inside a request is never closed"
        );
    }
}
