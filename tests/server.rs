//! The service end to end: the real `itdnet serve` binary on loopback, spoken to over
//! plain HTTP. Every endpoint, keys and scopes, the concurrency limit and the deadline,
//! graceful shutdown and restart. The bad-input table runs in process (tests/router.rs);
//! faults (kill -9 under load, slow clients, lost and damaged files, a full disk) are the
//! chaos suite's (tests/chaos.rs).

mod common;

use std::io::{BufReader, Write};
use std::net::TcpStream;
use std::time::Duration;

use common::service::{self, Request, Server, create_key, multipart, pose, scan};
use serde_json::json;

const OCTET: &str = "application/octet-stream";
const JSON: &str = "application/json";

fn create_map(server: &Server, key: &str, id: &str, descriptor: &str) {
    let r = server.call(Request::new("POST", "/v1/maps").key(key).body(
        JSON,
        json!({"id": id, "descriptor": descriptor}).to_string(),
    ));
    assert_eq!(r.status, 201, "{}", r.text());
}

fn upload(
    server: &Server,
    key: &str,
    map: &str,
    frame_id: &str,
    bytes: Vec<u8>,
) -> service::Response {
    let path = format!(
        "/v1/maps/{map}/scans?frame_id={frame_id}&pose={}&sequence=t",
        pose(1.5)
    );
    server.call(Request::new("POST", &path).key(key).body(OCTET, bytes))
}

/// Uploads the first three real scans to `map` as r0, r1, r2, 10 m apart, in one batch;
/// their bytes.
fn upload_three_real_scans(server: &Server, key: &str, map: &str) -> Vec<Vec<u8>> {
    let scans: Vec<Vec<u8>> = common::real_scans()
        .iter()
        .take(3)
        .map(|(_, _, p)| std::fs::read(p).unwrap())
        .collect();
    let manifest = json!([
        {"frame_id": "r0", "pose": [1,0,0,0,0,1,0,0,0,0,1,0]},
        {"frame_id": "r1", "pose": [1,0,0,10,0,1,0,0,0,0,1,0]},
        {"frame_id": "r2", "pose": [1,0,0,20,0,1,0,0,0,0,1,0]},
    ]);
    let (ct, body) = multipart(&manifest, &scans);
    let r = server.call(
        Request::new("POST", &format!("/v1/maps/{map}/batches"))
            .key(key)
            .body(&ct, body),
    );
    assert_eq!(
        r.json(),
        json!({"added": 3, "unchanged": 0}),
        "{}",
        r.text()
    );
    scans
}

fn map_scans(server: &Server, key: &str, map: &str) -> u64 {
    let r = server.call(Request::new("GET", &format!("/v1/maps/{map}")).key(key));
    assert_eq!(r.status, 200, "{}", r.text());
    r.json()["scans"].as_u64().unwrap()
}

#[test]
fn health_readiness_contract_and_metrics() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), None, &[]);
    let r = server.call(Request::new("GET", "/healthz"));
    assert_eq!((r.status, r.json()["status"].as_str()), (200, Some("ok")));
    assert!(r.header("x-request-id").is_some_and(|id| id.len() == 16));

    let r = server.call(Request::new("GET", "/readyz"));
    assert_eq!(r.status, 200);
    assert_eq!(r.json()["models"], "none");

    let r = server.call(Request::new("GET", "/openapi.yaml"));
    assert_eq!(r.status, 200);
    assert_eq!(r.header("content-type"), Some("application/yaml"));
    let spec = std::fs::read_to_string(common::root().join("api/openapi.yaml")).unwrap();
    assert_eq!(r.text(), spec);

    // A client's request id comes back; a hostile one (it would forge log lines) does not.
    let r = server.call(Request::new("GET", "/healthz").header("x-request-id", "abc-123"));
    assert_eq!(r.header("x-request-id"), Some("abc-123"));
    let r = server.call(Request::new("GET", "/healthz").header("x-request-id", "a\"b c"));
    assert_ne!(r.header("x-request-id"), Some("a\"b c"));

    let key = create_key(&server.data, "mapper", "write");
    create_map(&server, &key, "m", "scancontext");
    upload(&server, &key, "m", "f0", scan(0));
    server.call(Request::new("GET", "/v1/maps/none").key(&key));
    let text = server.call(Request::new("GET", "/metrics")).text();
    for needle in [
        "itdnet_http_request_duration_seconds_bucket{route=\"/healthz\",method=\"GET\",status=\"200\",le=\"+Inf\"} 3",
        "itdnet_http_request_duration_seconds_count{route=\"/v1/maps/{id}/scans\",method=\"POST\",status=\"200\"} 1",
        "itdnet_stage_duration_seconds_count{stage=\"decode\"} 1",
        "itdnet_stage_duration_seconds_count{stage=\"describe\"} 1",
        "itdnet_stage_duration_seconds_count{stage=\"store\"} 1",
        "itdnet_rejections_total{reason=\"not_found\"} 1",
        "itdnet_map_scans{map=\"m\"} 1",
        "itdnet_inference_queue_depth 0",
        "itdnet_http_requests_in_flight 1",
    ] {
        assert!(text.contains(needle), "no '{needle}' in:\n{text}");
    }

    // One JSON object per line on stderr, each request with its id and route.
    let log = std::fs::read_to_string(&server.log).unwrap();
    let line = log
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|l| l["span"]["request_id"] == "abc-123")
        .expect("the request's log line");
    assert_eq!(line["span"]["route"], "/healthz");
    assert_eq!(line["fields"]["status"], 200);
}

/// The metric names an expression of deploy/ reads (`itdnet_...`, `process_...`).
fn metric_names(expression: &str) -> Vec<String> {
    let mut names = Vec::new();
    for (start, _) in expression.match_indices(['i', 'p']) {
        let rest = &expression[start..];
        let preceded = expression[..start]
            .chars()
            .next_back()
            .is_some_and(|c| c.is_ascii_alphanumeric() || c == '_');
        if preceded || !(rest.starts_with("itdnet_") || rest.starts_with("process_")) {
            continue;
        }
        let end = rest
            .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
            .unwrap_or(rest.len());
        names.push(rest[..end].to_owned());
    }
    names
}

