//! The endpoints of `api/openapi.yaml`: each handler takes its caller, map and query
//! string from the extractors ([`super::extract`]), reads its body into typed values,
//! hands the work to the pipeline and the maps, and answers JSON.

use axum::Json;
use axum::extract::{RawQuery, Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};

use super::error::ApiError;
use super::extract::{self, Authorized, FrameId, MapId, Params, Read, Write};
use super::metrics::{Gauges, ServedGraphs};
use super::pipeline::{self, Queried, RawScan, Target};
use super::recent::{self, RecentQuery};
use super::request::{self, BodyKind};
use super::state::{AppState, Core};
use crate::descriptor::Kind;
use crate::lidar::Sensor;
use crate::lidar::points::Format;
use crate::lidar::source::{Fitted, ScanSource, Stated};
use crate::map::{Calibration, IndexSpec, MapError, MapSpec, Maps, Place};
use crate::place::calibrate::Calibrating;
use crate::place::query::{Answer, Restore};

/// The contract, served at `/openapi.yaml`.
pub const OPENAPI: &str = include_str!("../../api/openapi.yaml");

/// Places a query may ask for.
const MAX_K: usize = 100;

/// `GET /healthz`: the process answers.
pub async fn healthz() -> Json<serde_json::Value> {
    Json(serde_json::json!({"status": "ok"}))
}

/// `GET /readyz`: maps and graphs are loaded (503 while loading or shutting down); a
/// full disk makes it "degraded". Maps described by other graphs than the served ones
/// (refused for search) are listed under `maps_of_other_graphs`.
pub async fn readyz(State(state): State<AppState>) -> Result<Json<serde_json::Value>, ApiError> {
    if state.is_draining() {
        return Err(ApiError::unavailable(
            "the server is shutting down: it finishes the requests in flight",
        ));
    }
    let core = state.core()?;
    let models = core
        .engine
        .as_ref()
        .map_or("none".to_owned(), |e| e.manifest().preset.clone());
    let specs = {
        let state = state.clone();
        pipeline::blocking(move || Ok(state.core()?.maps.specs())).await?
    };
    let of_other_graphs: Vec<serde_json::Value> = specs
        .iter()
        .filter(|(id, spec)| {
            let served = Kind::from_name(&spec.descriptor)
                .ok()
                .and_then(|kind| kind.graphs_sha256(core.manifest()));
            spec.check_graphs(id, served).is_err()
        })
        .map(|(id, spec)| serde_json::json!({"id": id, "graphs": spec.graphs}))
        .collect();
    // Queries still work on a full disk: degraded, not unready.
    let mut answer = serde_json::json!({
        "status": "ready", "maps": specs.len(), "models": models,
        "open_reads": core.keys.open_reads(),
    });
    if !of_other_graphs.is_empty() {
        answer["maps_of_other_graphs"] = of_other_graphs.into();
    }
    if let Some(engine) = &core.engine {
        answer["graphs"] = serde_json::json!(ServedGraphs::of(engine.manifest()));
    }
    if state.storage_full() {
        answer["status"] = "degraded".into();
        answer["storage"] = "full: uploads are refused with 507 until one succeeds".into();
    }
    Ok(Json(answer))
}

/// `GET /metrics`: Prometheus text.
pub async fn metrics(State(state): State<AppState>) -> Result<Response, ApiError> {
    let text = {
        let state = state.clone();
        pipeline::blocking(move || {
            let core = state.core().ok();
            let engine = core.and_then(|c| c.engine.as_ref());
            Ok(state.metrics.render(&Gauges {
                queue_depth: engine.map_or(0, |e| e.depth()),
                waiting: state.gate.waiting(),
                map_sizes: core.map_or_else(Vec::new, |c| c.maps.sizes()),
                graphs: engine.map(|e| ServedGraphs::of(e.manifest())),
                data: core.map(|c| c.maps.dir().to_owned()),
            }))
        })
        .await?
    };
    Ok((
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"),
        )],
        text,
    )
        .into_response())
}

