//! What bounds the server's memory and time: body sizes, point counts, a deadline per
//! request, and a concurrency limit with a bounded queue in front of the heavy routes.
//!
//! A heavy request's body is read whole before it asks the gate for a slot, so a client
//! that sends slowly spends its own time, never a slot (the body's rate floor cuts it
//! off, `slow_body`); the bodies held at once are bounded by [`BodyBudget`]. Then the
//! request waits for a slot only while fewer than `queue` others wait; past that it is
//! answered 503 with Retry-After at once. So at most `concurrency` requests are worked on,
//! and memory stays bounded under any load.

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
    /// Most images an inference worker runs as one batch.
    pub max_batch: usize,
    /// Inference worker threads, each with its own copy of the graphs.
    pub inference_workers: usize,
    /// How long a connection may take to send a request's headers, and stay idle between
    /// requests, before it is closed: slow or idle clients cannot hold connections.
    pub header_timeout: Duration,
    /// Connections open at once (fewer where the file-descriptor limit is lower); a new
    /// one at the cap closes the oldest idle connection, or waits in the listen backlog.
    pub max_connections: usize,
    /// How long a shutdown waits for the requests in flight before it closes what is left.
    pub grace: Duration,
    /// Bytes of request bodies held in memory at once (each counted at its declared
    /// length, or its route's limit without one); at least the largest upload.
    pub max_buffered_bytes: usize,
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
            inference_workers: 1,
            header_timeout: Duration::from_secs(10),
            // Below the usual 1024 file descriptors, with room for the maps' files.
            max_connections: 768,
            grace: Duration::from_secs(30),
            // Two full batch uploads, or ~270 KITTI scans.
            max_buffered_bytes: 512 << 20,
            // A 1.9 MB KITTI scan within the 30 s deadline is ~64 kB/s: half of that is
            // the floor, after 5 s for a slow start.
            min_body_rate: 32e3,
            body_grace: Duration::from_secs(5),
        }
    }
}

/// The bytes of request bodies in memory at once, counted in KiB.
pub struct BodyBudget {
    kib: Arc<Semaphore>,
    total_kib: u32,
}

impl BodyBudget {
    /// A budget of `bytes` (at least 1 KiB).
    pub fn new(bytes: usize) -> Self {
        let total_kib = (bytes / 1024).clamp(1, u32::MAX as usize) as u32;
        Self {
            kib: Arc::new(Semaphore::new(total_kib as usize)),
            total_kib,
        }
    }

    /// Room for a body of `bytes`, waiting until bodies read before it are done with.
    pub async fn reserve(&self, bytes: u64) -> Result<OwnedSemaphorePermit, ApiError> {
        let kib = bytes.div_ceil(1024).clamp(1, self.total_kib as u64) as u32;
        self.kib
            .clone()
            .acquire_many_owned(kib)
            .await
            .map_err(|_| ApiError::unavailable("the server is shutting down"))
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
    async fn a_body_waits_for_the_budget_that_bodies_before_it_hold() {
        let budget = Arc::new(BodyBudget::new(4096));
        let held = budget.reserve(3000).await.unwrap();
        let waiter = {
            let budget = budget.clone();
            tokio::spawn(async move { budget.reserve(2000).await.map(drop) })
        };
        tokio::time::sleep(Duration::from_millis(20)).await;
        assert!(
            !waiter.is_finished(),
            "3 KiB + 2 KiB fit in a budget of 4 KiB"
        );
        drop(held);
        waiter.await.unwrap().unwrap();
        // A body larger than the whole budget waits for all of it, never forever.
        drop(budget.reserve(1 << 20).await.unwrap());
    }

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