#[test]
fn the_dashboard_and_alert_rules_read_only_metrics_the_server_exports() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), None, &[]);
    let key = create_key(&server.data, "mapper", "write");
    create_map(&server, &key, "m", "scancontext");
    let scans = upload_three_real_scans(&server, &key, "m");
    let r = server.call(
        Request::new("POST", "/v1/maps/m/query")
            .key(&key)
            .body(OCTET, scans[0].clone()),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["match"], true, "{}", r.text());
    let text = server.call(Request::new("GET", "/metrics")).text();
    for needle in [
        "itdnet_query_answers_total{map=\"m\",match=\"true\"} 1",
        "itdnet_query_top1_distance_count{map=\"m\"} 1",
        &format!(
            "itdnet_build_info{{version=\"{}\"}} 1",
            env!("CARGO_PKG_VERSION")
        ),
    ] {
        assert!(text.contains(needle), "no '{needle}' in:\n{text}");
    }
    // Every family the text declares, and each histogram's series.
    let mut exported = std::collections::BTreeSet::new();
    for line in text.lines() {
        if let Some([name, kind]) = line
            .strip_prefix("# TYPE ")
            .and_then(|l| l.split_once(' '))
            .map(|(n, k)| [n, k])
        {
            exported.insert(name.to_owned());
            if kind == "histogram" {
                for suffix in ["_bucket", "_sum", "_count"] {
                    exported.insert(format!("{name}{suffix}"));
                }
            }
        }
    }
    let dashboard: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(common::root().join("deploy/grafana/itdnet.json")).unwrap(),
    )
    .unwrap();
    let rules: serde_json::Value = serde_yaml_ng::from_str(
        &std::fs::read_to_string(common::root().join("deploy/prometheus/alerts.yml")).unwrap(),
    )
    .unwrap();
    let expressions: Vec<String> = dashboard["panels"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|p| p["targets"].as_array().unwrap().iter())
        .chain(rules["groups"][0]["rules"].as_array().unwrap())
        .map(|t| t["expr"].as_str().unwrap().to_owned())
        .collect();
    assert!(expressions.len() > 20, "{expressions:?}");
    let mut read = 0;
    for expression in &expressions {
        for name in metric_names(expression) {
            assert!(
                exported.contains(&name),
                "{name} (in '{expression}') is not on /metrics:\n{text}"
            );
            read += 1;
        }
    }
    assert!(
        read >= expressions.len() - 1,
        "only {read} names in {expressions:?}"
    ); // `up` is Prometheus's

    // A deleted map's outcome series go with it.
    let r = server.call(Request::new("DELETE", "/v1/maps/m").key(&key));
    assert_eq!(r.status, 204, "{}", r.text());
    let text = server.call(Request::new("GET", "/metrics")).text();
    assert!(!text.contains("map=\"m\""), "{text}");
}

#[test]
fn a_key_revoked_while_the_server_runs_is_refused_at_once_and_stays_listed() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), None, &[]);
    let key = create_key(&server.data, "fleet", "read");
    let maps = || server.call(Request::new("GET", "/v1/maps").key(&key));
    assert_eq!(maps().status, 200);
    let keys = |args: &[&str]| {
        common::itdnet()
            .arg("keys")
            .args(args)
            .arg("--data")
            .arg(&server.data)
            .output()
            .unwrap()
    };
    assert!(keys(&["revoke", "--name", "fleet"]).status.success());
    let refused = maps().assert_error(401, Some("authorization"));
    assert!(
        refused["message"]
            .as_str()
            .unwrap()
            .contains("the key 'fleet' no longer works: revoked at"),
        "{refused}"
    );
    let again = keys(&["revoke", "--name", "fleet"]);
    assert!(!again.status.success());
    let listed = String::from_utf8(keys(&["list"]).stdout).unwrap();
    assert!(
        listed
            .lines()
            .any(|l| l.starts_with("fleet\tread\t20") && l.contains("\t-\trevoked at 20")),
        "{listed}"
    );
    // A key made to expire now is refused as expired.
    let brief = common::itdnet()
        .args(["keys", "create", "--data"])
        .arg(&server.data)
        .args([
            "--name",
            "brief",
            "--scope",
            "read",
            "--expires-in-days",
            "0",
        ])
        .output()
        .unwrap();
    let brief = String::from_utf8(brief.stdout).unwrap();
    let refused = server
        .call(Request::new("GET", "/v1/maps").key(brief.trim()))
        .assert_error(401, Some("authorization"));
    assert!(
        refused["message"].as_str().unwrap().contains("expired at"),
        "{refused}"
    );
}

