//! The service's router in process (tower's `oneshot`, no socket, no binary): maps,
//! uploads and queries, the bad-input table, and learned maps answered through a fake
//! engine. What only a process
//! can show (signals, kill -9, slow sockets) stays in tests/server.rs.

mod common;

use std::io::Write;
use std::path::Path;
use std::sync::Arc;

use axum::body::Body;
use axum::http::{Request, header};
use common::service::{multipart, pose, scan};
use serde_json::json;
use tower::ServiceExt;

use itdnet::lidar::projection::{Projection, RangeImage};
use itdnet::lidar::source::ScanSource;
use itdnet::model::manifest::Manifest;
use itdnet::server::auth::Keys;
use itdnet::server::error::ApiError;
use itdnet::server::infer::{Graphs, Output, Pending, Work};
use itdnet::server::keys::{KeyStore, Scope};
use itdnet::server::limits::Limits;
use itdnet::server::maps::MapService;
use itdnet::server::metrics::Metrics;
use itdnet::server::state::{AppState, Core};

const OCTET: &str = "application/octet-stream";
const JSON: &str = "application/json";

/// An answer: the status and the body.
struct Answer {
    status: u16,
    body: Vec<u8>,
}

impl Answer {
    fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| {
            panic!(
                "status {}: not JSON ({e}): {}",
                self.status,
                String::from_utf8_lossy(&self.body)
            )
        })
    }

    /// The error shape with this status, naming `field` when given.
    fn assert_error(&self, status: u16, field: Option<&str>) {
        let body = self.json();
        assert_eq!(self.status, status, "{body}");
        assert!(
            body["code"].is_string() && body["message"].is_string(),
            "not the error shape: {body}"
        );
        if let Some(field) = field {
            assert_eq!(body["field"], field, "{body}");
        }
    }

    /// An error whose message says `words`.
    fn assert_says(&self, words: &str) {
        let body = self.json();
        let message = body["message"].as_str().unwrap_or_default();
        assert!(message.contains(words), "{body}");
    }
}

/// The router over a data folder, loaded at once, with a write key.
struct App {
    router: axum::Router,
    state: AppState,
    key: String,
}

impl App {
    fn new(data: &Path, limits: Limits, engine: Option<Arc<dyn Graphs>>) -> Self {
        let metrics = Arc::new(Metrics::default());
        let keys_file = data.join("keys.json");
        let key = KeyStore::create(&keys_file, "mapper", &[Scope::Write], None).unwrap();
        let state = AppState::new(limits, metrics.clone());
        state.set_core(Core {
            maps: MapService::open(&data.join("maps"), metrics).unwrap(),
            keys: Keys::open(&keys_file, false).unwrap(),
            engine,
        });
        Self {
            router: itdnet::server::app(state.clone()),
            state,
            key,
        }
    }

    /// A request with the key and a content type, as a client builds it.
    fn request(
        &self,
        method: &str,
        path: &str,
        content_type: &str,
    ) -> axum::http::request::Builder {
        Request::builder()
            .method(method)
            .uri(path)
            .header(header::AUTHORIZATION, format!("Bearer {}", self.key))
            .header(header::CONTENT_TYPE, content_type)
    }

    async fn send(&self, request: Request<Body>) -> (Answer, axum::http::HeaderMap) {
        let response = self.router.clone().oneshot(request).await.unwrap();
        let status = response.status().as_u16();
        let headers = response.headers().clone();
        let body = axum::body::to_bytes(response.into_body(), usize::MAX)
            .await
            .unwrap()
            .to_vec();
        (Answer { status, body }, headers)
    }

    async fn call(&self, method: &str, path: &str, content_type: &str, body: Vec<u8>) -> Answer {
        let request = self.request(method, path, content_type);
        self.send(request.body(Body::from(body)).unwrap()).await.0
    }

    async fn post(&self, path: &str, content_type: &str, body: Vec<u8>) -> Answer {
        self.call("POST", path, content_type, body).await
    }

    async fn create_map(&self, id: &str, descriptor: &str) {
        let body = json!({"id": id, "descriptor": descriptor}).to_string();
        let request = self.request("POST", "/v1/maps", JSON);
        let (r, headers) = self.send(request.body(Body::from(body)).unwrap()).await;
        assert_eq!(r.status, 201, "{}", r.json());
        assert_eq!(headers[header::LOCATION], format!("/v1/maps/{id}"));
    }

    async fn upload(&self, map: &str, frame_id: &str, bytes: Vec<u8>) -> Answer {
        let path = format!(
            "/v1/maps/{map}/scans?frame_id={frame_id}&pose={}",
            pose(1.5)
        );
        self.post(&path, OCTET, bytes).await
    }

