//! What bounds the server's memory and time: body sizes, point counts, a deadline per
//! request, and a concurrency limit with a bounded queue in front of the heavy routes.
//!
//! A request beyond the limit waits for a slot only while fewer than `queue` others
//! wait; past that it is answered 503 with Retry-After at once. So at most
//! `concurrency` bodies are being read and worked on, and at most `queue` requests are
//! parked (with their bodies still in the socket): memory stays bounded under any load.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use super::error::ApiError;

/// The server's limits.
#[derive(Clone, Debug)]
pub struct Limits {
    /// Largest query body (one scan), bytes.
    pub max_body_bytes: usize,
    /// Largest upload body (one scan or a multipart batch), bytes.
    pub max_upload_bytes: usize,
    /// Most scans in one batch upload.
    pub max_batch_scans: usize,
    /// Most points in one scan.
    pub max_points: usize,
    /// Deadline of a request, from its arrival to its answer.
    pub timeout: Duration,
    /// Requests worked on at once (uploads and queries).
    pub concurrency: usize,
    /// Requests that may wait for a slot.
    pub queue: usize,
    /// Jobs that may wait for the inference thread.
    pub inference_queue: usize,
    /// Most images the inference thread runs as one batch.
    pub max_batch: usize,
    /// How long a connection may take to send a request's headers, and stay idle between
    /// requests, before it is closed: slow or idle clients cannot hold connections.
    pub header_timeout: Duration,
    /// Connections open at once; past it, new ones wait in the listen backlog.
    pub max_connections: usize,
    /// How long a shutdown waits for the requests in flight before it closes what is left.
    pub grace: Duration,
    /// The slowest a body may arrive, bytes/s on average, after [`Limits::body_grace`].
    pub min_body_rate: f64,
    /// How long a body may take before [`Limits::min_body_rate`] counts.
    pub body_grace: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            // A KITTI scan is ~2 MB (120k points); 1M points of x y z i is 16 MB.
            max_body_bytes: 32 << 20,
            max_upload_bytes: 256 << 20,
            max_batch_scans: 1000,
            max_points: 1_000_000,
            timeout: Duration::from_secs(30),
            concurrency: 16,
            queue: 64,
            inference_queue: 64,
            max_batch: 8,
            header_timeout: Duration::from_secs(10),
            // Below the usual 1024 file descriptors, with room for the maps' files.
            max_connections: 768,
            grace: Duration::from_secs(30),
            // A 1.9 MB KITTI scan within the 30 s deadline is ~64 kB/s: half of that is
            // the floor, after 5 s for a slow start.
            min_body_rate: 32e3,
            body_grace: Duration::from_secs(5),
        }
    }
}

/// The concurrency limit with its bounded queue.
pub struct Gate {
    slots: Arc<Semaphore>,
    waiting: AtomicUsize,
    queue: usize,
}

/// Counts a waiting request, and uncounts it however the wait ends (a cancelled
/// request included).
struct Waiting<'a>(&'a AtomicUsize);

impl Drop for Waiting<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
}

impl Gate {
    /// `concurrency` slots, `queue` places to wait.
    pub fn new(concurrency: usize, queue: usize) -> Self {
        Self {
            slots: Arc::new(Semaphore::new(concurrency.max(1))),
            waiting: AtomicUsize::new(0),
            queue,
        }
    }

    /// A slot, after waiting if there is room to; 503 with Retry-After when not.
    pub async fn enter(&self) -> Result<OwnedSemaphorePermit, ApiError> {
        if let Ok(permit) = self.slots.clone().try_acquire_owned() {
            return Ok(permit);
        }
        if self.waiting.fetch_add(1, Ordering::Relaxed) >= self.queue {
            self.waiting.fetch_sub(1, Ordering::Relaxed);
            return Err(ApiError::overloaded(1));
        }
        let _waiting = Waiting(&self.waiting);
        self.slots
            .clone()
            .acquire_owned()
            .await
            .map_err(|_| ApiError::unavailable("the server is shutting down"))
    }

    /// Requests waiting now.
    pub fn waiting(&self) -> usize {
        self.waiting.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_full_queue_is_refused_at_once_and_frees_when_the_waiters_go() {
        let gate = Arc::new(Gate::new(1, 1));
        let held = gate.enter().await.unwrap();
        let waiter = {
            let gate = gate.clone();
            tokio::spawn(async move { gate.enter().await.map(drop) })
        };
        while gate.waiting() == 0 {
            tokio::task::yield_now().await;
        }
        let refused = gate.enter().await.unwrap_err();
        assert_eq!(refused.status(), 503);
        drop(held);
        waiter.await.unwrap().unwrap();
        assert_eq!(gate.waiting(), 0);
        assert!(gate.enter().await.is_ok());
    }
}
