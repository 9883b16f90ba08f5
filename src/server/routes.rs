//! The endpoints of `api/openapi.yaml`: each handler checks the caller, reads its input
//! into typed values, hands the work to the pipeline and the maps, and answers JSON.

use axum::Json;
use axum::extract::rejection::PathRejection;
use axum::extract::{Path, RawQuery, Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};

use super::error::ApiError;
use super::infer::Work;
use super::keys::Scope;
use super::metrics::{Gauges, Stage};
use super::pipeline::{self, Descriptor, Keyed, RawScan, Timings};
use super::request::{self, BodyKind, Params};
use super::state::{AppState, Core};
use crate::descriptor::fused::{self, Fusion};
use crate::descriptor::scancontext::ScanContext;
use crate::descriptor::{Describe, Rank};
use crate::lidar::points::Format;
use crate::map::{IndexSpec, MapError, MapSpec, Maps, Place};
use crate::place::PlaceError;
use crate::place::query::Found;

/// The contract, served at `/openapi.yaml`.
pub const OPENAPI: &str = include_str!("../../api/openapi.yaml");

/// Places a query may ask for.
const MAX_K: usize = 100;

/// `GET /healthz`: the process answers.
pub async fn healthz() -> Json<serde_json::Value> {
    Json(serde_json::json!({"status": "ok"}))
}

/// `GET /readyz`: maps and graphs are loaded.
pub async fn readyz(State(state): State<AppState>) -> Result<Json<serde_json::Value>, ApiError> {
    let core = state.core()?;
    let models = core
        .engine
        .as_ref()
        .map_or("none".to_owned(), |e| e.manifest().preset.clone());
    let maps = {
        let state = state.clone();
        pipeline::blocking(move || Ok(state.core()?.maps.sizes().len())).await?
    };
    Ok(Json(
        serde_json::json!({"status": "ready", "maps": maps, "models": models}),
    ))
}