/// `GET /openapi.yaml`.
pub async fn openapi() -> Response {
    (
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/yaml"),
        )],
        OPENAPI,
    )
        .into_response()
}

/// Any path the API does not have.
pub async fn not_found() -> ApiError {
    ApiError::not_found("no such endpoint (the API is described at /openapi.yaml)")
}

/// A path the API has, with a method it does not take.
pub async fn method_not_allowed() -> ApiError {
    ApiError::method_not_allowed()
}

/// A map as the API shows it.
#[derive(Serialize)]
pub struct MapInfo {
    id: String,
    descriptor: String,
    dim: usize,
    index: String,
    /// The faiss index searched now, with its search parameters: `auto`'s choice.
    index_in_use: String,
    scans: usize,
    /// The sha256 of the graph that described the map's scans (null: none, or a map
    /// made before maps recorded it).
    graphs: Option<String>,
    /// Whether the map keeps its scans' points (`itdnet map redescribe` needs them).
    keep_scans: bool,
    /// The sensor of its scans, and the full scale of their intensities.
    #[serde(flatten)]
    source: ScanSource,
    /// Its own match threshold, calibrated on its revisits (`itdnet map calibrate`); null:
    /// its queries are decided by the descriptor's.
    calibration: Option<Calibration>,
}

fn info(maps: &Maps, id: &str) -> Result<MapInfo, MapError> {
    let spec = maps.spec(id)?;
    // An unavailable map is described too, saying why, so that listing the maps never
    // fails for one of them.
    let (in_use, scans) = match maps.index_in_use(id) {
        Ok(in_use) => (in_use.to_string(), maps.len(id)?),
        Err(MapError::Unavailable { reason, .. }) => {
            (format!("unavailable: {reason}"), maps.stored(id)?)
        }
        Err(e) => return Err(e),
    };
    Ok(MapInfo {
        id: id.to_owned(),
        descriptor: spec.descriptor.clone(),
        dim: spec.dim,
        index: spec.index.factory().to_owned(),
        index_in_use: in_use,
        scans,
        graphs: spec.graphs.clone(),
        keep_scans: spec.keeps_scans,
        source: spec.source,
        calibration: spec.calibration,
    })
}

/// A map's spec, or 404.
async fn spec(core: &Core, id: &str) -> Result<MapSpec, ApiError> {
    let id = id.to_owned();
    core.maps
        .with(move |maps| maps.spec(&id).cloned())
        .await?
        .map_err(ApiError::from)
}

/// Map `id` as the target of scans of which the request says `stated`, if the server
/// serves its descriptor with the graphs that described the map (409 when other graphs
/// did).
async fn target(core: &Core, id: &str, stated: Stated) -> Result<Target, ApiError> {
    let target = Target::new(id, spec(core, id).await?, stated).map_err(ApiError::unprocessable)?;
    let served = target.kind.graphs_sha256(core.manifest());
    target.spec.check_graphs(id, served)?;
    Ok(target)
}

/// What a request's `sensor` and `intensity_scale` say of its scans.
fn stated(sensor: Option<&str>, intensity_scale: Option<f64>) -> Result<Stated, ApiError> {
    let sensor = sensor
        .map(|name| {
            name.parse::<Sensor>()
                .map_err(|e| ApiError::unprocessable(e.to_string()).with_field("sensor"))
        })
        .transpose()?;
    Ok(Stated {
        sensor,
        intensity_scale,
    })
}

/// `GET /v1/maps`.
pub async fn list_maps(auth: Authorized<Read>) -> Result<Json<serde_json::Value>, ApiError> {
    let maps = auth
        .core
        .maps
        .with(|maps| {
            let names: Vec<String> = maps.names().iter().map(|s| (*s).to_owned()).collect();
            names
                .iter()
                .map(|n| info(maps, n))
                .collect::<Result<Vec<_>, _>>()
        })
        .await??;
    Ok(Json(serde_json::json!({ "maps": maps })))
}