#[test]
fn keys_scopes_and_no_key_in_the_log() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), None, &[]);
    // Without keys nothing is open: reads and writes are refused.
    server
        .call(Request::new("GET", "/v1/maps"))
        .assert_error(401, Some("authorization"));
    server
        .call(Request::new("POST", "/v1/maps").body(JSON, r#"{"id":"m"}"#))
        .assert_error(401, Some("authorization"));

    // Keys made while the server runs count at once.
    let reader = create_key(&server.data, "fleet", "read");
    let writer = create_key(&server.data, "mapper", "write");
    let stored = std::fs::read_to_string(server.data.join("keys.json")).unwrap();
    assert!(!stored.contains(&reader) && !stored.contains(&writer));
    server
        .call(Request::new("GET", "/v1/maps"))
        .assert_error(401, Some("authorization"));
    assert_eq!(
        server
            .call(Request::new("GET", "/v1/maps").key(&reader))
            .status,
        200
    );
    server
        .call(Request::new("GET", "/v1/maps").key("itd_0000"))
        .assert_error(401, Some("authorization"));
    server
        .call(Request::new("GET", "/v1/maps").header("authorization", "Basic dTpw"))
        .assert_error(401, Some("authorization"));

    let create = |key: &str| {
        server.call(
            Request::new("POST", "/v1/maps")
                .key(key)
                .body(JSON, r#"{"id":"m","descriptor":"scancontext"}"#),
        )
    };
    create(&reader).assert_error(403, Some("authorization"));
    assert_eq!(create(&writer).status, 201);
    upload(&server, &reader, "m", "a", scan(1)).assert_error(403, None);
    assert_eq!(upload(&server, &writer, "m", "a", scan(1)).status, 200);
    let query = |key: &str| {
        server.call(
            Request::new("POST", "/v1/maps/m/query")
                .key(key)
                .body(OCTET, scan(1)),
        )
    };
    assert_eq!(query(&reader).status, 200);
    assert_eq!(
        query(&writer).status,
        200,
        "the write scope includes reading"
    );
    server
        .call(Request::new("DELETE", "/v1/maps/m").key(&reader))
        .assert_error(403, None);

    // Open reads are a flag: then reads need no key, writes still do.
    let open = Server::start(&dir.path().join("open"), None, &["--open-reads"]);
    assert_eq!(open.call(Request::new("GET", "/v1/maps")).status, 200);
    open.call(Request::new("POST", "/v1/maps").body(JSON, r#"{"id":"m"}"#))
        .assert_error(401, Some("authorization"));

    // The log names keys by name and never holds one.
    let log = std::fs::read_to_string(&server.log).unwrap();
    assert!(!log.contains(&reader) && !log.contains(&writer));
    assert!(log.contains("\"key\":\"fleet\"") && log.contains("\"key\":\"mapper\""));
}

/// Starts a batch upload of `scans` scans on its own thread: seconds of work, which hold
/// a concurrency slot all along (a body is read before its request takes a slot, so only
/// work can hold one).
fn hold_a_slot(
    server: &Server,
    key: &str,
    scans: u64,
) -> std::thread::JoinHandle<service::Response> {
    let manifest: Vec<_> = (0..scans)
        .map(|i| json!({"frame_id": format!("b{i}"), "pose": [1,0,0,i,0,1,0,0,0,0,1,0]}))
        .collect();
    let bodies: Vec<Vec<u8>> = (0..scans).map(|i| scan(100 + i)).collect();
    let (content_type, body) = multipart(&json!(manifest), &bodies);
    let (addr, key) = (server.addr, key.to_owned());
    std::thread::spawn(move || {
        service::send(
            addr,
            &Request::new("POST", "/v1/maps/m/batches")
                .key(&key)
                .body(&content_type, body),
        )
        .unwrap()
    })
}

/// Waits until `/metrics` holds a line that starts with `line`.
fn wait_for_metric(server: &Server, line: &str) {
    for _ in 0..500 {
        let text = server.call(Request::new("GET", "/metrics")).text();
        if text.lines().any(|l| l.starts_with(line)) {
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    panic!("/metrics never showed {line:?}");
}

#[test]
fn concurrency_limit_answers_503_with_retry_after_and_deadline_504() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(
        &dir.path().join("data"),
        None,
        &[
            "--concurrency",
            "1",
            "--queue",
            "1",
            "--timeout-s",
            "1",
            "--body-grace-s",
            "10",
        ],
    );
    let key = create_key(&server.data, "mapper", "write");
    create_map(&server, &key, "m", "scancontext");
    let holder = hold_a_slot(&server, &key, 1000);
    // Its first scan decoded: its body is in, and it works in the one slot.
    wait_for_metric(
        &server,
        "itdnet_stage_duration_seconds_count{stage=\"decode\"}",
    );
    // One may wait...
    let waiting = {
        let addr = server.addr;
        let key = key.clone();
        std::thread::spawn(move || {
            service::send(
                addr,
                &Request::new("POST", "/v1/maps/m/query")
                    .key(&key)
                    .body(OCTET, scan(1)),
            )
            .unwrap()
        })
    };
    wait_for_metric(&server, "itdnet_concurrency_waiting_requests 1");
    // ... the next is refused at once.
    let r = server.call(
        Request::new("POST", "/v1/maps/m/query")
            .key(&key)
            .body(OCTET, scan(1)),
    );
    r.assert_error(503, None);
    assert_eq!(r.json()["code"], "overloaded");
    assert_eq!(r.header("retry-after"), Some("1"));
    // Light endpoints are not behind the gate.
    assert_eq!(server.call(Request::new("GET", "/healthz")).status, 200);
    let text = server.call(Request::new("GET", "/metrics")).text();
    assert!(
        text.contains("itdnet_rejections_total{reason=\"overloaded\"} 1"),
        "{text}"
    );
    assert!(
        text.contains("itdnet_concurrency_waiting_requests 1"),
        "{text}"
    );

    // The batch ends (or runs past its deadline: it may still commit, uploads are
    // idempotent), and the waiter gets in.
    let r = holder.join().unwrap();
    assert!(r.status == 200 || r.status == 504, "{}", r.text());
    let r = waiting.join().unwrap();
    assert!(r.status == 200 || r.status == 504, "{}", r.text());

    // A body that stops coming, within the body's grace: the deadline answers 504.
    let stalled = service::start_query(server.addr, &key, 1600, &[0; 16]);
    let started = std::time::Instant::now();
    let r = service::read_response(&mut BufReader::new(stalled)).unwrap();
    r.assert_error(504, None);
    assert!(
        started.elapsed() < Duration::from_secs(5),
        "{:?}",
        started.elapsed()
    );
}

#[test]
fn itdnet_maps_describe_on_the_inference_thread_and_restore() {
    let models = service::tiny_model();
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), Some(&models), &[]);
    assert_eq!(
        server.call(Request::new("GET", "/readyz")).json()["models"],
        "tiny"
    );
    let key = create_key(&server.data, "mapper", "write");
    let r = server.call(
        Request::new("POST", "/v1/maps")
            .key(&key)
            .body(JSON, r#"{"id":"itd"}"#),
    );
    assert_eq!(r.status, 201, "{}", r.text());
    assert_eq!(r.json()["descriptor"], "itdnet");
    assert_eq!(r.json()["dim"], 16);

    let scans = upload_three_real_scans(&server, &key, "itd");
    // Re-sent one at a time, the descriptors come out of other batches: still unchanged.
    let r = server.call(
        Request::new(
            "POST",
            "/v1/maps/itd/scans?frame_id=r1&pose=1,0,0,10,0,1,0,0,0,0,1,0",
        )
        .key(&key)
        .body(OCTET, scans[1].clone()),
    );
    assert_eq!(
        r.json(),
        json!({"added": 0, "unchanged": 1}),
        "{}",
        r.text()
    );

    // Without restoration the query's descriptor is the map's: distance ~0.
    let query = |params: &str, body: &[u8]| {
        server.call(
            Request::new("POST", &format!("/v1/maps/itd/query?{params}"))
                .key(&key)
                .body(OCTET, body.to_vec()),
        )
    };
    let r = query("restore=never&k=3", &scans[1]);
    let answer = r.json();
    assert_eq!(answer["places"][0]["frame_id"], "r1", "{answer}");
    assert!(
        answer["places"][0]["distance"].as_f64().unwrap() < 1e-2,
        "{answer}"
    );
    assert_eq!(answer["restored"], false);
    assert!(answer["timings_ms"].get("ldr").is_none(), "{answer}");
    for stage in ["decode", "project", "lpr", "search"] {
        assert!(answer["timings_ms"][stage].as_f64().is_some(), "{answer}");
    }
    assert_eq!(answer["threshold"], 0.5);

    // auto answers a scan the map holds as it came; always restores, and says so.
    let answer = query("", &scans[2]).json();
    assert_eq!(
        (answer["restored"].clone(), answer["match"].clone()),
        (json!(false), json!(true)),
        "{answer}"
    );
    let answer = query("restore=always", &scans[2]).json();
    assert_eq!(answer["restored"], true, "{answer}");
    assert!(
        answer["timings_ms"]["ldr"].as_f64().unwrap() > 0.0,
        "{answer}"
    );
    assert_eq!(answer["places"].as_array().unwrap().len(), 3);
    query("descriptor=scancontext", &scans[2]).assert_error(422, Some("descriptor"));
    // A scan the projection keeps nothing of (here in millimetres) is refused, not described
    // as the one empty image every such scan would be.
    let millimetres: Vec<u8> = (scans[2].chunks_exact(4).enumerate())
        .map(|(i, b)| f32::from_le_bytes(b.try_into().unwrap()) * if i % 4 < 3 { 1e3 } else { 1.0 })
        .flat_map(f32::to_le_bytes)
        .collect();
    let refused = query("restore=never", &millimetres).assert_error(422, Some("body"));
    assert!(
        refused["message"].as_str().unwrap().contains("in metres"),
        "{refused}"
    );

    // Scan Context with restore=always goes through the LDR too.
    create_map(&server, &key, "sc", "scancontext");
    let r = server.call(
        Request::new(
            "POST",
            "/v1/maps/sc/scans?frame_id=r0&pose=1,0,0,0,0,1,0,0,0,0,1,0",
        )
        .key(&key)
        .body(OCTET, scans[0].clone()),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    let r = server.call(
        Request::new("POST", "/v1/maps/sc/query?restore=always")
            .key(&key)
            .body(OCTET, scans[0].clone()),
    );
    let answer = r.json();
    assert_eq!(
        (
            answer["restored"].as_bool(),
            answer["places"][0]["frame_id"].as_str()
        ),
        (Some(true), Some("r0")),
        "{answer}"
    );

    let text = server.call(Request::new("GET", "/metrics")).text();
    for stage in ["ldr", "lpr", "project"] {
        assert!(
            text.contains(&format!(
                "itdnet_stage_duration_seconds_count{{stage=\"{stage}\"}}"
            )),
            "{text}"
        );
    }
    assert!(text.contains("itdnet_inference_batch_size_count"), "{text}");
}

#[test]
fn an_itdnet_sc_map_on_graphs_without_its_calibrated_threshold_is_refused_at_creation() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), Some(&service::tiny_model()), &[]);
    let key = create_key(&server.data, "mapper", "write");
    let r = server.call(
        Request::new("POST", "/v1/maps")
            .key(&key)
            .body(JSON, r#"{"id":"both","descriptor":"itdnet-sc"}"#),
    );
    r.assert_error(409, Some("descriptor"));
    assert!(r.text().contains("fusion_threshold"), "{}", r.text());
    let maps = server.call(Request::new("GET", "/v1/maps").key(&key));
    assert_eq!(maps.json()["maps"], json!([]), "{}", maps.text());
}

#[test]
fn itdnet_sc_maps_rank_by_both_descriptors_with_the_calibrated_threshold() {
    // The tiny graphs, with a fused threshold written into a copy of their manifest.
    let models = common::with_fusion_threshold(&service::tiny_model(), 0.25);
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), Some(models.path()), &[]);
    let key = create_key(&server.data, "mapper", "write");
    let r = server.call(
        Request::new("POST", "/v1/maps")
            .key(&key)
            .body(JSON, r#"{"id":"both","descriptor":"itdnet-sc"}"#),
    );
    assert_eq!(r.status, 201, "{}", r.text());
    assert_eq!(
        (r.json()["descriptor"].clone(), r.json()["dim"].clone()),
        (json!("itdnet-sc"), json!(16))
    );
    let scans = upload_three_real_scans(&server, &key, "both");
    for restore in ["never", "auto"] {
        let r = server.call(
            Request::new(
                "POST",
                &format!("/v1/maps/both/query?k=3&restore={restore}"),
            )
            .key(&key)
            .body(OCTET, scans[1].clone()),
        );
        let answer = r.json();
        assert_eq!(answer["descriptor"], "itdnet-sc", "{answer}");
        assert_eq!(answer["places"][0]["frame_id"], "r1", "{answer}");
        // Scan Context's half gives the yaw; its own scan is at distance ~0 unrestored.
        assert!(
            answer["places"][0]["yaw_deg"].as_f64().is_some(),
            "{answer}"
        );
        assert_eq!(
            (
                answer["threshold"].clone(),
                answer["threshold_precision"].clone()
            ),
            (json!(0.25), json!(0.95))
        );
        // The map's own scan matches as it came: auto does not restore it.
        assert_eq!(answer["restored"], false, "{answer}");
        for stage in ["decode", "describe", "project", "lpr", "search"] {
            assert!(
                answer["timings_ms"][stage].as_f64().is_some(),
                "{stage}: {answer}"
            );
        }
        if restore == "never" {
            assert!(
                answer["places"][0]["distance"].as_f64().unwrap() < 1e-2,
                "{answer}"
            );
            assert_eq!(answer["match"], true, "{answer}");
        }
    }
}

#[test]
fn first_start_map_is_itdnet_sc_with_calibrated_graphs_and_an_existing_map_keeps_its_own() {
    let twin = tempfile::tempdir().unwrap();
    let status = common::itdnet()
        .args([
            "simulate", "--world", "kitti", "--seq", "07", "--stride", "200", "--out",
        ])
        .arg(twin.path())
        .stderr(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    let seed = [
        "--seed-dataset",
        twin.path().to_str().unwrap(),
        "--seed-seq",
        "07",
    ];
    let starts = std::cell::Cell::new(0);
    let first_map = |data: &std::path::Path, models: &std::path::Path| {
        let server = Server::start(data, Some(models), &seed);
        starts.set(starts.get() + 1);
        let key = create_key(data, &format!("reader-{}", starts.get()), "read");
        let maps = server
            .call(Request::new("GET", "/v1/maps").key(&key))
            .json();
        (
            maps["maps"][0]["descriptor"].clone(),
            maps["maps"][0]["scans"].clone(),
        )
    };
    let calibrated = common::with_fusion_threshold(&service::tiny_model(), 0.25);
    let (old, new) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    // Graphs without the fused threshold make an itdnet map; calibrated ones an itdnet-sc map.
    let plain = first_map(&old.path().join("data"), &service::tiny_model());
    assert_eq!(plain, (json!("itdnet"), json!(6)));
    let fused = first_map(&new.path().join("data"), calibrated.path());
    assert_eq!(fused, (json!("itdnet-sc"), json!(6)));
    // A data folder whose map was made before keeps it as it is under the new graphs.
    assert_eq!(
        first_map(&old.path().join("data"), calibrated.path()),
        plain
    );
}

#[test]
fn sigterm_drains_in_flight_work_and_a_restart_reloads() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let server = Server::start(&data, None, &[]);
    let key = create_key(&data, "mapper", "write");
    create_map(&server, &key, "m", "scancontext");
    for place in 0..4 {
        upload(&server, &key, "m", &format!("f{place}"), scan(place));
    }
    // An upload in flight when SIGTERM comes: its body arrives after the signal.
    let body = scan(4);
    let head = format!(
        "POST /v1/maps/m/scans?frame_id=f4&pose={} HTTP/1.1\r\nhost: x\r\nauthorization: Bearer {key}\r\n\
         content-type: {OCTET}\r\ncontent-length: {}\r\nconnection: close\r\n\r\n",
        pose(4.0),
        body.len()
    );
    let mut stream = TcpStream::connect(server.addr).unwrap();
    stream.write_all(head.as_bytes()).unwrap();
    stream.write_all(&body[..100]).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    server.signal_term();
    std::thread::sleep(Duration::from_millis(300));
    stream.write_all(&body[100..]).unwrap();
    let r = service::read_response(&mut BufReader::new(stream)).unwrap();
    assert_eq!(
        r.json(),
        json!({"added": 1, "unchanged": 0}),
        "{}",
        r.text()
    );
    let status = server.wait();
    assert!(status.success(), "{status:?}");
    assert!(
        data.join("maps/snapshots/m.json").is_file(),
        "closing snapshots the map"
    );

    let server = Server::start(&data, None, &[]);
    assert_eq!(map_scans(&server, &key, "m"), 5);
    let r = server.call(
        Request::new("POST", "/v1/maps/m/query?k=1")
            .key(&key)
            .body(OCTET, scan(4)),
    );
    assert_eq!(r.json()["places"][0]["frame_id"], "f4");
}

/// Connections that send half a request's headers and then nothing.
fn half_sent_headers(server: &Server, count: usize) -> Vec<TcpStream> {
    (0..count)
        .map(|_| {
            let mut stream = TcpStream::connect(server.addr).unwrap();
            stream
                .write_all(b"POST /v1/maps/m/query HTTP/1.1\r\nhost: slow\r\n")
                .unwrap();
            stream
        })
        .collect()
}

#[test]
fn slow_headers_are_closed_after_the_header_timeout_and_sigterm_exits_within_the_grace() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(
        &dir.path().join("data"),
        None,
        &["--header-timeout-s", "1", "--grace-s", "2"],
    );
    let slow = half_sent_headers(&server, 20);
    // The process answers meanwhile.
    let health = server.call(Request::new("GET", "/healthz"));
    assert_eq!(health.status, 200);
    std::thread::sleep(Duration::from_millis(1500));
    for mut stream in slow {
        stream
            .set_read_timeout(Some(Duration::from_secs(5)))
            .unwrap();
        let mut rest = Vec::new();
        // Closed by the server: EOF (possibly after an error answer), never a timeout.
        let read = std::io::Read::read_to_end(&mut stream, &mut rest);
        assert!(
            !matches!(&read, Err(e) if e.kind() == std::io::ErrorKind::WouldBlock
                || e.kind() == std::io::ErrorKind::TimedOut),
            "a slow connection stayed open: {read:?}"
        );
    }

    // New slow clients do not hold a shutdown past its grace period.
    let _slow = half_sent_headers(&server, 20);
    let started = std::time::Instant::now();
    server.signal_term();
    let status = server.wait();
    assert!(status.success(), "{status:?}");
    assert!(
        started.elapsed() < Duration::from_secs(4),
        "exited after {:?}",
        started.elapsed()
    );
}

#[test]
fn a_body_that_trickles_in_is_cut_with_408_long_before_the_deadline() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(
        &dir.path().join("data"),
        None,
        &["--body-grace-s", "1", "--min-body-kb-s", "100"],
    );
    let key = create_key(&server.data, "mapper", "write");
    create_map(&server, &key, "m", "scancontext");
    let stream = service::start_query(server.addr, &key, 100_000, &[0; 1000]);
    let started = std::time::Instant::now();
    let r = service::read_response(&mut BufReader::new(stream)).unwrap();
    r.assert_error(408, Some("body"));
    assert_eq!(r.header("connection"), Some("close"));
    assert!(
        started.elapsed() < Duration::from_secs(10),
        "{:?}",
        started.elapsed()
    );
    // The slot it held is free again.
    let ok = server.call(
        Request::new("POST", "/v1/maps/m/query")
            .key(&key)
            .body(OCTET, scan(1)),
    );
    assert_eq!(ok.status, 200, "{}", ok.text());
}

