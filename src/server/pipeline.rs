//! A scan's way from bytes to a map key: decode, project, restore, describe, each stage
//! timed. CPU work runs on tokio's blocking pool and the graphs on the inference thread,
//! so the async runtime only ever waits.

use std::collections::BTreeMap;
use std::time::Instant;

use axum::body::Bytes;
use serde::Deserialize;

use super::error::ApiError;
use super::infer::{InferenceQueue, Work};
use super::metrics::{Metrics, Stage};
use super::state::{AppState, Core};
use crate::descriptor::fused::{self, Fusion};
use crate::descriptor::scancontext::{self, ScanContext};
use crate::descriptor::{Describe, DescribeError, Rank};
use crate::lidar::points::{self, Format, Limits, PointCloud, PointsError};
use crate::lidar::projection::RangeImage;
use crate::map::{AddReport, Place, Scan};

/// The ITDNet descriptor's name in a map's spec.
pub const ITDNET: &str = "itdnet";

/// A map's descriptor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Descriptor {
    /// LDR + LPR graphs.
    Itdnet,
    /// Scan Context (no graphs).
    Scancontext,
    /// Both, fused (`descriptor::fused`).
    #[serde(rename = "itdnet-sc")]
    ItdnetSc,
}

impl Descriptor {
    /// The name a map's spec records.
    pub fn name(self) -> &'static str {
        match self {
            Descriptor::Itdnet => ITDNET,
            Descriptor::Scancontext => scancontext::NAME,
            Descriptor::ItdnetSc => fused::NAME,
        }
    }

    /// The descriptor a map's spec names.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            ITDNET => Some(Descriptor::Itdnet),
            scancontext::NAME => Some(Descriptor::Scancontext),
            fused::NAME => Some(Descriptor::ItdnetSc),
            _ => None,
        }
    }
}

/// Milliseconds per stage of one request (several scans add up).
#[derive(Clone, Debug, Default)]
pub struct Timings(pub BTreeMap<&'static str, f64>);

impl Timings {
    /// Adds `ms` to `stage`, and one observation to its histogram.
    pub fn add(&mut self, metrics: &Metrics, stage: Stage, ms: f64) {
        *self.0.entry(stage.name()).or_default() += ms;
        metrics.stage(stage, ms / 1e3);
    }

    /// Times `f` as `stage`.
    pub fn time<R>(&mut self, metrics: &Metrics, stage: Stage, f: impl FnOnce() -> R) -> R {
        let started = Instant::now();
        let r = f();
        self.add(metrics, stage, started.elapsed().as_secs_f64() * 1e3);
        r
    }
}

/// A scan's bytes as they came, with their format.
pub struct RawScan {
    /// The bytes.
    pub bytes: Bytes,
    /// KITTI `.bin` or PCD.
    pub format: Format,
    /// The request field they came in, for errors ("body", "scans[3]").
    pub field: String,
}

/// A described scan: the map key, and the full descriptor when the key is not all of it.
pub struct Keyed {
    /// What the index searches.
    pub key: Vec<f32>,
    /// Scan Context's matrix for re-ranking.
    pub descriptor: Option<Vec<f32>>,
}

/// A decoder's refusal as the client's error: too many points is 413, bytes that are
/// not a scan 400, a scan with unusable values 422.
pub fn points_error(e: PointsError, field: &str) -> ApiError {
    match e {
        PointsError::TooManyPoints { .. } => ApiError::too_large(e.to_string()),
        PointsError::NonFinite { .. } | PointsError::Empty => {
            ApiError::unprocessable(e.to_string())
        }
        PointsError::InFile { cause, .. } => points_error(*cause, field),
        _ => ApiError::bad_request(e.to_string()),
    }
    .with_field(field)
}

fn describe_error(e: DescribeError, field: &str) -> ApiError {
    ApiError::unprocessable(e.to_string()).with_field(field)
}

/// Decodes a scan, timed.
pub fn decode(
    raw: &RawScan,
    max_points: usize,
    timings: &mut Timings,
    metrics: &Metrics,
) -> Result<PointCloud, ApiError> {
    let limits = Limits { max_points };
    timings
        .time(metrics, Stage::Decode, || {
            points::decode(&raw.bytes, raw.format, limits)
        })
        .map_err(|e| points_error(e, &raw.field))
}

/// Scan Context's matrix of a cloud, timed.
pub fn scan_context_matrix(
    cloud: &PointCloud,
    field: &str,
    timings: &mut Timings,
    metrics: &Metrics,
) -> Result<Vec<f32>, ApiError> {
    timings
        .time(metrics, Stage::Describe, || {
            ScanContext::default().describe(cloud)
        })
        .map_err(|e| describe_error(e, field))
}

/// Scan Context of a cloud, timed: (ring key, matrix).
pub fn scan_context(
    cloud: &PointCloud,
    field: &str,
    timings: &mut Timings,
    metrics: &Metrics,
) -> Result<Keyed, ApiError> {
    let matrix = scan_context_matrix(cloud, field, timings, metrics)?;
    Ok(Keyed {
        key: ScanContext::default().key(&matrix),
        descriptor: Some(matrix),
    })
}

/// Runs blocking work on tokio's blocking pool.
pub async fn blocking<R: Send + 'static>(
    f: impl FnOnce() -> Result<R, ApiError> + Send + 'static,
) -> Result<R, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(ApiError::internal)?
}