/// `GET /v1/maps/{id}`.
pub async fn get_map(auth: Authorized<Read>, MapId(id): MapId) -> Result<Json<MapInfo>, ApiError> {
    Ok(Json(
        auth.core.maps.with(move |maps| info(maps, &id)).await??,
    ))
}

/// `DELETE /v1/maps/{id}`.
pub async fn delete_map(
    State(state): State<AppState>,
    auth: Authorized<Write>,
    MapId(id): MapId,
) -> Result<StatusCode, ApiError> {
    let deleted = id.clone();
    auth.core
        .maps
        .with(move |maps| maps.delete_map(&id))
        .await??;
    state.metrics.forget_map(&deleted);
    state.recent.forget_map(&deleted);
    Ok(StatusCode::NO_CONTENT)
}

/// Places in one page of a scan listing, by default and at most.
const PAGE: usize = 1000;
const MAX_PAGE: usize = 10_000;

/// A scan listing's query string.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PageParams {
    after: Option<i64>,
    limit: Option<usize>,
}

/// A page of a map's places.
#[derive(Serialize)]
pub struct ScanPage {
    /// The places, in the order they were added.
    scans: Vec<Place>,
    /// The `after` of the next page; absent on the last.
    #[serde(skip_serializing_if = "Option::is_none")]
    next: Option<i64>,
    /// The `after` past this page's last place, on every page that has one: kept by a
    /// client, it lists only the scans added since.
    #[serde(skip_serializing_if = "Option::is_none")]
    last: Option<i64>,
}

/// `GET /v1/maps/{id}/scans`: the map's places (frame id, sequence, frame, timestamp,
/// pose), a page at a time.
pub async fn list_scans(
    auth: Authorized<Read>,
    MapId(id): MapId,
    Params(params): Params<PageParams>,
) -> Result<Json<ScanPage>, ApiError> {
    let limit = params.limit.unwrap_or(PAGE);
    if !(1..=MAX_PAGE).contains(&limit) {
        return Err(
            ApiError::unprocessable(format!("limit = {limit} is not in 1..={MAX_PAGE}"))
                .with_field("limit"),
        );
    }
    let after = params.after.unwrap_or(0);
    let page = auth
        .core
        .maps
        .with(move |maps| maps.places(&id, after, limit))
        .await??;
    let last = page.last().map(|(row, _)| *row);
    let next = last.filter(|_| page.len() == limit);
    Ok(Json(ScanPage {
        scans: page.into_iter().map(|(_, place)| place).collect(),
        next,
        last,
    }))
}

fn no_such_scan(map: &str, frame_id: &str) -> ApiError {
    ApiError::not_found(format!("map '{map}' has no scan '{frame_id}'")).with_field("frame_id")
}

/// `GET /v1/maps/{id}/scans/{frame_id}`: one scan's place.
pub async fn get_scan(
    auth: Authorized<Read>,
    MapId(id): MapId,
    FrameId(frame_id): FrameId,
) -> Result<Json<Place>, ApiError> {
    let (map, frame) = (id.clone(), frame_id.clone());
    match auth
        .core
        .maps
        .with(move |maps| maps.place(&map, &frame))
        .await??
    {
        Some(place) => Ok(Json(place)),
        None => Err(no_such_scan(&id, &frame_id)),
    }
}

/// `DELETE /v1/maps/{id}/scans/{frame_id}`: removes one scan from the map.
pub async fn delete_scan(
    auth: Authorized<Write>,
    MapId(id): MapId,
    FrameId(frame_id): FrameId,
) -> Result<StatusCode, ApiError> {
    let (map, frame) = (id.clone(), frame_id.clone());
    match auth
        .core
        .maps
        .with(move |maps| maps.remove(&map, &[&frame]))
        .await??
    {
        0 => Err(no_such_scan(&id, &frame_id)),
        _ => Ok(StatusCode::NO_CONTENT),
    }
}

