//! Prometheus metrics, written out in the text exposition format at `/metrics`.
//!
//! A handful of histograms and counters needs no metrics framework: each is a few
//! atomics or a small map behind a mutex, and rendering is string formatting. Gauges
//! that the server can read at scrape time (queue depth, map sizes) are read then, not
//! kept here, so they can never drift from the truth.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::Mutex;
use std::sync::atomic::{AtomicI64, Ordering};

/// Latency buckets, seconds: from a fast Scan Context search to a slow batch upload.
const SECONDS: &[f64] = &[
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0,
];

/// Inference batch sizes.
const SIZES: &[f64] = &[1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0];

/// A stage of the work on a scan, timed for the stage histograms and the answer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Stage {
    /// Bytes to points.
    Decode,
    /// Points to a range image.
    Project,
    /// Restoration (LDR).
    Ldr,
    /// The learned descriptor (LPR).
    Lpr,
    /// Scan Context.
    Describe,
    /// The index search and the places' lookup.
    Search,
    /// The store's transaction (uploads).
    Store,
}

impl Stage {
    /// The stage's name in metrics and in `timings_ms`.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Decode => "decode",
            Stage::Project => "project",
            Stage::Ldr => "ldr",
            Stage::Lpr => "lpr",
            Stage::Describe => "describe",
            Stage::Search => "search",
            Stage::Store => "store",
        }
    }
}

#[derive(Clone, Debug)]
struct Histogram {
    bounds: &'static [f64],
    counts: Vec<u64>,
    sum: f64,
    count: u64,
}

impl Histogram {
    fn new(bounds: &'static [f64]) -> Self {
        Self {
            bounds,
            counts: vec![0; bounds.len()],
            sum: 0.0,
            count: 0,
        }
    }

    fn observe(&mut self, value: f64) {
        if let Some(i) = self.bounds.iter().position(|&b| value <= b) {
            self.counts[i] += 1;
        }
        self.sum += value;
        self.count += 1;
    }

    /// Writes `name_bucket`, `name_sum` and `name_count` with `labels` (`k="v",...`).
    fn render(&self, out: &mut String, name: &str, labels: &str) {
        let sep = if labels.is_empty() { "" } else { "," };
        let mut cumulative = 0;
        for (bound, count) in self.bounds.iter().zip(&self.counts) {
            cumulative += count;
            let _ = writeln!(
                out,
                "{name}_bucket{{{labels}{sep}le=\"{bound}\"}} {cumulative}"
            );
        }
        let _ = writeln!(
            out,
            "{name}_bucket{{{labels}{sep}le=\"+Inf\"}} {}",
            self.count
        );
        let _ = writeln!(out, "{name}_sum{{{labels}}} {}", self.sum);
        let _ = writeln!(out, "{name}_count{{{labels}}} {}", self.count);
    }
}

/// The service's metrics.
pub struct Metrics {
    requests: Mutex<BTreeMap<(String, String, u16), Histogram>>,
    stages: Mutex<BTreeMap<Stage, Histogram>>,
    batches: Mutex<Histogram>,
    rejections: Mutex<BTreeMap<&'static str, u64>>,
    in_flight: AtomicI64,
}

impl Default for Metrics {
    fn default() -> Self {
        Self {
            requests: Mutex::default(),
            stages: Mutex::default(),
            batches: Mutex::new(Histogram::new(SIZES)),
            rejections: Mutex::default(),
            in_flight: AtomicI64::new(0),
        }
    }
}