#[test]
fn scans_are_listed_a_page_at_a_time_read_back_and_deleted_one_by_one() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), None, &[]);
    let key = create_key(&server.data, "mapper", "write");
    let reader = create_key(&server.data, "viewer", "read");
    create_map(&server, &key, "m", "scancontext");
    upload_three_real_scans(&server, &key, "m");

    let first = server.call(Request::new("GET", "/v1/maps/m/scans?limit=2").key(&reader));
    assert_eq!(first.status, 200, "{}", first.text());
    let first = first.json();
    let frames: Vec<_> = first["scans"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["frame_id"].clone())
        .collect();
    assert_eq!(frames, [json!("r0"), json!("r1")]);
    assert_eq!(first["scans"][1]["pose"][3], json!(10.0));
    let next = first["next"].as_i64().expect("a next page");
    let rest = server
        .call(Request::new("GET", &format!("/v1/maps/m/scans?limit=2&after={next}")).key(&reader))
        .json();
    assert_eq!(rest["scans"].as_array().unwrap().len(), 1);
    assert_eq!(rest["scans"][0]["frame_id"], "r2");
    assert!(rest.get("next").is_none(), "{rest}");
    assert_eq!(
        first["last"], first["next"],
        "a full page: last is the next page's after"
    );
    // The last page's cursor lists only what is added later: nothing yet.
    let last = rest["last"].as_i64().expect("a cursor on the last page");
    let later = server
        .call(Request::new("GET", &format!("/v1/maps/m/scans?after={last}")).key(&reader))
        .json();
    assert_eq!(later["scans"], json!([]));
    assert!(
        later.get("last").is_none() && later.get("next").is_none(),
        "{later}"
    );
    server
        .call(Request::new("GET", "/v1/maps/m/scans?limit=0").key(&reader))
        .assert_error(422, Some("limit"));

    let r = server.call(Request::new("GET", "/v1/maps/m/scans/r1").key(&reader));
    assert_eq!((r.status, r.json()["pose"][3].as_f64()), (200, Some(10.0)));
    server
        .call(Request::new("GET", "/v1/maps/m/scans/r9").key(&reader))
        .assert_error(404, Some("frame_id"));
    server
        .call(Request::new("DELETE", "/v1/maps/m/scans/r1").key(&reader))
        .assert_error(403, None);
    let r = server.call(Request::new("DELETE", "/v1/maps/m/scans/r1").key(&key));
    assert_eq!(r.status, 204, "{}", r.text());
    server
        .call(Request::new("DELETE", "/v1/maps/m/scans/r1").key(&key))
        .assert_error(404, Some("frame_id"));
    assert_eq!(map_scans(&server, &key, "m"), 2);
    let left = server
        .call(Request::new("GET", "/v1/maps/m/scans").key(&reader))
        .json();
    let frames: Vec<_> = left["scans"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["frame_id"].clone())
        .collect();
    assert_eq!(frames, [json!("r0"), json!("r2")]);
    // A frame id with a slash, sent percent-encoded.
    let r = upload(&server, &key, "m", "00%2F000005", scan(1));
    assert_eq!(r.status, 200, "{}", r.text());
    let r = server.call(Request::new("GET", "/v1/maps/m/scans/00%2F000005").key(&reader));
    assert_eq!(
        (r.status, r.json()["frame_id"].as_str()),
        (200, Some("00/000005"))
    );
}