/// `GET /v1/queries/recent`'s query string.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecentParams {
    map: Option<String>,
    limit: Option<usize>,
}

/// `GET /v1/queries/recent`: the last answers (of one map, with `map`), newest first.
pub async fn recent_queries(
    State(state): State<AppState>,
    _auth: Authorized<Read>,
    Params(params): Params<RecentParams>,
) -> Result<Json<Vec<RecentQuery>>, ApiError> {
    let limit = params.limit.unwrap_or(50);
    if !(1..=recent::KEPT).contains(&limit) {
        return Err(ApiError::unprocessable(format!(
            "limit = {limit} is not in 1..={}",
            recent::KEPT
        ))
        .with_field("limit"));
    }
    Ok(Json(state.recent.last(params.map.as_deref(), limit)))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct NewMap {
    id: String,
    #[serde(default = "itdnet")]
    descriptor: Kind,
    #[serde(default, deserialize_with = "request::given")]
    index: Option<String>,
    #[serde(default)]
    keep_scans: bool,
    #[serde(default, deserialize_with = "request::given")]
    sensor: Option<String>,
    #[serde(default, deserialize_with = "request::given")]
    intensity_scale: Option<f64>,
}

fn itdnet() -> Kind {
    Kind::Itdnet
}

/// The faiss index a client may ask for: exact search, HNSW or IVF over exact lists,
/// with sizes bounded. Arbitrary factory strings are refused: some make faiss allocate
/// without bound or abort, which a client must not be able to cause.
fn index_spec(requested: Option<&str>) -> Result<IndexSpec, ApiError> {
    let refuse = |why: &str| {
        ApiError::unprocessable(format!(
            "index '{}': {why} (accepted: auto, Flat, HNSW<M> with M 4..=128, IVF<n>,Flat with n 1..=65536)",
            requested.unwrap_or("")
        ))
        .with_field("index")
    };
    let number = |s: &str, range: std::ops::RangeInclusive<u32>| {
        s.parse::<u32>().ok().filter(|n| range.contains(n))
    };
    let (factory, search) = match requested.map(str::trim) {
        None | Some("auto") => return Ok(IndexSpec::auto()),
        Some("Flat") | Some("IDMap2,Flat") => ("Flat".to_owned(), String::new()),
        Some(s) if s.starts_with("HNSW") => match number(&s[4..], 4..=128) {
            Some(m) => (format!("HNSW{m}"), "efSearch=64".to_owned()),
            None => return Err(refuse("M out of range")),
        },
        Some(s) if s.starts_with("IVF") && s.ends_with(",Flat") => {
            match number(&s[3..s.len() - 5], 1..=65536) {
                Some(n) => (format!("IVF{n},Flat"), format!("nprobe={}", n.min(16))),
                None => return Err(refuse("the list count is out of range")),
            }
        }
        Some(_) => return Err(refuse("not an accepted index")),
    };
    IndexSpec::new(&factory, &search).map_err(|e| refuse(&e))
}

/// `POST /v1/maps`.
pub async fn create_map(
    auth: Authorized<Write>,
    headers: HeaderMap,
    request: Request,
) -> Result<(StatusCode, [(header::HeaderName, String); 1], Json<MapInfo>), ApiError> {
    let core = auth.core;
    request::body_kind(&headers, &[BodyKind::Json])?;
    let new: NewMap = request::json(&request::bytes(request).await?)?;
    if !crate::map::valid_name(&new.id) {
        return Err(ApiError::unprocessable(crate::map::NAME_RULE).with_field("id"));
    }
    let dim = new
        .descriptor
        .key_dim(core.manifest())
        .map_err(|_| pipeline::no_graphs())?;
    // A map the served graphs cannot rank (a fused one without its calibrated threshold)
    // is refused now, as a conflict with those graphs, not at every upload and query after.
    new.descriptor
        .ranking(core.manifest())
        .map_err(|e| ApiError::conflict(e.to_string()).with_field("descriptor"))?;
    let spec = MapSpec {
        descriptor: new.descriptor.name().to_owned(),
        dim,
        index: index_spec(new.index.as_deref())?,
        graphs: new
            .descriptor
            .graphs_sha256(core.manifest())
            .map(str::to_owned),
        keeps_scans: new.keep_scans,
        source: ScanSource::stated(
            &stated(new.sensor.as_deref(), new.intensity_scale)?,
            &ScanSource::default(),
        )
        .map_err(|e| ApiError::unprocessable(e.to_string()).with_field(e.field()))?,
        calibration: None,
    };
    let id = new.id;
    let location = format!("/v1/maps/{id}");
    let created = core
        .maps
        .with(move |maps| {
            if maps.names().contains(&id.as_str()) {
                return Err(
                    ApiError::conflict(format!("a map '{id}' exists already")).with_field("id")
                );
            }
            maps.ensure_map(&id, &spec)?;
            Ok(info(maps, &id)?)
        })
        .await??;
    Ok((
        StatusCode::CREATED,
        [(header::LOCATION, location)],
        Json(created),
    ))
}

/// What a calibration asks; each field left out takes [`Calibrating`]'s default.
#[derive(Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationAsk {
    #[serde(default, deserialize_with = "request::given")]
    precision: Option<f64>,
    #[serde(default, deserialize_with = "request::given")]
    radius_m: Option<f64>,
    #[serde(default, deserialize_with = "request::given_whole_u32")]
    exclude_recent: Option<u32>,
}