/// Map keys for uploaded scans: Scan Context on the blocking pool, or the LPR (no
/// restoration: map scans are the clean reference) on the inference thread, in chunks
/// of the thread's batch size so that a large upload does not fill its queue alone; the
/// fused descriptor adds Scan Context's matrix to the LPR's key.
pub async fn describe_for_map(
    scans: Vec<RawScan>,
    descriptor: Descriptor,
    engine: Option<&InferenceQueue>,
    max_points: usize,
    max_batch: usize,
    metrics: std::sync::Arc<Metrics>,
) -> Result<(Vec<Keyed>, Timings), ApiError> {
    match descriptor {
        Descriptor::Scancontext => {
            blocking(move || {
                let mut timings = Timings::default();
                let keyed = scans
                    .iter()
                    .map(|raw| {
                        let cloud = decode(raw, max_points, &mut timings, &metrics)?;
                        scan_context(&cloud, &raw.field, &mut timings, &metrics)
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                Ok((keyed, timings))
            })
            .await
        }
        Descriptor::Itdnet | Descriptor::ItdnetSc => {
            let engine = engine.ok_or_else(no_graphs)?.clone();
            let fused = descriptor == Descriptor::ItdnetSc;
            let (described, mut timings) = {
                let engine = engine.clone();
                let metrics = metrics.clone();
                blocking(move || {
                    let mut timings = Timings::default();
                    let described = scans
                        .iter()
                        .map(|raw| {
                            let cloud = decode(raw, max_points, &mut timings, &metrics)?;
                            let matrix = fused
                                .then(|| {
                                    scan_context_matrix(&cloud, &raw.field, &mut timings, &metrics)
                                })
                                .transpose()?;
                            let image = timings.time(&metrics, Stage::Project, || {
                                engine.projection().project(&cloud)
                            });
                            Ok((image, matrix))
                        })
                        .collect::<Result<Vec<(RangeImage, Option<Vec<f32>>)>, ApiError>>()?;
                    Ok((described, timings))
                })
                .await?
            };
            let (images, mut matrices): (Vec<RangeImage>, Vec<Option<Vec<f32>>>) =
                described.into_iter().unzip();
            let mut matrices = matrices.drain(..);
            let mut keyed = Vec::with_capacity(images.len());
            let mut images = images.into_iter().peekable();
            while images.peek().is_some() {
                let chunk: Vec<RangeImage> = images.by_ref().take(max_batch.max(1)).collect();
                let output = engine.run(chunk, Work::Describe { restore: false }).await?;
                *timings.0.entry(Stage::Lpr.name()).or_default() += output.lpr_ms;
                keyed.extend(output.descriptors.into_iter().map(|key| {
                    let descriptor = matrices.next().flatten().map(|m| Fusion::join(&key, &m));
                    Keyed { key, descriptor }
                }));
            }
            Ok((keyed, timings))
        }
    }
}

/// Describes uploaded scans with the map's descriptor and adds them with their places;
/// durable when this returns.
pub async fn describe_and_add(
    state: &AppState,
    core: &Core,
    map: &str,
    descriptor: Descriptor,
    places: Vec<Place>,
    raws: Vec<RawScan>,
) -> Result<AddReport, ApiError> {
    let (keyed, _) = describe_for_map(
        raws,
        descriptor,
        core.engine.as_ref(),
        state.limits.max_points,
        state.limits.max_batch,
        state.metrics.clone(),
    )
    .await?;
    let scans = places
        .into_iter()
        .zip(keyed)
        .map(|(place, keyed)| Scan {
            place,
            key: keyed.key,
            descriptor: keyed.descriptor,
        })
        .collect();
    core.maps.add(map, scans).await
}

/// 422 for ITDNet work on a server started without graphs.
pub fn no_graphs() -> ApiError {
    ApiError::unprocessable("this server runs without the ITDNet graphs (--models)")
        .with_field("descriptor")
}