#[test]
fn recent_queries_list_the_last_answers_with_their_nearest_place() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), None, &[]);
    let key = create_key(&server.data, "mapper", "write");
    create_map(&server, &key, "m", "scancontext");
    let scans = upload_three_real_scans(&server, &key, "m");
    for scan in [&scans[1], &scans[2]] {
        let r = server.call(
            Request::new("POST", "/v1/maps/m/query")
                .key(&key)
                .body(OCTET, scan.clone()),
        );
        assert_eq!(r.status, 200, "{}", r.text());
    }
    server
        .call(Request::new("GET", "/v1/queries/recent"))
        .assert_error(401, None);
    let recent = server.call(Request::new("GET", "/v1/queries/recent?map=m&limit=5").key(&key));
    assert_eq!(recent.status, 200, "{}", recent.text());
    let recent = recent.json();
    let answers = recent.as_array().unwrap();
    assert_eq!(answers.len(), 2);
    assert_eq!(
        (
            answers[0]["frame_id"].as_str(),
            answers[0]["match"].as_bool()
        ),
        (Some("r2"), Some(true))
    );
    assert_eq!(answers[0]["position"], json!([20.0, 0.0, 0.0]));
    assert_eq!(answers[1]["frame_id"], "r1");
    assert!(answers[0]["ms"].as_f64().unwrap() > 0.0);
    let other = server
        .call(Request::new("GET", "/v1/queries/recent?map=other").key(&key))
        .json();
    assert_eq!(other, json!([]));
}