/// `POST /v1/maps/{id}/calibration`: the map's own match threshold, calibrated on its
/// revisits at the precision asked and recorded in the map (`itdnet map calibrate`'s work,
/// while the service runs); an empty body asks the defaults.
pub async fn calibrate_map(
    auth: Authorized<Write>,
    MapId(id): MapId,
    headers: HeaderMap,
    request: Request,
) -> Result<Json<Calibration>, ApiError> {
    let core = auth.core;
    let body = request::bytes(request).await?;
    let ask: CalibrationAsk = match body.is_empty() {
        true => CalibrationAsk::default(),
        false => {
            request::body_kind(&headers, &[BodyKind::Json])?;
            request::json(&body)?
        }
    };
    let defaults = Calibrating::default();
    let asked = Calibrating {
        precision: ask.precision.unwrap_or(defaults.precision),
        radius_m: ask.radius_m.unwrap_or(defaults.radius_m),
        exclude_recent: ask.exclude_recent.unwrap_or(defaults.exclude_recent),
    };
    if let Some((field, why)) = asked.problem() {
        return Err(ApiError::unprocessable(why).with_field(field));
    }
    let target = target(&core, &id, Stated::default()).await?;
    let rank = pipeline::ranking(&core, target.kind)?;
    Ok(Json(core.maps.calibrate(&id, rank.into(), asked).await?))
}

/// `DELETE /v1/maps/{id}/calibration`: the map's queries are decided by the descriptor's
/// threshold again (a calibration of it that runs is stopped).
pub async fn clear_calibration(
    auth: Authorized<Write>,
    MapId(id): MapId,
) -> Result<StatusCode, ApiError> {
    auth.core.maps.clear_calibration(&id).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// The query string of a query.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QueryParams {
    /// Places to answer (5 unless given).
    k: Option<usize>,
    /// Whether the LDR restores the scan.
    #[serde(default)]
    restore: Restore,
    /// The descriptor the client expects the map to hold.
    descriptor: Option<Kind>,
    /// The scan's sensor, when not the map's.
    sensor: Option<String>,
    /// The full scale of the scan's intensities, when not the map's.
    intensity_scale: Option<f64>,
}