    async fn map_scans(&self, map: &str) -> u64 {
        let r = self
            .call("GET", &format!("/v1/maps/{map}"), JSON, Vec::new())
            .await;
        assert_eq!(r.status, 200, "{}", r.json());
        r.json()["scans"].as_u64().unwrap()
    }
}

#[tokio::test]
async fn maps_crud_uploads_and_scancontext_queries() {
    let dir = tempfile::tempdir().unwrap();
    let app = App::new(dir.path(), Limits::default(), None);
    app.create_map("town", "scancontext").await;
    let spec = json!({"id": "town", "descriptor": "scancontext"}).to_string();
    app.post("/v1/maps", JSON, spec.into())
        .await
        .assert_error(409, Some("id"));
    let spec = r#"{"id":"hnsw","descriptor":"scancontext","index":"HNSW16"}"#;
    let r = app.post("/v1/maps", JSON, spec.into()).await;
    assert_eq!(r.status, 201, "{}", r.json());
    assert_eq!(r.json()["index"], "IDMap2,HNSW16");
    assert_eq!(r.json()["index_in_use"], "IDMap2,HNSW16 efSearch=64");
    // No index asked: the automatic one, exact while the map is small.
    let spec = r#"{"id":"plain","descriptor":"scancontext"}"#;
    let r = app.post("/v1/maps", JSON, spec.into()).await;
    assert_eq!(
        (
            r.json()["index"].as_str(),
            r.json()["index_in_use"].as_str()
        ),
        (Some("auto"), Some("IDMap2,Flat"))
    );

    let r = app.call("GET", "/v1/maps", JSON, Vec::new()).await;
    let ids: Vec<_> = r.json()["maps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["id"].as_str().unwrap().to_owned())
        .collect();
    assert_eq!(ids, ["hnsw", "plain", "town"]);

    // Five single uploads, then a batch of three; the batch's re-send changes nothing.
    for place in 0..5 {
        let r = app.upload("town", &format!("f{place}"), scan(place)).await;
        assert_eq!(r.json(), json!({"added": 1, "unchanged": 0}));
    }
    let manifest = json!([
        {"frame_id": "f5", "pose": [1,0,0,5,0,1,0,0,0,0,1,0], "timestamp": 0.5, "frame": 5},
        {"frame_id": "f6", "pose": [1,0,0,6,0,1,0,0,0,0,1,0,0,0,0,1]},
        {"frame_id": "f7", "pose": [1,0,0,7,0,1,0,0,0,0,1,0], "format": "kitti"},
    ]);
    for added in [3, 0] {
        let (content_type, body) = multipart(&manifest, &[scan(5), scan(6), scan(7)]);
        let r = app.post("/v1/maps/town/batches", &content_type, body).await;
        assert_eq!(r.json(), json!({"added": added, "unchanged": 3 - added}));
    }
    assert_eq!(app.map_scans("town").await, 8);

    // Idempotent by frame id: the same scan again is unchanged, another scan a conflict.
    assert_eq!(
        app.upload("town", "f2", scan(2)).await.json()["unchanged"],
        1
    );
    app.upload("town", "f2", scan(9))
        .await
        .assert_error(409, Some("frame_id"));

    let r = app.post("/v1/maps/town/query?k=3", OCTET, scan(6)).await;
    let answer = r.json();
    assert_eq!(r.status, 200, "{answer}");
    assert_eq!(answer["places"][0]["frame_id"], "f6");
    assert_eq!(answer["places"][0]["pose"][3], 6.0);
    assert!(answer["places"][0]["distance"].as_f64().unwrap() < 1e-6);
    assert_eq!(answer["places"].as_array().unwrap().len(), 3);
    assert_eq!(
        (answer["match"].as_bool(), answer["restored"].as_bool()),
        (Some(true), Some(false))
    );
    for stage in ["decode", "describe", "search"] {
        assert!(
            answer["timings_ms"][stage].as_f64().unwrap() >= 0.0,
            "{answer}"
        );
    }
    // Missing returns (NaN) are left out and counted; the rest still finds the place.
    let mut holes = scan(6);
    for record in [0, 17, 300] {
        holes[record * 16..record * 16 + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    }
    let answer = app
        .post("/v1/maps/town/query?k=1", OCTET, holes)
        .await
        .json();
    assert_eq!(answer["dropped_points"], 3, "{answer}");
    assert_eq!(answer["places"][0]["frame_id"], "f6", "{answer}");
    // A place not in the map is no match.
    let r = app.post("/v1/maps/town/query?k=1", OCTET, scan(30)).await;
    assert!(r.json()["places"][0]["distance"].as_f64().unwrap() > 0.0);

    // A PCD query of the same place finds it too.
    let cloud = common::service::cloud(3);
    let mut pcd = format!(
        "VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n\
         WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n",
        n = cloud.points.len()
    );
    for p in &cloud.points {
        pcd.push_str(&format!("{} {} {} {}\n", p.x, p.y, p.z, p.intensity));
    }
    let path = "/v1/maps/town/query?k=1&descriptor=scancontext";
    let r = app.post(path, "application/x-pcd", pcd.into()).await;
    assert_eq!(r.json()["places"][0]["frame_id"], "f3", "{}", r.json());
    // And a NumPy array of it (N x 4 float32).
    let npy = dir.path().join("f4.npy");
    let values = common::xyzi(&common::service::cloud(4));
    itdnet::npy::write(&npy, &[values.len() / 4, 4], &values).unwrap();
    let npy = std::fs::read(&npy).unwrap();
    let r = app
        .post("/v1/maps/town/query?k=1", "application/x-npy", npy)
        .await;
    assert_eq!(r.json()["places"][0]["frame_id"], "f4", "{}", r.json());
    // And a binary PLY of it (float vertices, intensity before the coordinates).
    let cloud = common::service::cloud(5);
    let mut ply = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty float intensity\n\
         property float x\nproperty float y\nproperty float z\nend_header\n",
        cloud.points.len()
    )
    .into_bytes();
    for p in &cloud.points {
        for v in [p.intensity, p.x, p.y, p.z] {
            ply.extend_from_slice(&v.to_le_bytes());
        }
    }
    let r = app
        .post("/v1/maps/town/query?k=1", "application/x-ply", ply)
        .await;
    assert_eq!(r.json()["places"][0]["frame_id"], "f5", "{}", r.json());
    // And a ROS 2 PointCloud2 of it as rosbags serializes one: 4 rows of 20-byte points.
    let cdr = common::pointcloud2_by_rosbags(&common::service::cloud(2), 4);
    let r = app
        .post(
            "/v1/maps/town/query?k=1",
            "application/x-ros2-pointcloud2",
            cdr,
        )
        .await;
    assert_eq!(r.json()["places"][0]["frame_id"], "f2", "{}", r.json());
    // And a Boreas .bin of it.
    let boreas = common::boreas(&common::service::cloud(1));
    let r = app
        .post("/v1/maps/town/query?k=1", "application/x-boreas", boreas)
        .await;
    assert_eq!(r.json()["places"][0]["frame_id"], "f1", "{}", r.json());

    let r = app.call("DELETE", "/v1/maps/town", JSON, Vec::new()).await;
    assert_eq!((r.status, r.body.len()), (204, 0));
    app.call("GET", "/v1/maps/town", JSON, Vec::new())
        .await
        .assert_error(404, None);
    app.upload("town", "f0", scan(0))
        .await
        .assert_error(404, None);
}

#[tokio::test]
async fn a_gzip_or_zstd_scan_is_read_as_the_scan_and_an_unknown_encoding_is_415() {
    let dir = tempfile::tempdir().unwrap();
    let app = App::new(dir.path(), Limits::default(), None);
    app.create_map("m", "scancontext").await;
    assert_eq!(app.upload("m", "seen", scan(1)).await.status, 200);
    let plain = app
        .post("/v1/maps/m/query?k=2", OCTET, scan(1))
        .await
        .json();
    let mut gzip = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    gzip.write_all(&scan(1)).unwrap();
    let zstd = |bytes: &[u8]| zstd::encode_all(bytes, 3).unwrap();
    let encoded = |path: &str, encoding: &str, body: Vec<u8>| {
        app.request("POST", path, OCTET)
            .header(header::CONTENT_ENCODING, encoding)
            .body(Body::from(body))
            .unwrap()
    };
    for (encoding, body) in [("gzip", gzip.finish().unwrap()), ("zstd", zstd(&scan(1)))] {
        let (r, _) = app
            .send(encoded("/v1/maps/m/query?k=2", encoding, body))
            .await;
        assert_eq!(r.status, 200, "{encoding}: {}", r.json());
        assert_eq!(r.json()["places"], plain["places"], "{encoding}");
    }
    let upload = format!("/v1/maps/m/scans?frame_id=z&pose={}", pose(2.0));
    let (r, _) = app.send(encoded(&upload, "zstd", zstd(&scan(2)))).await;
    assert_eq!(r.json(), json!({"added": 1, "unchanged": 0}));
    let (r, _) = app.send(encoded("/v1/maps/m/query", "br", scan(1))).await;
    r.assert_error(415, Some("content-encoding"));
    let (r, _) = app.send(encoded("/v1/maps/m/query", "gzip", scan(1))).await;
    r.assert_error(400, Some("body"));
}

#[tokio::test]
async fn bad_input_gets_a_json_4xx_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let limits = Limits {
        max_points: 5000,
        max_body_bytes: 1 << 20,
        ..Limits::default()
    };
    let app = App::new(dir.path(), limits, None);
    app.create_map("m", "scancontext").await;
    assert_eq!(app.upload("m", "seen", scan(1)).await.status, 200);
    let ok_query = "/v1/maps/m/query";
    let ok_scan = format!("/v1/maps/m/scans?frame_id=x&pose={}", pose(0.0));

    app.post(ok_query, "text/plain", scan(1))
        .await
        .assert_error(415, Some("content-type"));
    app.post(&ok_scan, JSON, scan(1))
        .await
        .assert_error(415, Some("content-type"));
    app.post(ok_query, OCTET, vec![0; 10])
        .await
        .assert_error(400, Some("body"));
    app.post(ok_query, OCTET, Vec::new())
        .await
        .assert_error(422, Some("body"));
    // A scan of missing returns only (NaN, as organized clouds mark them) has no point.
    let nan: Vec<u8> = [f32::NAN, 0.0, 0.0, 0.0]
        .repeat(4)
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    app.post(ok_query, OCTET, nan)
        .await
        .assert_error(422, Some("body"));
    app.post(ok_query, OCTET, vec![0; 16 * 6000])
        .await
        .assert_error(413, Some("body"));
    app.post(ok_query, OCTET, vec![0; 2 << 20])
        .await
        .assert_error(413, Some("body"));
    app.post(
        ok_query,
        "application/x-pcd",
        b"VERSION 0.7\nFIELDS x\n".to_vec(),
    )
    .await
    .assert_error(400, Some("body"));
    // A PCD sent as raw records, its size a whole number of them: refused, named.
    let pcd = format!("{:<4096}", "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\n");
    let r = app.post(ok_query, OCTET, pcd.into_bytes()).await;
    r.assert_error(400, Some("body"));
    r.assert_says("PCD");
    let long = "x".repeat(201);
    let p0 = pose(0.0);
    let cases: Vec<(String, u16, Option<&str>)> = vec![
        ("/v1/maps/m/query?k=0".into(), 422, Some("k")),
        ("/v1/maps/m/query?k=abc".into(), 422, Some("k")),
        ("/v1/maps/m/query?k=101".into(), 422, Some("k")),
        (
            "/v1/maps/m/query?restore=maybe".into(),
            422,
            Some("restore"),
        ),
        (
            "/v1/maps/m/query?descriptor=itdnet".into(),
            422,
            Some("descriptor"),
        ),
        ("/v1/maps/m/query?K=3".into(), 400, Some("K")),
        ("/v1/maps/m/query?k=1&k=2".into(), 400, Some("k")),
        // Restoring needs the graphs' LDR, and this server runs without graphs.
        (
            "/v1/maps/m/query?restore=always".into(),
            422,
            Some("restore"),
        ),
        ("/v1/maps/nope/query".into(), 404, None),
        ("/v1/maps/bad%20id/query".into(), 404, Some("id")),
        (
            "/v1/maps/m/scans?pose=1,0,0,0,0,1,0,0,0,0,1,0".into(),
            422,
            Some("frame_id"),
        ),
        ("/v1/maps/m/scans?frame_id=x".into(), 422, Some("pose")),
        (
            "/v1/maps/m/scans?frame_id=x&pose=1,2,3".into(),
            422,
            Some("pose"),
        ),
        (
            "/v1/maps/m/scans?frame_id=x&pose=1,0,0,0,0,1,0,0,0,0,1,0,1,1,1,1".into(),
            422,
            Some("pose"),
        ),
        (format!("{ok_scan}&timestamp=soon"), 422, Some("timestamp")),
        (format!("{ok_scan}&frame=-1"), 422, Some("frame")),
        (
            format!("/v1/maps/m/scans?frame_id={long}&pose={p0}"),
            422,
            Some("frame_id"),
        ),
    ];
    for (path, status, field) in cases {
        app.post(&path, OCTET, scan(2))
            .await
            .assert_error(status, field);
    }

    let (ct, body) = multipart(
        &json!([{"frame_id": "a", "pose": [1,0,0,0,0,1,0,0,0,0,1,0]}]),
        &[],
    );
    app.post("/v1/maps/m/batches", &ct, body)
        .await
        .assert_error(400, Some("manifest"));
    let (ct, body) = multipart(&json!([{"frame_id": "a", "pose": [1, 2]}]), &[scan(3)]);
    app.post("/v1/maps/m/batches", &ct, body)
        .await
        .assert_error(422, Some("manifest[0].pose"));
    let (ct, body) = multipart(
        &json!([{"frame_id": "a", "pose": [], "colour": 1}]),
        &[scan(3)],
    );
    app.post("/v1/maps/m/batches", &ct, body)
        .await
        .assert_error(422, Some("manifest[0].colour"));
    // A null where a field is optional is no value: named where it lies.
    let (ct, body) = multipart(
        &json!([{"frame_id": "a", "pose": [1,0,0,0,0,1,0,0,0,0,1,0], "timestamp": null}]),
        &[scan(3)],
    );
    app.post("/v1/maps/m/batches", &ct, body)
        .await
        .assert_error(422, Some("manifest[0].timestamp"));
    // A field given twice is refused, as the text says it, whatever else the body holds.
    let twice = br#"{"id": "twice", "descriptor": "scancontext", "id": "again"}"#;
    let r = app.post("/v1/maps", JSON, twice.to_vec()).await;
    r.assert_error(422, Some("body"));
    r.assert_says("duplicate field `id`");
    let twice = r#"[{"frame_id": "a", "frame_id": "b", "frame": 5.0, "pose": [1.0,0,0,0,0,1,0,0,0,0,1,0]}]"#;
    // serde_json writes no duplicate key: the manifest's text goes in where `[]` was.
    let (ct, mut body) = multipart(&json!([]), &[scan(3)]);
    let at = body.windows(2).position(|w| w == b"[]").unwrap();
    body.splice(at..at + 2, twice.bytes());
    let r = app.post("/v1/maps/m/batches", &ct, body).await;
    r.assert_error(422, Some("manifest[0]"));
    r.assert_says("duplicate field `frame_id`");
    let (ct, body) = multipart(
        &json!([{"frame_id": "a", "pose": [1,0,0,0,0,1,0,0,0,0,1,0]}]),
        &[vec![1; 7]],
    );
    app.post("/v1/maps/m/batches", &ct, body)
        .await
        .assert_error(400, Some("scans[0]"));
    app.post(
        "/v1/maps/m/batches",
        "multipart/form-data; boundary=zz",
        b"garbage".to_vec(),
    )
    .await
    .assert_error(400, None);
    // A batch sent where one scan goes is told where batches go.
    let refused = app.post("/v1/maps/m/scans", &ct, Vec::new()).await;
    refused.assert_error(415, Some("content-type"));
    let message = refused.json()["message"].clone();
    assert!(message.as_str().unwrap().contains("/batches"), "{message}");

    let bad_maps: [(&str, u16, Option<&str>); 8] = [
        ("{not json", 400, Some("body")),
        (r#"{"id":"a","colour":1}"#, 422, None),
        (r#"{"id":"a","descriptor":"sift"}"#, 422, Some("descriptor")),
        (r#"{"id":"a b"}"#, 422, Some("id")),
        (
            r#"{"id":"a","descriptor":"scancontext","index":"PQ1x999"}"#,
            422,
            Some("index"),
        ),
        (
            r#"{"id":"a","descriptor":"scancontext","index":"HNSW100000"}"#,
            422,
            Some("index"),
        ),
        (r#"{"id":"a"}"#, 422, Some("descriptor")),
        ("[1,2]", 422, None),
    ];
    for (body, status, field) in bad_maps {
        app.post("/v1/maps", JSON, body.into())
            .await
            .assert_error(status, field);
    }

    // An IVF map takes an upload smaller than its lists: searched exactly until it can
    // train them.
    app.post(
        "/v1/maps",
        JSON,
        br#"{"id":"ivf","descriptor":"scancontext","index":"IVF64,Flat"}"#.to_vec(),
    )
    .await;
    let added = app
        .post(&ok_scan.replace("/m/", "/ivf/"), OCTET, scan(2))
        .await;
    assert_eq!(
        added.status,
        200,
        "{}",
        String::from_utf8_lossy(&added.body)
    );
    assert_eq!(app.map_scans("ivf").await, 1);

    app.call("GET", "/nowhere", JSON, Vec::new())
        .await
        .assert_error(404, None);
    app.call("PUT", "/v1/maps", JSON, Vec::new())
        .await
        .assert_error(405, None);
    // Nothing above was a server fault, and the map is as it was.
    assert_eq!(app.map_scans("m").await, 1);
    let metrics = app.call("GET", "/metrics", JSON, Vec::new()).await;
    let text = String::from_utf8(metrics.body).unwrap();
    let faults: Vec<&str> = text
        .lines()
        .filter(|l| l.contains("status=\"5") && !l.contains("/readyz"))
        .collect();
    assert!(faults.is_empty(), "a 5xx was answered: {faults:?}");
}

/// Graphs without ONNX Runtime: the LDR leaves an image as it is (or answers
/// `ldr_output` for every image), and the LPR's descriptor is the unit vector of the
/// image's mean range over column blocks, so that the same scan always describes alike
/// and different places apart.
struct FakeGraphs {
    manifest: Manifest,
    projection: Projection,
    ldr_output: Option<RangeImage>,
}

impl FakeGraphs {
    fn new() -> Self {
        let text = std::fs::read_to_string(common::root().join("onnx/manifest.json")).unwrap();
        let mut manifest: Manifest = serde_json::from_str(&text).unwrap();
        manifest.fusion_threshold = Some(0.3);
        manifest.fusion_precision = Some(0.95);
        // One global descriptor of the row's length: these fakes emit no grid.
        manifest.grid = None;
        Self {
            projection: manifest.projection(),
            manifest,
            ldr_output: None,
        }
    }

    fn describe(&self, image: &RangeImage) -> Vec<f32> {
        let (h, w, dim) = (image.height, image.width, self.manifest.descriptor_size);
        let mut sums = vec![0.0f32; dim];
        for row in 0..h {
            for col in 0..w {
                let range = image.data[row * w + col];
                if range > 0.0 {
                    sums[col * dim / w] += range;
                }
            }
        }
        let norm = sums.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
        sums.iter().map(|v| v / norm).collect()
    }
}

impl Graphs for FakeGraphs {
    fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    fn projection(&self) -> &Projection {
        &self.projection
    }

    fn submit(
        &self,
        images: Vec<RangeImage>,
        _source: ScanSource,
        work: Work,
    ) -> Result<Pending, ApiError> {
        let mut output = Output {
            batch: images.len(),
            ..Output::default()
        };
        let restored = |images: Vec<RangeImage>| match &self.ldr_output {
            Some(image) => vec![image.clone(); images.len()],
            None => images,
        };
        match work {
            Work::Restore => output.restored = restored(images),
            Work::Describe { restore } => {
                let images = if restore { restored(images) } else { images };
                output.descriptors = images.iter().map(|i| self.describe(i)).collect();
            }
        }
        Ok(Pending::ready(Ok(output)))
    }

    fn depth(&self) -> usize {
        0
    }
}

#[tokio::test]
async fn restore_auto_restores_a_query_without_a_match_and_keeps_the_nearer_answer() {
    // A threshold that only a scan's own copy meets; an LDR that makes every scan into
    // place 2's, into one near place 2 but not its copy, or into a place far from every
    // other.
    let place_2 = FakeGraphs::new()
        .projection
        .project(&common::service::cloud(2));
    let mut near_2 = place_2.clone();
    let returns: Vec<usize> = (0..near_2.data.len())
        .filter(|&i| near_2.data[i] > 0.0)
        .collect();
    for &i in returns.iter().step_by(7) {
        near_2.data[i] *= 1.05;
    }
    let mut far = place_2.clone();
    far.data.iter_mut().skip(1).for_each(|r| *r = 0.0);
    let cases = [
        (place_2, true, true),
        (near_2, true, false),
        (far, false, false),
    ];
    for (ldr, restored, matched) in cases {
        let dir = tempfile::tempdir().unwrap();
        let mut graphs = FakeGraphs::new();
        graphs.manifest.match_threshold = 1e-4;
        graphs.ldr_output = Some(ldr);
        let app = App::new(dir.path(), Limits::default(), Some(Arc::new(graphs)));
        app.create_map("net", "itdnet").await;
        for place in 1..=5 {
            let r = app.upload("net", &format!("p{place}"), scan(place)).await;
            assert_eq!(r.status, 200);
        }
        // The map's own scan matches as it came: the LDR never sees it.
        let answer = app.post("/v1/maps/net/query", OCTET, scan(3)).await.json();
        assert_eq!(
            (&answer["match"], &answer["restored"]),
            (&json!(true), &json!(false))
        );
        assert!(answer["timings_ms"].get("ldr").is_none(), "{answer}");
        // Another place: restored and searched again; the nearer answer comes back.
        let answer = app.post("/v1/maps/net/query", OCTET, scan(40)).await.json();
        let as_sent = app
            .post("/v1/maps/net/query?restore=never", OCTET, scan(40))
            .await
            .json();
        assert!(answer["timings_ms"]["ldr"].is_number(), "{answer}");
        assert_eq!(answer["restored"], restored, "{answer}");
        assert_eq!(answer["match"], matched, "{answer}");
        match restored {
            true => assert_eq!(answer["places"][0]["frame_id"], "p2", "{answer}"),
            false => assert_eq!(answer["places"], as_sent["places"], "{answer}"),
        }
    }
}

#[tokio::test]
async fn graphs_without_an_ldr_answer_auto_as_the_scan_came_and_refuse_always() {
    let dir = tempfile::tempdir().unwrap();
    // A direct-mode export: no LDR. A threshold that only a scan's own copy meets, so that
    // auto would want to restore a query of another place.
    let mut graphs = FakeGraphs::new();
    graphs.manifest.graphs.ldr = None;
    graphs.manifest.match_threshold = 1e-4;
    let app = App::new(dir.path(), Limits::default(), Some(Arc::new(graphs)));
    app.create_map("net", "itdnet").await;
    assert_eq!(app.upload("net", "p1", scan(1)).await.status, 200);
    let r = app.post("/v1/maps/net/query", OCTET, scan(40)).await;
    let answer = r.json();
    assert_eq!(r.status, 200, "{answer}");
    assert_eq!(
        (answer["match"].as_bool(), answer["restored"].as_bool()),
        (Some(false), Some(false))
    );
    let r = app
        .post("/v1/maps/net/query?restore=always", OCTET, scan(40))
        .await;
    let answer = r.json();
    assert_eq!(r.status, 422, "{answer}");
    assert_eq!(answer["field"], "restore", "{answer}");
}

#[tokio::test]
async fn learned_maps_answer_through_the_engine_with_the_manifests_threshold() {
    let dir = tempfile::tempdir().unwrap();
    let app = App::new(
        dir.path(),
        Limits::default(),
        Some(Arc::new(FakeGraphs::new())),
    );
    for (map, descriptor, precision) in [("net", "itdnet", None), ("both", "itdnet-sc", Some(0.95))]
    {
        app.create_map(map, descriptor).await;
        for place in 1..=5 {
            let r = app.upload(map, &format!("p{place}"), scan(place)).await;
            assert_eq!(r.json(), json!({"added": 1, "unchanged": 0}));
        }
        let r = app
            .post(&format!("/v1/maps/{map}/query?k=3"), OCTET, scan(3))
            .await;
        let answer = r.json();
        assert_eq!(r.status, 200, "{answer}");
        assert_eq!(answer["descriptor"], descriptor);
        assert_eq!(answer["places"][0]["frame_id"], "p3", "{answer}");
        assert_eq!(answer["places"].as_array().unwrap().len(), 3);
        assert_eq!(answer["match"], true, "{answer}");
        // restore=auto: the map's own scan matches as it came, so the LDR does not run.
        assert_eq!(answer["restored"], false, "{answer}");
        assert!(answer["timings_ms"].get("ldr").is_none(), "{answer}");
        assert_eq!(
            answer["threshold_precision"].as_f64().map(|p| p as f32),
            precision.or(FakeGraphs::new().manifest.match_precision),
        );
        let r = app
            .post(
                &format!("/v1/maps/{map}/query?restore=always"),
                OCTET,
                scan(3),
            )
            .await;
        let answer = r.json();
        assert_eq!(answer["restored"], true, "{answer}");
        assert!(answer["timings_ms"]["ldr"].is_number(), "{answer}");
        assert_eq!(answer["places"][0]["frame_id"], "p3", "{answer}");
        let r = app
            .post(
                &format!("/v1/maps/{map}/query?restore=never"),
                OCTET,
                scan(3),
            )
            .await;
        let answer = r.json();
        assert_eq!(answer["restored"], false, "{answer}");
        assert!(answer["timings_ms"].get("ldr").is_none(), "{answer}");
        assert_eq!(answer["places"][0]["frame_id"], "p3", "{answer}");
    }
}

#[tokio::test]
async fn a_declared_body_over_the_limit_is_refused_before_it_is_read_and_closes() {
    let dir = tempfile::tempdir().unwrap();
    let app = App::new(dir.path(), Limits::default(), None);
    app.create_map("m", "scancontext").await;
    // The body never comes: the declared length alone is refused, at once.
    let request = app
        .request("POST", "/v1/maps/m/query", OCTET)
        .header(header::CONTENT_LENGTH, "1000000000000")
        .body(Body::empty())
        .unwrap();
    let (answer, headers) = app.send(request).await;
    answer.assert_error(413, Some("body"));
    assert_eq!(headers[header::CONNECTION], "close");
}

#[tokio::test]
async fn the_bearer_scheme_is_case_insensitive_and_ids_must_be_utf8() {
    let dir = tempfile::tempdir().unwrap();
    let app = App::new(dir.path(), Limits::default(), None);
    app.create_map("m", "scancontext").await;
    let request = Request::builder()
        .uri("/v1/maps/m")
        .header(header::AUTHORIZATION, format!("bearer {}", app.key))
        .body(Body::empty())
        .unwrap();
    assert_eq!(app.send(request).await.0.status, 200);
    // Decoded lossily, %FF and %FE would both become U+FFFD: two ids, one frame.
    for id in ["%FF", "%FE"] {
        let path = format!("/v1/maps/m/scans?frame_id=a{id}&pose={}", pose(0.0));
        app.post(&path, OCTET, scan(1))
            .await
            .assert_error(400, Some("frame_id"));
    }
    assert_eq!(app.map_scans("m").await, 0);
}

#[tokio::test]
async fn readiness_says_degraded_while_the_disk_is_full() {
    let dir = tempfile::tempdir().unwrap();
    let app = App::new(dir.path(), Limits::default(), None);
    let status = |a: Answer| a.json()["status"].as_str().unwrap().to_owned();
    assert_eq!(
        status(app.call("GET", "/readyz", JSON, Vec::new()).await),
        "ready"
    );
    // What an upload that met a full disk records.
    app.state.set_storage_full(true);
    let r = app.call("GET", "/readyz", JSON, Vec::new()).await;
    assert_eq!(r.status, 200);
    assert_eq!(status(r), "degraded");
    // An upload that succeeds clears it.
    app.create_map("m", "scancontext").await;
    assert_eq!(app.upload("m", "a", scan(1)).await.status, 200);
    assert_eq!(
        status(app.call("GET", "/readyz", JSON, Vec::new()).await),
        "ready"
    );
}

#[tokio::test]
async fn a_map_calibrated_through_the_service_decides_its_queries_by_its_own_threshold() {
    let dir = tempfile::tempdir().unwrap();
    let app = App::new(dir.path(), Limits::default(), None);
    app.create_map("town", "scancontext").await;
    // Twelve places 100 m apart, driven past twice (sequences a and b): each scan's
    // revisit is the same place's scan of the other drive.
    let drive_past = async |drive: &str| {
        let manifest: Vec<_> = (0..12)
            .map(|place| {
                json!({"frame_id": format!("{drive}{place}"), "sequence": drive, "frame": place,
                       "pose": [1, 0, 0, 100 * place, 0, 1, 0, 0, 0, 0, 1, 0]})
            })
            .collect();
        let scans: Vec<_> = (0..12).map(scan).collect();
        let (content_type, body) = multipart(&json!(manifest), &scans);
        let r = app.post("/v1/maps/town/batches", &content_type, body).await;
        assert_eq!(r.status, 200);
    };
    drive_past("a").await;
    // One drive has no revisit: refused as a conflict with the map as it stands, saying why.
    let r = app
        .post("/v1/maps/town/calibration", JSON, Vec::new())
        .await;
    r.assert_error(409, None);
    r.assert_says("0 of its 12 scans have a revisit");

    drive_past("b").await;
    let asked = json!({"precision": 0.9}).to_string();
    let r = app
        .post("/v1/maps/town/calibration", JSON, asked.into())
        .await;
    assert_eq!(r.status, 200, "{}", r.json());
    let calibration = r.json();
    assert_eq!(
        (
            &calibration["precision"],
            &calibration["revisits"],
            &calibration["recall"]
        ),
        (&json!(0.9), &json!(24), &json!(1.0))
    );
    // Recorded in the map, and the threshold its queries are decided by.
    let map = app
        .call("GET", "/v1/maps/town", JSON, Vec::new())
        .await
        .json();
    assert_eq!(map["calibration"], calibration);
    let answer = app.post("/v1/maps/town/query", OCTET, scan(3)).await.json();
    assert_eq!(
        (&answer["threshold"], &answer["threshold_precision"]),
        (&calibration["threshold"], &json!(0.9))
    );
    assert_eq!(answer["places"][0]["frame"], 3);

    // Asks out of range name their field; an unknown map is 404.
    for (body, field) in [
        (json!({"precision": 1.5}), "precision"),
        (json!({"radius_m": 0}), "radius_m"),
    ] {
        app.post("/v1/maps/town/calibration", JSON, body.to_string().into())
            .await
            .assert_error(422, Some(field));
    }
    // As JSON Schema reads it, 5.0 is an integer; a null is no value.
    let body = json!({"exclude_recent": 5.0, "precision": null}).to_string();
    let r = app
        .post("/v1/maps/town/calibration", JSON, body.into())
        .await;
    r.assert_error(422, Some("precision"));
    r.assert_says("invalid type: null");
    let body = json!({"exclude_recent": 5.0, "precision": 0.9}).to_string();
    let r = app
        .post("/v1/maps/town/calibration", JSON, body.into())
        .await;
    assert_eq!(
        (r.status, &r.json()["exclude_recent"]),
        (200, &json!(5)),
        "{}",
        r.json()
    );
    app.post("/v1/maps/nowhere/calibration", JSON, Vec::new())
        .await
        .assert_error(404, None);

    // Cleared: the descriptor's threshold again.
    let r = app
        .call("DELETE", "/v1/maps/town/calibration", JSON, Vec::new())
        .await;
    assert_eq!(r.status, 204);
    let map = app
        .call("GET", "/v1/maps/town", JSON, Vec::new())
        .await
        .json();
    assert_eq!(map["calibration"], serde_json::Value::Null);
    let answer = app.post("/v1/maps/town/query", OCTET, scan(3)).await.json();
    assert_eq!(answer["threshold_precision"], serde_json::Value::Null);
}