/// `GET /metrics`: Prometheus text.
pub async fn metrics(State(state): State<AppState>) -> Result<Response, ApiError> {
    let text = {
        let state = state.clone();
        pipeline::blocking(move || {
            let (queue_depth, map_sizes) = match state.core() {
                Ok(core) => (
                    core.engine.as_ref().map_or(0, |e| e.depth()),
                    core.maps.sizes(),
                ),
                Err(_) => (0, Vec::new()),
            };
            Ok(state.metrics.render(&Gauges {
                queue_depth,
                waiting: state.gate.waiting(),
                map_sizes,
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
    scans: usize,
}

fn info(maps: &Maps, id: &str) -> Result<MapInfo, MapError> {
    let spec = maps.spec(id)?;
    Ok(MapInfo {
        id: id.to_owned(),
        descriptor: spec.descriptor.clone(),
        dim: spec.dim,
        index: spec.index.factory().to_owned(),
        scans: maps.len(id)?,
    })
}

/// Whether `id` is a map id of the API (`^[A-Za-z0-9_-]{1,64}$`).
fn valid_id(id: &str) -> bool {
    (1..=64).contains(&id.len())
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
}

/// The map id of the path; one that cannot name a map is a 404 like any absent map.
fn map_id(path: Result<Path<String>, PathRejection>) -> Result<String, ApiError> {
    match path {
        Ok(Path(id)) if valid_id(&id) => Ok(id),
        _ => Err(ApiError::not_found("no such map").with_field("id")),
    }
}

/// A map's spec, or 404.
async fn spec(core: &Core, id: &str) -> Result<MapSpec, ApiError> {
    let id = id.to_owned();
    core.maps
        .with(move |maps| maps.spec(&id).cloned())
        .await?
        .map_err(ApiError::from)
}

/// `GET /v1/maps`.
pub async fn list_maps(
    State(state): State<AppState>,
    headers: HeaderMap,
) -> Result<Json<serde_json::Value>, ApiError> {
    let core = state.core()?;
    core.keys.authorize(&headers, Scope::Read)?;
    let maps = core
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
pub async fn get_map(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
    headers: HeaderMap,
) -> Result<Json<MapInfo>, ApiError> {
    let core = state.core()?;
    core.keys.authorize(&headers, Scope::Read)?;
    let id = map_id(path)?;
    Ok(Json(core.maps.with(move |maps| info(maps, &id)).await??))
}

/// `DELETE /v1/maps/{id}`.
pub async fn delete_map(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
    headers: HeaderMap,
) -> Result<StatusCode, ApiError> {
    let core = state.core()?;
    core.keys.authorize(&headers, Scope::Write)?;
    let id = map_id(path)?;
    core.maps.with(move |maps| maps.delete_map(&id)).await??;
    Ok(StatusCode::NO_CONTENT)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct NewMap {
    id: String,
    #[serde(default = "itdnet")]
    descriptor: Descriptor,
    #[serde(default)]
    index: Option<String>,
}

fn itdnet() -> Descriptor {
    Descriptor::Itdnet
}

/// The faiss index a client may ask for: exact search, HNSW or IVF over exact lists,
/// with sizes bounded. Arbitrary factory strings are refused: some make faiss allocate
/// without bound or abort, which a client must not be able to cause.
fn index_spec(requested: Option<&str>) -> Result<IndexSpec, ApiError> {
    let refuse = |why: &str| {
        ApiError::unprocessable(format!(
            "index '{}': {why} (accepted: Flat, HNSW<M> with M 4..=128, IVF<n>,Flat with n 1..=65536)",
            requested.unwrap_or("")
        ))
        .with_field("index")
    };
    let number = |s: &str, range: std::ops::RangeInclusive<u32>| {
        s.parse::<u32>().ok().filter(|n| range.contains(n))
    };
    let (factory, search) = match requested.map(str::trim) {
        None | Some("Flat") | Some("IDMap2,Flat") => ("Flat".to_owned(), String::new()),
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
    State(state): State<AppState>,
    headers: HeaderMap,
    request: Request,
) -> Result<(StatusCode, Json<MapInfo>), ApiError> {
    let core = state.core()?;
    core.keys.authorize(&headers, Scope::Write)?;
    request::body_kind(&headers, &[BodyKind::Json])?;
    let new: NewMap = request::json(&request::bytes(request).await?)?;
    if !valid_id(&new.id) {
        return Err(
            ApiError::unprocessable("a map id is 1 to 64 letters, digits, '_' or '-'")
                .with_field("id"),
        );
    }
    let dim = match new.descriptor {
        Descriptor::Itdnet | Descriptor::ItdnetSc => {
            let engine = core.engine.as_ref().ok_or_else(pipeline::no_graphs)?;
            engine.manifest().descriptor_size
        }
        Descriptor::Scancontext => ScanContext::default().key_dim(),
    };
    let spec = MapSpec {
        descriptor: new.descriptor.name().to_owned(),
        dim,
        index: index_spec(new.index.as_deref())?,
    };
    let id = new.id;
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
    Ok((StatusCode::CREATED, Json(created)))
}

/// `restore` of a query.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Restore {
    Auto,
    Always,
    Never,
}

/// The answer to a query.
#[derive(Serialize)]
pub struct QueryAnswer {
    map: String,
    descriptor: String,
    places: Vec<Found>,
    #[serde(rename = "match")]
    is_match: bool,
    threshold: f32,
    /// The held-out precision the threshold was calibrated at, when it was.
    #[serde(skip_serializing_if = "Option::is_none")]
    threshold_precision: Option<f32>,
    restored: bool,
    timings_ms: std::collections::BTreeMap<&'static str, f64>,
}

fn place_error(e: PlaceError) -> ApiError {
    match e {
        PlaceError::Map(e) => ApiError::from(e),
        other => ApiError::internal(other),
    }
}

/// `POST /v1/maps/{id}/query`.
///
/// `restore=auto` restores with the LDR whenever the map's descriptor is ITDNet: the
/// graphs always ship an LDR, which is trained to leave a clean scan as it is, and the
/// service has no weather detector that could decide better. A Scan Context map is
/// queried without restoration unless `restore=always` asks for it (the scan is then
/// projected, restored and unprojected before Scan Context sees it).
pub async fn query(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
    RawQuery(raw): RawQuery,
    headers: HeaderMap,
    request: Request,
) -> Result<Json<QueryAnswer>, ApiError> {
    let core = state.core()?;
    core.keys.authorize(&headers, Scope::Read)?;
    let id = map_id(path)?;
    let params = Params::parse(raw.as_deref(), &["k", "restore", "descriptor"])?;
    let k = params
        .parsed::<usize>("k", "an integer from 1 to 100")?
        .unwrap_or(5);
    if !(1..=MAX_K).contains(&k) {
        return Err(ApiError::unprocessable(format!("k = {k} is not in 1..=100")).with_field("k"));
    }
    let restore = match params.get("restore") {
        None | Some("auto") => Restore::Auto,
        Some("always") => Restore::Always,
        Some("never") => Restore::Never,
        Some(other) => {
            return Err(ApiError::unprocessable(format!(
                "restore '{other}' is not auto, always or never"
            ))
            .with_field("restore"));
        }
    };
    let asked = params
        .get("descriptor")
        .map(|d| {
            Descriptor::from_name(d).ok_or_else(|| {
                ApiError::unprocessable(format!(
                    "descriptor '{d}' is not itdnet, scancontext or itdnet-sc"
                ))
                .with_field("descriptor")
            })
        })
        .transpose()?;
    // The body is read before the map's checks answer: an answer sent while the client
    // still writes its scan reaches it as a broken pipe, not as the error.
    let format = match request::body_kind(
        &headers,
        &[
            BodyKind::Scan(Format::KittiBin),
            BodyKind::Scan(Format::Pcd),
        ],
    )? {
        BodyKind::Scan(format) => format,
        _ => Format::KittiBin,
    };
    let raw = RawScan {
        bytes: request::bytes(request).await?,
        format,
        field: "body".into(),
    };
    let spec = spec(core, &id).await?;
    let descriptor = map_descriptor(&spec)?;
    if let Some(asked) = asked.filter(|a| *a != descriptor) {
        return Err(ApiError::unprocessable(format!(
            "map '{id}' holds {} descriptors; it cannot be searched with {}",
            descriptor.name(),
            asked.name()
        ))
        .with_field("descriptor"));
    }
    let answer = match descriptor {
        Descriptor::Itdnet | Descriptor::ItdnetSc => {
            let fused = descriptor == Descriptor::ItdnetSc;
            query_itdnet(&state, core, id, raw, k, restore != Restore::Never, fused).await?
        }
        Descriptor::Scancontext => {
            query_scancontext(&state, core, id, raw, k, restore == Restore::Always).await?
        }
    };
    Ok(Json(answer))
}

/// The descriptor a map was made with, if the server serves it.
fn map_descriptor(spec: &MapSpec) -> Result<Descriptor, ApiError> {
    Descriptor::from_name(&spec.descriptor).ok_or_else(|| {
        ApiError::unprocessable(format!(
            "the map's descriptor '{}' is not served here",
            spec.descriptor
        ))
    })
}

/// An ITDNet map's query, or with `fused` an ITDNet + Scan Context one: Scan Context sees
/// the scan as it came, the LDR restores only what the LPR sees.
async fn query_itdnet(
    state: &AppState,
    core: &Core,
    id: String,
    raw: RawScan,
    k: usize,
    restore: bool,
    fused: bool,
) -> Result<QueryAnswer, ApiError> {
    let engine = core.engine.as_ref().ok_or_else(pipeline::no_graphs)?;
    let fusion = Fusion::of(engine.manifest());
    if fused && fusion.threshold().is_infinite() {
        return Err(ApiError::unprocessable(format!(
            "map '{id}' is an {} map, and these graphs have no calibrated threshold for it",
            fused::NAME
        )));
    }
    let ((image, matrix), mut timings) = {
        let (engine, metrics, max_points) = (
            engine.clone(),
            state.metrics.clone(),
            state.limits.max_points,
        );
        pipeline::blocking(move || {
            let mut timings = Timings::default();
            let cloud = pipeline::decode(&raw, max_points, &mut timings, &metrics)?;
            let image = timings.time(&metrics, Stage::Project, || {
                engine.projection().project(&cloud)
            });
            let matrix = fused
                .then(|| pipeline::scan_context_matrix(&cloud, &raw.field, &mut timings, &metrics))
                .transpose()?;
            Ok(((image, matrix), timings))
        })
        .await?
    };
    let output = engine.run(vec![image], Work::Describe { restore }).await?;
    if restore {
        timings.0.insert(Stage::Ldr.name(), output.ldr_ms);
    }
    timings.0.insert(Stage::Lpr.name(), output.lpr_ms);
    let descriptor = output
        .descriptors
        .into_iter()
        .next()
        .ok_or_else(|| ApiError::internal("the engine returned no descriptor"))?;
    let metrics = state.metrics.clone();
    let map = id.clone();
    if let Some(matrix) = matrix {
        let full = Fusion::join(&descriptor, &matrix);
        let (answer, timings) = core
            .maps
            .with(move |maps| {
                let answer = timings.time(&metrics, Stage::Search, || {
                    crate::place::query::answer(maps, &map, &fusion, &full, k, None)
                });
                (answer, timings)
            })
            .await?;
        let answer = answer.map_err(place_error)?;
        return Ok(QueryAnswer {
            map: id,
            descriptor: answer.descriptor,
            places: answer.places,
            is_match: answer.is_match,
            threshold: answer.threshold,
            threshold_precision: engine.manifest().fusion_precision,
            restored: restore,
            timings_ms: timings.0,
        });
    }
    let (hits, timings) = core
        .maps
        .with(move |maps| {
            let hits = timings.time(&metrics, Stage::Search, || {
                maps.search(&map, &descriptor, k)
            });
            (hits, timings)
        })
        .await?;
    let threshold = engine.manifest().match_threshold;
    // The manifest's threshold is on the euclidean distance, the map reports 1 - cosine.
    let places: Vec<Found> = hits?
        .into_iter()
        .map(|hit| Found {
            place: hit.place,
            distance: crate::descriptor::itdnet::euclidean(hit.distance),
            yaw_deg: None,
        })
        .collect();
    Ok(QueryAnswer {
        map: id,
        descriptor: pipeline::ITDNET.into(),
        is_match: places.first().is_some_and(|p| p.distance <= threshold),
        places,
        threshold,
        threshold_precision: engine.manifest().match_precision,
        restored: restore,
        timings_ms: timings.0,
    })
}

async fn query_scancontext(
    state: &AppState,
    core: &Core,
    id: String,
    raw: RawScan,
    k: usize,
    restore: bool,
) -> Result<QueryAnswer, ApiError> {
    let (metrics, max_points) = (state.metrics.clone(), state.limits.max_points);
    let engine = match restore {
        true => Some(
            core.engine
                .as_ref()
                .ok_or_else(pipeline::no_graphs)?
                .clone(),
        ),
        false => None,
    };
    let (mut cloud, mut timings) = {
        let (metrics, engine) = (metrics.clone(), engine.clone());
        pipeline::blocking(move || {
            let mut timings = Timings::default();
            let cloud = pipeline::decode(&raw, max_points, &mut timings, &metrics)?;
            let image = engine
                .map(|e| timings.time(&metrics, Stage::Project, || e.projection().project(&cloud)));
            Ok(((cloud, image), timings))
        })
        .await?
    };
    if let (Some(engine), Some(image)) = (&engine, cloud.1.take()) {
        let output = engine.run(vec![image], Work::Restore).await?;
        timings.0.insert(Stage::Ldr.name(), output.ldr_ms);
        let restored = output
            .restored
            .into_iter()
            .next()
            .ok_or_else(|| ApiError::internal("the engine returned no image"))?;
        cloud.0 = engine.projection().unproject(&restored);
    }
    let (keyed, timings) = pipeline::blocking({
        let metrics = metrics.clone();
        move || {
            let keyed = pipeline::scan_context(&cloud.0, "body", &mut timings, &metrics)?;
            Ok((keyed, timings))
        }
    })
    .await?;
    let Keyed { descriptor, .. } = keyed;
    let matrix = descriptor.unwrap_or_default();
    let map = id.clone();
    let (answer, timings) = core
        .maps
        .with(move |maps| {
            let mut timings = timings;
            let sc = ScanContext::default();
            let answer = timings.time(&metrics, Stage::Search, || {
                crate::place::query::answer(maps, &map, &sc, &matrix, k, None)
            });
            (answer, timings)
        })
        .await?;
    let answer = answer.map_err(place_error)?;
    Ok(QueryAnswer {
        map: id,
        descriptor: answer.descriptor,
        places: answer.places,
        is_match: answer.is_match,
        threshold: answer.threshold,
        threshold_precision: None,
        restored: restore,
        timings_ms: timings.0,
    })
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
    #[serde(default)]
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

/// The single-scan form's metadata from the query string.
fn single_meta(params: &Params) -> Result<ScanMeta, ApiError> {
    let frame_id = params.get("frame_id").ok_or_else(|| {
        ApiError::unprocessable("the single-scan form needs frame_id").with_field("frame_id")
    })?;
    let pose = params
        .get("pose")
        .ok_or_else(|| {
            ApiError::unprocessable("the single-scan form needs pose (12 or 16 numbers)")
                .with_field("pose")
        })?
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<Vec<_>, _>>()
        .map_err(|_| {
            ApiError::unprocessable("pose is 12 or 16 comma-separated numbers").with_field("pose")
        })?;
    Ok(ScanMeta {
        frame_id: frame_id.to_owned(),
        pose,
        timestamp: params.parsed("timestamp", "a number")?.unwrap_or(0.0),
        sequence: params.get("sequence").unwrap_or("").to_owned(),
        frame: params
            .parsed("frame", "an integer from 0 to 4294967295")?
            .unwrap_or(0),
        format: ScanFormat::Kitti,
    })
}

/// What an upload did.
#[derive(Serialize)]
pub struct AddReport {
    added: usize,
    unchanged: usize,
}

/// `POST /v1/maps/{id}/scans`: one scan (body + query parameters) or a multipart batch.
pub async fn upload(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
    RawQuery(raw): RawQuery,
    headers: HeaderMap,
    request: Request,
) -> Result<Json<AddReport>, ApiError> {
    let core = state.core()?;
    core.keys.authorize(&headers, Scope::Write)?;
    let id = map_id(path)?;
    let kind = request::body_kind(
        &headers,
        &[
            BodyKind::Scan(Format::KittiBin),
            BodyKind::Scan(Format::Pcd),
            BodyKind::Multipart,
        ],
    )?;
    let descriptor = map_descriptor(&spec(core, &id).await?)?;
    let (places, raws) = match kind {
        BodyKind::Multipart => {
            // The batch form's metadata is in its manifest part, none in the query.
            Params::parse(raw.as_deref(), &[])?;
            batch(request, state.limits.max_batch_scans).await?
        }
        _ => {
            let params = Params::parse(
                raw.as_deref(),
                &["frame_id", "pose", "timestamp", "sequence", "frame"],
            )?;
            let place = place(single_meta(&params)?, "")?;
            let format = match kind {
                BodyKind::Scan(format) => format,
                _ => Format::KittiBin,
            };
            let bytes = request::bytes(request).await?;
            (
                vec![place],
                vec![RawScan {
                    bytes,
                    format,
                    field: "body".into(),
                }],
            )
        }
    };
    let report = pipeline::describe_and_add(&state, core, &id, descriptor, places, raws).await?;
    Ok(Json(AddReport {
        added: report.added,
        unchanged: report.present,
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