/// The answer to a query: the library's answer, and how the service reached it.
#[derive(Serialize)]
pub struct QueryAnswer {
    #[serde(flatten)]
    answer: Answer,
    restored: bool,
    /// How the scan was read: its sensor and intensity scale, and whether its
    /// intensities were rescaled to the map's.
    scan: Fitted,
    timings_ms: std::collections::BTreeMap<&'static str, f64>,
    /// Points of the scan left out for a NaN or infinite value (missing returns of an
    /// organized cloud); absent when none was.
    #[serde(skip_serializing_if = "is_zero")]
    dropped_points: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// `POST /v1/maps/{id}/query`.
///
/// `restore=auto` on a map of a learned descriptor describes the scan as it came and,
/// when its nearest place is no match, restores it with the LDR and searches again
/// ([`Restoration::WhenNoMatch`](crate::place::query::Restoration::WhenNoMatch)), the
/// nearer answer kept; `restored` says which came back. A Scan Context map is queried without
/// restoration unless `restore=always` asks for it (the scan is then projected, restored
/// and unprojected before Scan Context sees it).
pub async fn query(
    State(state): State<AppState>,
    auth: Authorized<Read>,
    MapId(id): MapId,
    Params(params): Params<QueryParams>,
    headers: HeaderMap,
    request: Request,
) -> Result<Json<QueryAnswer>, ApiError> {
    let core = auth.core;
    let k = params.k.unwrap_or(5);
    if !(1..=MAX_K).contains(&k) {
        return Err(ApiError::unprocessable(format!("k = {k} is not in 1..=100")).with_field("k"));
    }
    // The body is read before the map's checks answer: an answer sent while the client
    // still writes its scan reaches it as a broken pipe, not as the error.
    let format = scan_format(request::body_kind(&headers, &SCAN_KINDS)?);
    let raw = RawScan {
        bytes: request::bytes(request).await?,
        format,
        field: "body".into(),
    };
    let target = target(
        &core,
        &id,
        stated(params.sensor.as_deref(), params.intensity_scale)?,
    )
    .await?;
    let kind = target.kind;
    if let Some(asked) = params.descriptor.filter(|a| *a != kind) {
        return Err(ApiError::unprocessable(format!(
            "map '{id}' holds {} descriptors; it cannot be searched with {}",
            kind.name(),
            asked.name()
        ))
        .with_field("descriptor"));
    }
    let has_ldr = core.manifest().is_some_and(|m| m.graphs.ldr.is_some());
    let restoration = params.restore.restoration(kind, has_ldr).ok_or_else(|| {
        ApiError::unprocessable(
            "restore=always: the service has no LDR to restore with (no graphs, or a direct-mode export)",
        )
        .with_field("restore")
    })?;
    let Queried {
        answer,
        timings,
        dropped_points,
        restored,
        scan,
    } = pipeline::query(&state, &core, &target, restoration, raw, k).await?;
    let nearest = answer.places.first().map(|p| p.distance);
    state.metrics.answer(&answer.map, answer.is_match, nearest);
    state.recent.push(&answer, timings.0.values().sum());
    Ok(Json(QueryAnswer {
        answer,
        restored,
        scan,
        timings_ms: timings.0,
        dropped_points,
    }))
}

/// The scan bodies a query or an upload takes.
const SCAN_KINDS: [BodyKind; 6] = [
    BodyKind::Scan(Format::KittiBin),
    BodyKind::Scan(Format::Pcd),
    BodyKind::Scan(Format::Ply),
    BodyKind::Scan(Format::Npy),
    BodyKind::Scan(Format::PointCloud2),
    BodyKind::Scan(Format::BoreasBin),
];

/// The scan format of a body kind (a multipart batch names its parts' own).
fn scan_format(kind: BodyKind) -> Format {
    match kind {
        BodyKind::Scan(format) => format,
        _ => Format::KittiBin,
    }
}

/// One scan's metadata in a batch upload's manifest.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ScanMeta {
    frame_id: String,
    pose: Vec<f64>,
    #[serde(default)]
    timestamp: f64,
    #[serde(default)]
    sequence: String,
    #[serde(default, deserialize_with = "request::whole_u32")]
    frame: u32,
    #[serde(default)]
    format: ScanFormat,
}

