//! A floor under the rate a request body arrives at. A client that trickles its body
//! (1 kB every 2 s) would otherwise hold its connection and the memory read so far until
//! the request's deadline; past a short grace, a body must keep arriving at the floor on
//! average, or it is cut off and the request answered 408. [`read_whole`] reads a body
//! under that floor and a size limit.

use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::task::{Context, Poll};
use std::time::Duration;

use axum::body::{Body, Bytes};
use http_body::{Body as _, Frame, SizeHint};
use tokio::time::{Instant, Sleep};

use super::error::ApiError;

/// A body cut off when it arrives slower than `min_rate` bytes/s on average, counted after
/// `grace`; `cut` says that it was.
pub struct RateFloor {
    inner: Body,
    started: Instant,
    received: u64,
    min_rate: f64,
    grace: Duration,
    deadline: Pin<Box<Sleep>>,
    cut: Arc<AtomicBool>,
}

impl RateFloor {
    /// Wraps `inner`; `cut` is set if it is cut off.
    pub fn new(inner: Body, min_rate: f64, grace: Duration, cut: Arc<AtomicBool>) -> Self {
        let started = Instant::now();
        Self {
            inner,
            started,
            received: 0,
            min_rate: min_rate.max(1.0),
            grace,
            deadline: Box::pin(tokio::time::sleep_until(started + grace)),
            cut,
        }
    }

    /// When the bytes received so far fall below the floor.
    fn rearm(&mut self) {
        let earned = Duration::from_secs_f64(self.received as f64 / self.min_rate);
        let deadline = self.started + earned.max(self.grace);
        self.deadline.as_mut().reset(deadline);
    }
}

impl http_body::Body for RateFloor {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, axum::Error>>> {
        let this = &mut *self;
        match Pin::new(&mut this.inner).poll_frame(cx) {
            Poll::Ready(Some(Ok(frame))) => {
                if let Some(data) = frame.data_ref() {
                    this.received += data.len() as u64;
                    this.rearm();
                }
                Poll::Ready(Some(Ok(frame)))
            }
            Poll::Pending if this.deadline.as_mut().poll(cx).is_ready() => {
                this.cut.store(true, Ordering::Relaxed);
                Poll::Ready(Some(Err(axum::Error::new("the body arrives too slowly"))))
            }
            other => other,
        }
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

/// The whole of `body`, arriving at `min_rate` bytes/s on average after `grace`: 408 when
/// it trickles, 413 past `max` bytes, 400 when the client breaks off. `declared` (the
/// Content-Length) sizes the buffer once.
pub async fn read_whole(
    body: Body,
    max: usize,
    declared: Option<u64>,
    min_rate: f64,
    grace: Duration,
) -> Result<Bytes, ApiError> {
    let cut = Arc::new(AtomicBool::new(false));
    let mut body = std::pin::pin!(RateFloor::new(body, min_rate, grace, cut.clone()));
    let mut buffer = Vec::with_capacity(declared.unwrap_or(0).min(max as u64) as usize);
    while let Some(frame) = std::future::poll_fn(|cx| body.as_mut().poll_frame(cx)).await {
        let frame = frame.map_err(|e| {
            if cut.load(Ordering::Relaxed) {
                ApiError::too_slow(format!("the body arrived at less than {min_rate} bytes/s"))
            } else {
                ApiError::bad_request(format!("the body could not be read: {e}"))
            }
            .with_field("body")
        })?;
        if let Ok(data) = frame.into_data() {
            if buffer.len() + data.len() > max {
                return Err(ApiError::too_large(format!(
                    "the body is over {max} bytes, the most this endpoint takes"
                ))
                .with_field("body"));
            }
            buffer.extend_from_slice(&data);
        }
    }
    Ok(Bytes::from(buffer))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A body whose bytes never come.
    struct Silent;

    impl http_body::Body for Silent {
        type Data = Bytes;
        type Error = std::io::Error;

        fn poll_frame(
            self: Pin<&mut Self>,
            _: &mut Context<'_>,
        ) -> Poll<Option<Result<Frame<Bytes>, std::io::Error>>> {
            Poll::Pending
        }
    }

    async fn read(inner: Body) -> (bool, bool) {
        let cut = Arc::new(AtomicBool::new(false));
        let body = RateFloor::new(inner, 1e6, Duration::from_millis(50), cut.clone());
        let read = axum::body::to_bytes(Body::new(body), usize::MAX).await;
        (read.is_ok(), cut.load(Ordering::Relaxed))
    }

    #[tokio::test]
    async fn a_body_that_stops_coming_is_cut_after_the_grace_and_a_whole_one_passes() {
        let started = std::time::Instant::now();
        assert_eq!(read(Body::new(Silent)).await, (false, true));
        assert!(started.elapsed() < Duration::from_secs(2));
        assert_eq!(read(Body::from(vec![0u8; 4096])).await, (true, false));
    }

    #[tokio::test]
    async fn a_whole_body_is_read_and_one_too_slow_or_too_large_is_refused() {
        let whole =
            |body: Body, max: usize| read_whole(body, max, None, 1e6, Duration::from_millis(50));
        let bytes = whole(Body::from(vec![7u8; 4096]), 4096).await.unwrap();
        assert_eq!(bytes.len(), 4096);
        let large = whole(Body::from(vec![7u8; 4097]), 4096).await.unwrap_err();
        assert_eq!(large.status(), 413);
        let slow = whole(Body::new(Silent), 4096).await.unwrap_err();
        assert_eq!(slow.status(), 408);
    }
}