#[test]
fn the_pages_and_every_asset_the_contract_names_are_served_with_their_types() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), None, &[]);
    for page in ["/ui", "/docs"] {
        let r = server.call(Request::new("GET", page));
        assert_eq!(r.status, 200, "{page}");
        assert_eq!(r.header("content-type"), Some("text/html; charset=utf-8"));
        assert!(
            r.header("content-security-policy")
                .unwrap()
                .contains("default-src 'self'")
        );
    }
    let spec: serde_json::Value = serde_yaml_ng::from_str(
        &std::fs::read_to_string(common::root().join("api/openapi.yaml")).unwrap(),
    )
    .unwrap();
    let assets = spec["paths"]["/assets/{path}"]["get"]["parameters"][0]["schema"]["enum"]
        .as_array()
        .unwrap();
    for asset in assets {
        let name = asset.as_str().unwrap();
        let r = server.call(Request::new("GET", &format!("/assets/{name}")));
        assert_eq!(r.status, 200, "{name}");
        let kind = if name.ends_with(".js") {
            "text/javascript"
        } else {
            "text/css"
        };
        assert_eq!(r.header("content-type"), Some(kind), "{name}");
    }
    // Each page loads only what is served.
    for page in ["web/ui.html", "web/docs.html"] {
        let html = std::fs::read_to_string(common::root().join(page)).unwrap();
        for (start, _) in html.match_indices("/assets/") {
            let name = &html[start + 8..][..html[start + 8..].find('"').unwrap()];
            assert!(
                assets.iter().any(|a| a == name),
                "{page} loads {name}, which the contract does not name"
            );
        }
    }
    server
        .call(Request::new("GET", "/assets/nothing.js"))
        .assert_error(404, None);
}