#[derive(Clone, Copy, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
enum ScanFormat {
    #[default]
    Kitti,
    Pcd,
    Ply,
    Npy,
    Pointcloud2,
    Boreas,
}

/// A place from a client's metadata; `field` prefixes the names in errors.
fn place(meta: ScanMeta, field: &str) -> Result<Place, ApiError> {
    let bad =
        |name: &str, why: String| ApiError::unprocessable(why).with_field(format!("{field}{name}"));
    if meta.frame_id.is_empty() || meta.frame_id.chars().count() > 200 {
        return Err(bad("frame_id", "a frame id is 1 to 200 characters".into()));
    }
    if meta.sequence.chars().count() > 200 {
        return Err(bad(
            "sequence",
            "a sequence is at most 200 characters".into(),
        ));
    }
    if !meta.timestamp.is_finite() {
        return Err(bad(
            "timestamp",
            "the timestamp is not a finite number".into(),
        ));
    }
    let pose = &meta.pose;
    if !(pose.len() == 12 || pose.len() == 16) || pose.iter().any(|v| !v.is_finite()) {
        return Err(bad(
            "pose",
            format!(
                "a pose is 12 or 16 finite numbers (row-major 3x4 or 4x4), not {} values",
                pose.len()
            ),
        ));
    }
    if pose.len() == 16 && pose[12..] != [0.0, 0.0, 0.0, 1.0] {
        return Err(bad("pose", "a 4x4 pose's last row is 0 0 0 1".into()));
    }
    let pose: [f64; 16] = std::array::from_fn(|i| match i {
        0..12 => pose[i],
        15 => 1.0,
        _ => 0.0,
    });
    Ok(Place {
        frame_id: meta.frame_id,
        sequence: meta.sequence,
        frame: meta.frame,
        timestamp: meta.timestamp,
        pose,
    })
}

/// A single scan's query string: its metadata.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ScanParams {
    frame_id: Option<String>,
    pose: Option<String>,
    timestamp: Option<f64>,
    sequence: Option<String>,
    frame: Option<u32>,
    sensor: Option<String>,
    intensity_scale: Option<f64>,
}

/// A batch's query string: its scans' metadata is in its manifest part; what the scans
/// are, for all of them, here.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BatchParams {
    sensor: Option<String>,
    intensity_scale: Option<f64>,
}

/// A single scan's metadata.
fn single_meta(params: ScanParams) -> Result<ScanMeta, ApiError> {
    let frame_id = params.frame_id.ok_or_else(|| {
        ApiError::unprocessable("an upload of one scan needs frame_id").with_field("frame_id")
    })?;
    let pose = params
        .pose
        .ok_or_else(|| {
            ApiError::unprocessable("an upload of one scan needs pose (12 or 16 numbers)")
                .with_field("pose")
        })?
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<Vec<_>, _>>()
        .map_err(|_| {
            ApiError::unprocessable("pose is 12 or 16 comma-separated numbers").with_field("pose")
        })?;
    Ok(ScanMeta {
        frame_id,
        pose,
        timestamp: params.timestamp.unwrap_or(0.0),
        sequence: params.sequence.unwrap_or_default(),
        frame: params.frame.unwrap_or(0),
        format: ScanFormat::Kitti,
    })
}

/// What an upload did.
#[derive(Serialize)]
pub struct AddReport {
    added: usize,
    unchanged: usize,
    /// Points left out for a NaN or infinite value, over the scans sent; absent when none.
    #[serde(skip_serializing_if = "is_zero")]
    dropped_points: usize,
}

