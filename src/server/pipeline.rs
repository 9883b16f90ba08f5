//! A scan's way from bytes to an answer or a map scan: decode, project, restore,
//! describe, each stage timed; then the library's [`crate::place`] ranks and decides, as
//! it does for `itdnet query` and the evaluator. CPU work runs on tokio's blocking pool
//! and the graphs on the inference thread, so the async runtime only ever waits.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Instant;

use axum::body::Bytes;

use super::error::ApiError;
use super::infer::{Graphs, Work};
use super::metrics::{Metrics, Stage};
use super::state::{AppState, Core};
use crate::descriptor::fused::Fusion;
use crate::descriptor::itdnet;
use crate::descriptor::scancontext::ScanContext;
use crate::descriptor::{Describe, DescribeError, Kind, Rank};
use crate::lidar::points::{self, Format, Limits, Point, PointCloud, PointsError};
use crate::lidar::projection::{Projection, RangeImage};
use crate::lidar::source::{Fitted, Stated, fit};
use crate::map::{AddReport, MapSpec, Place};
use crate::place::PlaceError;
use crate::place::query::{Answer, Restoration, answers_restored};

/// Milliseconds per stage of one request (several scans add up).
#[derive(Clone, Debug, Default)]
pub struct Timings(pub BTreeMap<&'static str, f64>);

impl Timings {
    /// Adds `ms` to `stage`, and one observation to its histogram.
    pub fn add(&mut self, metrics: &Metrics, stage: Stage, ms: f64) {
        self.record(stage, ms);
        metrics.stage(stage, ms / 1e3);
    }

    /// Adds `ms` to `stage` only: the inference thread observes its own stages.
    fn record(&mut self, stage: Stage, ms: f64) {
        *self.0.entry(stage.name()).or_default() += ms;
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

/// The map a request's scans go to, and what the request says of them.
#[derive(Clone, Debug)]
pub struct Target {
    /// The map's id.
    pub map: String,
    /// Its descriptor.
    pub kind: Kind,
    /// Its spec: the sensor and intensity scale its scans must fit, whether it keeps them.
    pub spec: MapSpec,
    /// What the request says of its scans' sensor and intensity scale.
    pub stated: Stated,
}

impl Target {
    /// Map `map` of `spec` as the target of scans of which a request says `stated`, if its
    /// descriptor is one the server knows.
    pub fn new(map: &str, spec: MapSpec, stated: Stated) -> Result<Self, String> {
        let kind = Kind::from_name(&spec.descriptor).map_err(|_| {
            format!(
                "the map's descriptor '{}' is not served here",
                spec.descriptor
            )
        })?;
        Ok(Self {
            map: map.to_owned(),
            kind,
            spec,
            stated,
        })
    }

    /// The projection that makes the map's scans into the images of `graphs`.
    fn projection(&self, graphs: &dyn Graphs) -> Projection {
        self.spec.source.projection(graphs.projection())
    }
}

/// A decoder's refusal as the client's error: too many points is 413, bytes that are
/// not a scan 400, a scan with unusable values 422.
pub fn points_error(e: PointsError, field: &str) -> ApiError {
    match e {
        PointsError::TooManyPoints { .. } => ApiError::too_large(e.to_string()),
        PointsError::AllNonFinite { .. } | PointsError::Empty => {
            ApiError::unprocessable(e.to_string())
        }
        PointsError::InFile { cause, .. } => points_error(*cause, field),
        _ => ApiError::bad_request(e.to_string()),
    }
    .with_field(field)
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
fn scan_context_matrix(
    cloud: &PointCloud,
    field: &str,
    timings: &mut Timings,
    metrics: &Metrics,
) -> Result<Vec<f32>, ApiError> {
    timings
        .time(metrics, Stage::Describe, || {
            ScanContext::default().describe(cloud)
        })
        .map_err(|e| ApiError::unprocessable(e.to_string()).with_field(field))
}

/// Runs blocking work on tokio's blocking pool.
pub async fn blocking<R: Send + 'static>(
    f: impl FnOnce() -> Result<R, ApiError> + Send + 'static,
) -> Result<R, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(ApiError::internal)?
}

/// 422 for ITDNet work on a server started without graphs.
pub fn no_graphs() -> ApiError {
    ApiError::unprocessable("this server runs without the ITDNet graphs (--models)")
        .with_field("descriptor")
}

/// How a descriptor ranks with the served graphs (the registry's [`Kind::ranking`]).
pub fn ranking(core: &Core, kind: Kind) -> Result<Box<dyn Rank + Send + Sync>, ApiError> {
    kind.ranking(core.manifest()).map_err(|e| match e {
        DescribeError::ModelsRequired { .. } => no_graphs(),
        other => ApiError::unprocessable(other.to_string()).with_field("descriptor"),
    })
}

/// A decoded scan on its way: how it fit the map's source, Scan Context's matrix and the
/// graphs' image, where needed, and the cloud itself for a map that keeps its scans.
#[derive(Clone)]
struct Prepared {
    field: String,
    fitted: Fitted,
    matrix: Option<Vec<f32>>,
    image: Option<RangeImage>,
    cloud: Option<Arc<PointCloud>>,
}

/// What describing map scans gave: their descriptors in order, the records left out for a
/// NaN or infinite value (over all the scans), and the clouds, when asked for.
pub struct Described {
    /// One per scan, in order.
    pub descriptors: Vec<Vec<f32>>,
    /// Records dropped at decoding (`PointCloud::dropped`), summed.
    pub dropped_points: usize,
    /// One per scan with `keep_clouds`, else none.
    pub clouds: Vec<Arc<PointCloud>>,
}

/// The descriptors of scans for a map, in order, as `kind` makes them: as the scans came,
/// unrestored (a map's scans are the clean reference). The graphs take the images in
/// chunks of the inference thread's batch size, so that a large upload does not fill
/// their queue alone. With `keep_clouds` the decoded clouds come back too.
pub async fn describe(
    state: &AppState,
    core: &Core,
    target: &Target,
    scans: Vec<RawScan>,
    keep_clouds: bool,
) -> Result<Described, ApiError> {
    let graphs = graphs_for(core, target.kind, false)?;
    // Every scan's image waits in memory until the graphs take it (128 KiB at 2 x 64 x 256):
    // a batch of a thousand one-point scans, a body of 160 kB, would hold 128 MiB, so the
    // images are held within the body budget too.
    let _images = match &graphs {
        Some(graphs) => {
            let p = target.projection(&**graphs);
            let bytes = scans.len() * 2 * p.height * p.width * std::mem::size_of::<f32>();
            Some(state.bodies.reserve(bytes as u64).await?)
        }
        None => None,
    };
    let (mut prepared, timings, dropped_points) =
        prepare(state, graphs.clone(), target, false, scans, keep_clouds).await?;
    let clouds = prepared.iter_mut().filter_map(|p| p.cloud.take()).collect();
    let (descriptors, _) = finish(state, graphs, target, false, prepared, timings).await?;
    Ok(Described {
        descriptors,
        dropped_points,
        clouds,
    })
}

/// The graphs describing with `kind` (and restoring, with `restore`) needs, if any.
fn graphs_for(core: &Core, kind: Kind, restore: bool) -> Result<Option<Arc<dyn Graphs>>, ApiError> {
    match (kind.is_learned() || restore, &core.engine) {
        (false, _) => Ok(None),
        (true, Some(graphs)) => Ok(Some(graphs.clone())),
        (true, None) => Err(no_graphs()),
    }
}

/// Decodes the scans, fits each to the map's sensor and intensity scale, and makes what
/// describing them takes: Scan Context's matrix of the cloud as it came (unless the cloud
/// is to be restored first), the graphs' image.
async fn prepare(
    state: &AppState,
    graphs: Option<Arc<dyn Graphs>>,
    target: &Target,
    restore: bool,
    scans: Vec<RawScan>,
    keep_clouds: bool,
) -> Result<(Vec<Prepared>, Timings, usize), ApiError> {
    let kind = target.kind;
    let restores_cloud = restore && !kind.is_learned();
    let (metrics, max_points) = (state.metrics.clone(), state.limits.max_points);
    // Kept clouds are held until the batch is stored: at most the points of an upload at
    // its limit in x y z i floats, however far compressed scans inflate.
    let max_kept_points = state.limits.max_upload_bytes / std::mem::size_of::<Point>();
    let (source, stated) = (target.spec.source, target.stated);
    let projection = graphs.as_deref().map(|g| target.projection(g));
    blocking(move || {
        let mut timings = Timings::default();
        let (mut dropped, mut kept_points) = (0, 0);
        let prepared = scans
            .iter()
            .map(|raw| {
                let mut cloud = decode(raw, max_points, &mut timings, &metrics)?;
                dropped += cloud.dropped;
                if keep_clouds {
                    kept_points += cloud.points.len();
                    if kept_points > max_kept_points {
                        return Err(ApiError::too_large(format!(
                            "{}: the scans up to this one hold {kept_points} points, more than \
                             the {max_kept_points} a map that keeps its scans takes in one upload",
                            raw.field
                        ))
                        .with_field(&raw.field));
                    }
                }
                let fitted = fit(&source, &stated, &mut cloud).map_err(|e| {
                    ApiError::unprocessable(format!("{}: {e}", raw.field)).with_field(e.field())
                })?;
                let matrix = (kind.has_scan_context() && !restores_cloud)
                    .then(|| scan_context_matrix(&cloud, &raw.field, &mut timings, &metrics))
                    .transpose()?;
                let image = (projection.as_ref())
                    .map(|projection| {
                        let image =
                            timings.time(&metrics, Stage::Project, || projection.project(&cloud));
                        itdnet::seen(image, projection).map_err(|e| {
                            ApiError::unprocessable(format!("{}: {e}", raw.field))
                                .with_field(&raw.field)
                        })
                    })
                    .transpose()?;
                Ok(Prepared {
                    field: raw.field.clone(),
                    fitted,
                    matrix,
                    image,
                    cloud: keep_clouds.then(|| Arc::new(cloud)),
                })
            })
            .collect::<Result<Vec<_>, ApiError>>()?;
        Ok((prepared, timings, dropped))
    })
    .await
}

/// The descriptors of prepared scans: the graphs' work on their images (restored first
/// with `restore`), joined with their Scan Context matrices as `kind` wants.
async fn finish(
    state: &AppState,
    graphs: Option<Arc<dyn Graphs>>,
    target: &Target,
    restore: bool,
    mut prepared: Vec<Prepared>,
    mut timings: Timings,
) -> Result<(Vec<Vec<f32>>, Timings), ApiError> {
    let kind = target.kind;
    let (mut learned, mut restored) = (Vec::new(), Vec::new());
    if let Some(graphs) = &graphs {
        let work = match kind.is_learned() {
            true => Work::Describe { restore },
            false => Work::Restore,
        };
        let images: Vec<RangeImage> = prepared.iter_mut().filter_map(|p| p.image.take()).collect();
        let mut images = images.into_iter().peekable();
        while images.peek().is_some() {
            let chunk: Vec<RangeImage> = images
                .by_ref()
                .take(state.limits.max_batch.max(1))
                .collect();
            let output = graphs.run(chunk, target.spec.source, work).await?;
            if restore {
                timings.record(Stage::Ldr, output.ldr_ms);
            }
            if kind.is_learned() {
                timings.record(Stage::Lpr, output.lpr_ms);
            }
            learned.extend(output.descriptors);
            restored.extend(output.restored);
        }
    }
    if let (true, false, Some(graphs)) = (restore, kind.is_learned(), graphs) {
        let metrics = state.metrics.clone();
        let projection = target.projection(&*graphs);
        (prepared, timings) = blocking(move || {
            for (p, image) in prepared.iter_mut().zip(&restored) {
                let cloud = projection.unproject(image);
                p.matrix = Some(scan_context_matrix(
                    &cloud,
                    &p.field,
                    &mut timings,
                    &metrics,
                )?);
            }
            Ok((prepared, timings))
        })
        .await?;
    }

    let mut learned = learned.into_iter();
    let descriptors = prepared
        .into_iter()
        .map(|p| {
            let matrix = p.matrix.unwrap_or_default();
            match kind {
                Kind::ScanContext => Some(matrix),
                Kind::Itdnet => learned.next(),
                Kind::Fused => learned.next().map(|l| Fusion::join(&l, &matrix)),
            }
        })
        .collect::<Option<Vec<_>>>()
        .ok_or_else(|| ApiError::internal("the engine returned fewer descriptors than images"))?;
    Ok((descriptors, timings))
}

fn place_error(e: PlaceError) -> ApiError {
    match e {
        PlaceError::Map(e) => ApiError::from(e),
        other => ApiError::internal(other),
    }
}

/// A query's answer, and how the service reached it.
pub struct Queried {
    /// The library's answer.
    pub answer: Answer,
    /// Per stage (both passes of [`Restoration::WhenNoMatch`] added up).
    pub timings: Timings,
    /// Records dropped at decoding.
    pub dropped_points: usize,
    /// Whether the answer is that of the restored scan.
    pub restored: bool,
    /// How the scan was read: its sensor and intensity scale, and whether its
    /// intensities were rescaled to the map's.
    pub scan: Fitted,
}

/// The `k` nearest places to a scan in the target map, and whether the nearest is a
/// match: [`crate::place::query::answer`] on the scan described here, restored as
/// `restoration` says, ranked by the registry's ranking and decided by the map's own
/// threshold, else the ranking's.
pub async fn query(
    state: &AppState,
    core: &Core,
    target: &Target,
    restoration: Restoration,
    raw: RawScan,
    k: usize,
) -> Result<Queried, ApiError> {
    let kind = target.kind;
    let rank: Arc<dyn Rank + Send + Sync> = ranking(core, kind)?.into();
    let restore = restoration == Restoration::Always;
    let graphs = graphs_for(core, kind, restoration != Restoration::Never)?;
    let (prepared, timings, dropped_points) =
        prepare(state, graphs.clone(), target, restore, vec![raw], false).await?;
    let scan = prepared
        .first()
        .map(|p| p.fitted)
        .ok_or_else(|| ApiError::internal("the query scan was not prepared"))?;
    let retry = (restoration == Restoration::WhenNoMatch).then(|| prepared.clone());
    let search = |restore: bool, prepared: Vec<Prepared>, timings: Timings| {
        let (graphs, rank, map) = (graphs.clone(), rank.clone(), target.map.clone());
        async move {
            let (mut descriptors, timings) =
                finish(state, graphs, target, restore, prepared, timings).await?;
            let descriptor = descriptors
                .pop()
                .ok_or_else(|| ApiError::internal("the query scan was not described"))?;
            let metrics = state.metrics.clone();
            let (answer, timings) = core
                .maps
                .with(move |maps| {
                    let mut timings = timings;
                    let answer = timings.time(&metrics, Stage::Search, || {
                        crate::place::query::answer(maps, &map, &*rank, &descriptor, k, None)
                    });
                    (answer, timings)
                })
                .await?;
            Ok::<_, ApiError>((answer.map_err(place_error)?, timings))
        }
    };
    let (answer, timings) = search(restore, prepared, timings).await?;
    let (answer, timings, restored) = match retry {
        Some(prepared) if !answer.is_match => {
            let (restored, timings) = search(true, prepared, timings).await?;
            match answers_restored(false, answer.nearest(), restored.nearest()) {
                true => (restored, timings, true),
                false => (answer, timings, false),
            }
        }
        _ => (answer, timings, restore),
    };
    Ok(Queried {
        answer,
        timings,
        dropped_points,
        restored,
        scan,
    })
}

/// Describes uploaded scans with the map's descriptor (no restoration: map scans are the
/// clean reference) and adds them with their places; durable when this returns. With
/// the records dropped at decoding.
pub async fn add(
    state: &AppState,
    core: &Core,
    target: &Target,
    places: Vec<Place>,
    raws: Vec<RawScan>,
) -> Result<(AddReport, usize), ApiError> {
    let rank = ranking(core, target.kind)?;
    let Described {
        descriptors,
        dropped_points,
        clouds,
    } = describe(state, core, target, raws, target.spec.keeps_scans).await?;
    let mut clouds = clouds.into_iter();
    let scans = places
        .into_iter()
        .zip(descriptors)
        .map(|(place, descriptor)| crate::place::map_scan(place, descriptor, &*rank, clouds.next()))
        .collect();
    let added = core.maps.add(&target.map, scans).await;
    match &added {
        Ok(_) => state.set_storage_full(false),
        Err(e) if e.code() == "insufficient_storage" => state.set_storage_full(true),
        Err(_) => {}
    }
    Ok((added?, dropped_points))
}