/// What `/metrics` reads from the rest of the server when it is scraped.
pub struct Gauges {
    /// Jobs waiting for the inference thread.
    pub queue_depth: usize,
    /// Requests waiting for a concurrency slot.
    pub waiting: usize,
    /// Scans per map.
    pub map_sizes: Vec<(String, usize)>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // A panic while a metric was updated leaves a number, not a broken invariant.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Escapes a label value (backslash, quote, newline).
fn label(value: &str) -> String {
    value
        .replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

impl Metrics {
    /// One request done: its matched route (or `unmatched`), method, status and seconds.
    pub fn request(&self, route: &str, method: &str, status: u16, seconds: f64) {
        lock(&self.requests)
            .entry((route.to_owned(), method.to_owned(), status))
            .or_insert_with(|| Histogram::new(SECONDS))
            .observe(seconds);
    }

    /// One stage of one scan's work.
    pub fn stage(&self, stage: Stage, seconds: f64) {
        lock(&self.stages)
            .entry(stage)
            .or_insert_with(|| Histogram::new(SECONDS))
            .observe(seconds);
    }

    /// One inference batch of `size` images.
    pub fn batch(&self, size: usize) {
        lock(&self.batches).observe(size as f64);
    }

    /// One request refused before it was worked on, for `reason` (the error code).
    pub fn rejection(&self, reason: &'static str) {
        *lock(&self.rejections).entry(reason).or_default() += 1;
    }

    /// A request entered (+1) or left (-1).
    pub fn in_flight(&self, delta: i64) {
        self.in_flight.fetch_add(delta, Ordering::Relaxed);
    }

    /// The text exposition.
    pub fn render(&self, gauges: &Gauges) -> String {
        let mut out = String::new();
        out.push_str(
            "# HELP itdnet_http_request_duration_seconds Request latency by route and status.\n\
             # TYPE itdnet_http_request_duration_seconds histogram\n",
        );
        for ((route, method, status), h) in lock(&self.requests).iter() {
            let labels = format!(
                "route=\"{}\",method=\"{}\",status=\"{status}\"",
                label(route),
                label(method)
            );
            h.render(&mut out, "itdnet_http_request_duration_seconds", &labels);
        }
        out.push_str(
            "# HELP itdnet_stage_duration_seconds Time per stage of a scan's work.\n\
             # TYPE itdnet_stage_duration_seconds histogram\n",
        );
        for (stage, h) in lock(&self.stages).iter() {
            let labels = format!("stage=\"{}\"", stage.name());
            h.render(&mut out, "itdnet_stage_duration_seconds", &labels);
        }
        out.push_str(
            "# HELP itdnet_inference_batch_size Images per inference batch.\n\
             # TYPE itdnet_inference_batch_size histogram\n",
        );
        lock(&self.batches).render(&mut out, "itdnet_inference_batch_size", "");
        out.push_str(
            "# HELP itdnet_rejections_total Requests refused, by error code.\n\
             # TYPE itdnet_rejections_total counter\n",
        );
        for (reason, n) in lock(&self.rejections).iter() {
            let _ = writeln!(out, "itdnet_rejections_total{{reason=\"{reason}\"}} {n}");
        }
        let _ = write!(
            out,
            "# HELP itdnet_http_in_flight Requests being served.\n\
             # TYPE itdnet_http_in_flight gauge\n\
             itdnet_http_in_flight {}\n\
             # HELP itdnet_inference_queue_depth Jobs waiting for the inference thread.\n\
             # TYPE itdnet_inference_queue_depth gauge\n\
             itdnet_inference_queue_depth {}\n\
             # HELP itdnet_concurrency_waiting Requests waiting for a concurrency slot.\n\
             # TYPE itdnet_concurrency_waiting gauge\n\
             itdnet_concurrency_waiting {}\n\
             # HELP itdnet_map_scans Scans per map.\n\
             # TYPE itdnet_map_scans gauge\n",
            self.in_flight.load(Ordering::Relaxed),
            gauges.queue_depth,
            gauges.waiting,
        );
        for (map, n) in &gauges.map_sizes {
            let _ = writeln!(out, "itdnet_map_scans{{map=\"{}\"}} {n}", label(map));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_buckets_are_cumulative_and_end_with_the_count() {
        let m = Metrics::default();
        m.request("/v1/maps", "GET", 200, 0.0007);
        m.request("/v1/maps", "GET", 200, 0.02);
        m.request("/v1/maps", "GET", 200, 100.0);
        let text = m.render(&Gauges {
            queue_depth: 3,
            waiting: 0,
            map_sizes: vec![("a\"b".into(), 7)],
        });
        let labels = "route=\"/v1/maps\",method=\"GET\",status=\"200\"";
        assert!(text.contains(&format!(
            "itdnet_http_request_duration_seconds_bucket{{{labels},le=\"0.001\"}} 1"
        )));
        assert!(text.contains(&format!(
            "itdnet_http_request_duration_seconds_bucket{{{labels},le=\"30\"}} 2"
        )));
        assert!(text.contains(&format!(
            "itdnet_http_request_duration_seconds_bucket{{{labels},le=\"+Inf\"}} 3"
        )));
        assert!(text.contains("itdnet_inference_queue_depth 3"));
        assert!(text.contains("itdnet_map_scans{map=\"a\\\"b\"} 7"));
    }
}