/// A `binary_compressed` PCD of `n` points at (5, 5, 5): LZF of the field-major floats as
/// one literal float, then back references that repeat it (264 bytes each, at most).
fn compressed_pcd_of_one_point(n: usize) -> Vec<u8> {
    let size = n * 12;
    let mut lzf = vec![3];
    lzf.extend_from_slice(&5.0f32.to_le_bytes());
    // Copies of 4 to 264 bytes (multiples of 4, as what is left always is), 4 bytes back.
    let mut left = size - 4;
    while left > 0 {
        let len = left.min(264);
        if len < 9 {
            lzf.extend([((len - 2) << 5) as u8, 3]);
        } else {
            lzf.extend([7 << 5, (len - 9) as u8, 3]);
        }
        left -= len;
    }
    let mut bytes = format!(
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\n\
         POINTS {n}\nDATA binary_compressed\n"
    )
    .into_bytes();
    bytes.extend(
        (lzf.len() as u32)
            .to_le_bytes()
            .iter()
            .chain(&(size as u32).to_le_bytes()),
    );
    bytes.extend(lzf);
    bytes
}

#[test]
fn a_map_that_keeps_its_scans_refuses_compressed_scans_that_inflate_past_the_upload_limit() {
    // 1 MiB uploads: at most 65,536 kept points, whatever the body's size (here 10 kB).
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), None, &["--max-upload-mib", "1"]);
    let key = create_key(&server.data, "mapper", "write");
    let pcd = compressed_pcd_of_one_point(70_000);
    assert!(pcd.len() < 16 << 10);
    for (map, keep, status) in [("plain", false, 200), ("kept", true, 413)] {
        let r = server.call(Request::new("POST", "/v1/maps").key(&key).body(
            JSON,
            json!({"id": map, "descriptor": "scancontext", "keep_scans": keep}).to_string(),
        ));
        assert_eq!(r.status, 201, "{}", r.text());
        let path = format!("/v1/maps/{map}/scans?frame_id=f0&pose={}", pose(0.0));
        let r = server.call(
            Request::new("POST", &path)
                .key(&key)
                .body("application/x-pcd", pcd.clone()),
        );
        assert_eq!(r.status, status, "{map}: {}", r.text());
    }
}

#[test]
fn a_map_of_other_graphs_is_refused_for_search_until_map_redescribe_describes_it_again() {
    let (tiny, shipped) = (service::tiny_model(), common::root().join("onnx"));
    let lpr_sha256 = |models: &std::path::Path| {
        let text = std::fs::read_to_string(models.join("manifest.json")).unwrap();
        serde_json::from_str::<serde_json::Value>(&text).unwrap()["graphs"]["lpr"]["sha256"].clone()
    };
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let server = Server::start(&data, Some(&tiny), &[]);
    let key = create_key(&data, "mapper", "write");
    let r = server.call(
        Request::new("POST", "/v1/maps")
            .key(&key)
            .body(JSON, r#"{"id":"itd","keep_scans":true}"#),
    );
    assert_eq!(r.status, 201, "{}", r.text());
    assert_eq!(
        (r.json()["graphs"].clone(), r.json()["keep_scans"].clone()),
        (lpr_sha256(&tiny), json!(true))
    );
    let scans = upload_three_real_scans(&server, &key, "itd");
    server.signal_term();
    assert!(server.wait().success());

    // The shipped graphs did not describe the map: listed by /readyz, refused for search.
    let query = |server: &Server| {
        server.call(
            Request::new("POST", "/v1/maps/itd/query?restore=never")
                .key(&key)
                .body(OCTET, scans[1].clone()),
        )
    };
    let server = Server::start(&data, Some(&shipped), &[]);
    let ready = server.call(Request::new("GET", "/readyz")).json();
    assert_eq!(
        ready["maps_of_other_graphs"],
        json!([{"id": "itd", "graphs": lpr_sha256(&tiny)}]),
        "{ready}"
    );
    let refused = query(&server).assert_error(409, None);
    assert!(
        refused["message"]
            .as_str()
            .unwrap()
            .contains("itdnet map redescribe"),
        "{refused}"
    );
    upload(&server, &key, "itd", "r3", scans[0].clone()).assert_error(409, None);
    server.signal_term();
    assert!(server.wait().success());
    let maps = data.join("maps");
    let output = common::itdnet()
        .arg("query")
        .arg("--map")
        .arg(&maps)
        .arg("--models")
        .arg(&shipped)
        .arg(&common::real_scans()[1].2)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        !output.status.success() && stderr.contains("itdnet map redescribe"),
        "{stderr}"
    );

    let output = common::itdnet()
        .args(["map", "redescribe", "--name", "itd", "--maps"])
        .arg(&maps)
        .arg("--models")
        .arg(&shipped)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(
        (
            report["described"].clone(),
            report["graphs_before"].clone(),
            report["graphs"].clone()
        ),
        (json!(3), lpr_sha256(&tiny), lpr_sha256(&shipped))
    );

    let server = Server::start(&data, Some(&shipped), &[]);
    let ready = server.call(Request::new("GET", "/readyz")).json();
    assert!(ready.get("maps_of_other_graphs").is_none(), "{ready}");
    let answer = query(&server).json();
    assert_eq!(
        (
            answer["places"][0]["frame_id"].clone(),
            answer["match"].clone()
        ),
        (json!("r1"), json!(true)),
        "{answer}"
    );
    let map = server
        .call(Request::new("GET", "/v1/maps/itd").key(&key))
        .json();
    assert_eq!(
        (map["graphs"].clone(), map["scans"].clone()),
        (lpr_sha256(&shipped), json!(3))
    );
}