/// `POST /v1/maps/{id}/scans`: one scan, its metadata in the query string.
pub async fn upload(
    State(state): State<AppState>,
    auth: Authorized<Write>,
    MapId(id): MapId,
    RawQuery(raw): RawQuery,
    headers: HeaderMap,
    request: Request,
) -> Result<Json<AddReport>, ApiError> {
    let kind =
        request::body_kind(&headers, &SCAN_KINDS).map_err(|refused| {
            match request::body_kind(&headers, &[BodyKind::Multipart]) {
            Ok(_) => ApiError::unsupported_media_type(format!(
                "a multipart batch goes to POST /v1/maps/{id}/batches; this endpoint takes one scan"
            ))
            .with_field("content-type"),
            Err(_) => refused,
        }
        })?;
    let params: ScanParams = extract::parse(raw.as_deref())?;
    let stated = stated(params.sensor.as_deref(), params.intensity_scale)?;
    let place = place(single_meta(params)?, "")?;
    let raw = RawScan {
        bytes: request::bytes(request).await?,
        format: scan_format(kind),
        field: "body".into(),
    };
    add(&state, &auth.core, &id, stated, vec![place], vec![raw]).await
}

/// `POST /v1/maps/{id}/batches`: many scans in one multipart body, stored all or none.
pub async fn upload_batch(
    State(state): State<AppState>,
    auth: Authorized<Write>,
    MapId(id): MapId,
    RawQuery(raw): RawQuery,
    headers: HeaderMap,
    request: Request,
) -> Result<Json<AddReport>, ApiError> {
    request::body_kind(&headers, &[BodyKind::Multipart])?;
    let BatchParams {
        sensor,
        intensity_scale,
    } = extract::parse(raw.as_deref())?;
    let stated = stated(sensor.as_deref(), intensity_scale)?;
    let (places, raws) = batch(request, state.limits.max_batch_scans).await?;
    add(&state, &auth.core, &id, stated, places, raws).await
}

/// Adds scans of which the request says `stated` to map `id`.
async fn add(
    state: &AppState,
    core: &Core,
    id: &str,
    stated: Stated,
    places: Vec<Place>,
    raws: Vec<RawScan>,
) -> Result<Json<AddReport>, ApiError> {
    let target = target(core, id, stated).await?;
    let (report, dropped_points) = pipeline::add(state, core, &target, places, raws).await?;
    Ok(Json(AddReport {
        added: report.added,
        unchanged: report.present,
        dropped_points,
    }))
}

/// A multipart batch: the `manifest` part, then one part per scan it lists.
async fn batch(request: Request, max_scans: usize) -> Result<(Vec<Place>, Vec<RawScan>), ApiError> {
    let mut parts = request::multipart(request, max_scans + 1)
        .await?
        .into_iter();
    let manifest = parts
        .next()
        .filter(|p| p.name == "manifest")
        .ok_or_else(|| {
            ApiError::bad_request("the first part of a batch upload is 'manifest'")
                .with_field("manifest")
        })?;
    let metas: Vec<ScanMeta> =
        request::json(&manifest.bytes).map_err(|e| e.in_field("manifest"))?;
    let scans: Vec<_> = parts.collect();
    if metas.len() != scans.len() {
        return Err(ApiError::bad_request(format!(
            "the manifest lists {} scans, the upload holds {} scan parts",
            metas.len(),
            scans.len()
        ))
        .with_field("manifest"));
    }
    if metas.is_empty() {
        return Err(ApiError::unprocessable("the manifest lists no scan").with_field("manifest"));
    }
    let mut places = Vec::with_capacity(metas.len());
    let mut raws = Vec::with_capacity(metas.len());
    for (i, (meta, part)) in metas.into_iter().zip(scans).enumerate() {
        let format = match meta.format {
            ScanFormat::Kitti => Format::KittiBin,
            ScanFormat::Pcd => Format::Pcd,
            ScanFormat::Ply => Format::Ply,
            ScanFormat::Npy => Format::Npy,
            ScanFormat::Pointcloud2 => Format::PointCloud2,
            ScanFormat::Boreas => Format::BoreasBin,
        };
        places.push(place(meta, &format!("manifest[{i}]."))?);
        raws.push(RawScan {
            bytes: part.bytes,
            format,
            field: format!("scans[{i}]"),
        });
    }
    Ok((places, raws))
}
