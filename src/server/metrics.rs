//! Prometheus metrics, written out in the text exposition format at `/metrics`.
//!
//! A handful of histograms and counters needs no metrics framework: each is a few
//! atomics or a small map behind a mutex, and rendering is string formatting. Gauges
//! that the server can read at scrape time (queue depth, map sizes) are read then, not
//! kept here, so they can never drift from the truth.

use crate::map::lock;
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

/// Top-1 descriptor distances: the learned descriptors are unit vectors (0 to 2 apart),
/// Scan Context's distance lies in 0..1; the thresholds sit near 0.2-0.6.
const DISTANCES: &[f64] = &[
    0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6, 0.65, 0.7, 0.8, 0.9, 1.0,
    1.25, 1.5, 2.0,
];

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
    answers: Mutex<BTreeMap<(String, bool), u64>>,
    top_distances: Mutex<BTreeMap<String, Histogram>>,
    in_flight: AtomicI64,
}

impl Default for Metrics {
    fn default() -> Self {
        Self {
            requests: Mutex::default(),
            stages: Mutex::default(),
            batches: Mutex::new(Histogram::new(SIZES)),
            rejections: Mutex::default(),
            answers: Mutex::default(),
            top_distances: Mutex::default(),
            in_flight: AtomicI64::new(0),
        }
    }
}

/// The graphs a server serves, as `/readyz` and `itdnet_build_info` name them.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ServedGraphs {
    /// The manifest's preset.
    pub preset: String,
    /// The sensor the graphs' projection is for.
    pub sensor: String,
    /// The intensity scale of that projection.
    pub intensity_scale: f64,
    /// The LDR's sha256, when the graphs have an LDR.
    pub ldr_sha256: Option<String>,
    /// The LPR's sha256.
    pub lpr_sha256: String,
}

impl ServedGraphs {
    /// What `manifest` says of its graphs.
    pub fn of(manifest: &crate::model::manifest::Manifest) -> Self {
        Self {
            preset: manifest.preset.clone(),
            sensor: manifest.projection.sensor.clone(),
            intensity_scale: manifest.projection.intensity_scale,
            ldr_sha256: manifest.graphs.ldr.as_ref().map(|g| g.sha256.clone()),
            lpr_sha256: manifest.graphs.lpr.sha256.clone(),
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
    /// The graphs served, when the server has graphs.
    pub graphs: Option<ServedGraphs>,
    /// The maps' folder, whose file system's free space is reported (once loaded).
    pub data: Option<std::path::PathBuf>,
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

    /// One query answered from map `map`: whether its nearest place was a match, and
    /// that place's distance (none when the map is empty).
    pub fn answer(&self, map: &str, is_match: bool, top_distance: Option<f32>) {
        *lock(&self.answers)
            .entry((map.to_owned(), is_match))
            .or_default() += 1;
        if let Some(distance) = top_distance {
            lock(&self.top_distances)
                .entry(map.to_owned())
                .or_insert_with(|| Histogram::new(DISTANCES))
                .observe(f64::from(distance));
        }
    }

    /// A map was deleted: its outcome series go with it.
    pub fn forget_map(&self, map: &str) {
        lock(&self.answers).retain(|(m, _), _| m != map);
        lock(&self.top_distances).remove(map);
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
        out.push_str(
            "# HELP itdnet_query_answers_total Queries answered, by map and whether the nearest place matched.\n\
             # TYPE itdnet_query_answers_total counter\n",
        );
        for ((map, is_match), n) in lock(&self.answers).iter() {
            let _ = writeln!(
                out,
                "itdnet_query_answers_total{{map=\"{}\",match=\"{is_match}\"}} {n}",
                label(map)
            );
        }
        out.push_str(
            "# HELP itdnet_query_top1_distance Descriptor distance of each answer's nearest place, by map.\n\
             # TYPE itdnet_query_top1_distance histogram\n",
        );
        for (map, h) in lock(&self.top_distances).iter() {
            let labels = format!("map=\"{}\"", label(map));
            h.render(&mut out, "itdnet_query_top1_distance", &labels);
        }
        let graphs = match &gauges.graphs {
            Some(g) => format!(
                ",preset=\"{}\",ldr_sha256=\"{}\",lpr_sha256=\"{}\"",
                label(&g.preset),
                label(g.ldr_sha256.as_deref().unwrap_or("")),
                label(&g.lpr_sha256)
            ),
            None => String::new(),
        };
        let _ = write!(
            out,
            "# HELP itdnet_build_info The server's version and the graphs it serves; always 1.\n\
             # TYPE itdnet_build_info gauge\n\
             itdnet_build_info{{version=\"{}\"{graphs}}} 1\n\
             # HELP itdnet_http_requests_in_flight Requests being served.\n\
             # TYPE itdnet_http_requests_in_flight gauge\n\
             itdnet_http_requests_in_flight {}\n\
             # HELP itdnet_inference_queue_depth Jobs waiting for the inference thread.\n\
             # TYPE itdnet_inference_queue_depth gauge\n\
             itdnet_inference_queue_depth {}\n\
             # HELP itdnet_concurrency_waiting_requests Requests waiting for a concurrency slot.\n\
             # TYPE itdnet_concurrency_waiting_requests gauge\n\
             itdnet_concurrency_waiting_requests {}\n\
             # HELP itdnet_map_scans Scans per map.\n\
             # TYPE itdnet_map_scans gauge\n",
            env!("CARGO_PKG_VERSION"),
            self.in_flight.load(Ordering::Relaxed),
            gauges.queue_depth,
            gauges.waiting,
        );
        for (map, n) in &gauges.map_sizes {
            let _ = writeln!(out, "itdnet_map_scans{{map=\"{}\"}} {n}", label(map));
        }
        super::process::render(&mut out, gauges.data.as_deref());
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
            graphs: None,
            data: None,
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

    #[test]
    fn answers_count_matches_per_map_and_histogram_the_nearest_distance() {
        let m = Metrics::default();
        m.answer("kitti-07", true, Some(0.12));
        m.answer("kitti-07", true, Some(0.3));
        m.answer("kitti-07", false, Some(0.9));
        m.answer("empty", false, None);
        let gauges = Gauges {
            queue_depth: 0,
            waiting: 0,
            map_sizes: vec![],
            graphs: Some(ServedGraphs {
                preset: "bev".into(),
                sensor: "hdl64".into(),
                intensity_scale: 1.0,
                ldr_sha256: Some("aa".into()),
                lpr_sha256: "bb".into(),
            }),
            data: Some(".".into()),
        };
        let text = m.render(&gauges);
        assert!(text.contains("itdnet_query_answers_total{map=\"kitti-07\",match=\"true\"} 2"));
        assert!(text.contains("itdnet_query_answers_total{map=\"kitti-07\",match=\"false\"} 1"));
        assert!(text.contains("itdnet_query_answers_total{map=\"empty\",match=\"false\"} 1"));
        assert!(text.contains("itdnet_query_top1_distance_bucket{map=\"kitti-07\",le=\"0.15\"} 1"));
        assert!(text.contains("itdnet_query_top1_distance_count{map=\"kitti-07\"} 3"));
        assert!(!text.contains("itdnet_query_top1_distance_count{map=\"empty\"}"));
        let version = env!("CARGO_PKG_VERSION");
        assert!(text.contains(&format!(
            "itdnet_build_info{{version=\"{version}\",preset=\"bev\",ldr_sha256=\"aa\",lpr_sha256=\"bb\"}} 1"
        )));
        m.forget_map("kitti-07");
        assert!(!m.render(&gauges).contains("map=\"kitti-07\""));
    }
}