#[test]
fn an_os1_map_answers_eight_bit_scans_and_an_hdl64_map_refuses_them_unless_told_to_rescale() {
    let twin = tempfile::tempdir().unwrap();
    let status = common::itdnet()
        .args([
            "simulate", "--world", "kitti", "--seq", "07", "--stride", "200",
        ])
        .args(["--sensor", "os1-64", "--out"])
        .arg(twin.path())
        .stderr(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    let mut paths: Vec<_> = std::fs::read_dir(twin.path().join("sequences/07/velodyne"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    paths.sort();
    let scans: Vec<Vec<u8>> = paths.iter().map(|p| std::fs::read(p).unwrap()).collect();
    let eight_bit = scans[1]
        .chunks_exact(16)
        .map(|p| f32::from_le_bytes(p[12..16].try_into().unwrap()))
        .fold(0.0f32, f32::max);
    assert!(
        eight_bit > 1.0,
        "the twin's os1-64 intensities are 8-bit: {eight_bit}"
    );

    let dir = tempfile::tempdir().unwrap();
    let models = common::root().join("onnx");
    let server = Server::start(&dir.path().join("data"), Some(&models), &[]);
    let key = create_key(&server.data, "mapper", "write");
    let r = server.call(
        Request::new("POST", "/v1/maps")
            .key(&key)
            .body(JSON, r#"{"id":"ouster","sensor":"os1-64"}"#),
    );
    assert_eq!(
        (
            r.status,
            r.json()["sensor"].clone(),
            r.json()["intensity_scale"].clone()
        ),
        (201, json!("os1-64"), json!(255.0)),
        "{}",
        r.text()
    );
    let manifest: Vec<_> = (0..scans.len())
        .map(|i| json!({"frame_id": format!("o{i}"), "pose": [1,0,0,10*i,0,1,0,0,0,0,1,0]}))
        .collect();
    let (ct, body) = multipart(&json!(manifest), &scans);
    let r = server.call(
        Request::new("POST", "/v1/maps/ouster/batches")
            .key(&key)
            .body(&ct, body),
    );
    assert_eq!(r.json()["added"], scans.len(), "{}", r.text());
    create_map(&server, &key, "kitti", "itdnet");
    upload_three_real_scans(&server, &key, "kitti");

    let query = |map: &str, params: &str| {
        server.call(
            Request::new("POST", &format!("/v1/maps/{map}/query?{params}"))
                .key(&key)
                .body(OCTET, scans[1].clone()),
        )
    };
    let answer = query("ouster", "").json();
    assert_eq!(
        (
            answer["places"][0]["frame_id"].clone(),
            answer["match"].clone()
        ),
        (json!("o1"), json!(true)),
        "{answer}"
    );
    assert_eq!(
        answer["scan"],
        json!({"sensor": "os1-64", "intensity_scale": 255.0, "rescaled": false})
    );
    // The hdl64 map's scans are reflectance in [0, 1]: 8-bit values are refused, not
    // clamped; another sensor is refused; a stated scale is rescaled, and the answer says so.
    let refused = query("kitti", "").assert_error(422, Some("intensity_scale"));
    assert!(
        refused["message"]
            .as_str()
            .unwrap()
            .contains("intensity_scale = 255"),
        "{refused}"
    );
    query("kitti", "sensor=os1-64").assert_error(422, Some("sensor"));
    query("kitti", "sensor=hdl32").assert_error(422, Some("sensor"));
    let r = query("kitti", "intensity_scale=255");
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(
        r.json()["scan"],
        json!({"sensor": "hdl64", "intensity_scale": 255.0, "rescaled": true})
    );
}

/// A KITTI scan's bytes with every point turned by `degrees` about z, counter-clockwise.
fn turned(scan: &[u8], degrees: f32) -> Vec<u8> {
    let (sin, cos) = degrees.to_radians().sin_cos();
    scan.chunks_exact(16)
        .flat_map(|p| {
            let f = |i: usize| f32::from_le_bytes(p[4 * i..4 * i + 4].try_into().unwrap());
            let (x, y) = (f(0), f(1));
            [cos * x - sin * y, sin * x + cos * y, f(2), f(3)]
        })
        .flat_map(f32::to_le_bytes)
        .collect()
}

#[test]
fn a_turned_scan_finds_its_place_with_the_turn_as_yaw_for_both_descriptors() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(
        &dir.path().join("data"),
        Some(&common::root().join("onnx")),
        &[],
    );
    let key = create_key(&server.data, "mapper", "write");
    // The shipped graphs' grid has 64 sectors (5.625 deg), Scan Context 60 (6 deg): a turn
    // is told to within one sector of either.
    for (map, sector) in [("learned", 5.625), ("sc", 6.0)] {
        create_map(
            &server,
            &key,
            map,
            if map == "sc" { "scancontext" } else { "itdnet" },
        );
        let scans = upload_three_real_scans(&server, &key, map);
        for degrees in [45.0f32, -90.0, 135.0] {
            let answer = server
                .call(
                    Request::new("POST", &format!("/v1/maps/{map}/query?restore=never"))
                        .key(&key)
                        .body(OCTET, turned(&scans[1], degrees)),
                )
                .json();
            let top = &answer["places"][0];
            assert_eq!(top["frame_id"], "r1", "{map} {degrees}: {answer}");
            let yaw = top["yaw_deg"].as_f64().expect("a yaw") as f32;
            assert!(
                (yaw - degrees).abs() <= sector,
                "{map} {degrees}: yaw {yaw}"
            );
        }
    }
}
