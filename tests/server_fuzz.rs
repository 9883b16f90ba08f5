//! API fuzzing from the contract: requests generated from `api/openapi.yaml` (every
//! operation, its parameters and bodies by their schemas, then mutated: values out of
//! range, wrong types, unknown fields, random bytes, missing or wrong keys) sent to the
//! real server. Properties: no 5xx, every status is one the spec declares for the
//! operation, every error is the JSON error shape, every JSON success matches its
//! schema. proptest drives the generator's choices, so a failure shrinks to a simple
//! request. schemathesis checks the same contract from outside (scripts/contract.sh).

mod common;

use common::service::{self, Request, Server, create_key, multipart};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestCaseError, TestRunner};
use serde_json::{Value, json};

/// The contract as JSON.
fn spec() -> Value {
    let text = std::fs::read_to_string(common::root().join("api/openapi.yaml")).unwrap();
    serde_yaml_ng::from_str(&text).unwrap()
}

/// `#/components/...` references resolved.
fn resolve<'a>(spec: &'a Value, v: &'a Value) -> &'a Value {
    match v.get("$ref").and_then(Value::as_str) {
        Some(r) => {
            let mut node = spec;
            for part in r.trim_start_matches("#/").split('/') {
                node = &node[part];
            }
            resolve(spec, node)
        }
        None => v,
    }
}

/// The generator's source of choices: proptest's values, then a mix of them.
struct Choices {
    values: Vec<u64>,
    next: usize,
    /// Whether this request may be flawed; the others are valid by the schemas, so
    /// that the fuzzing also reaches past the refusals.
    flawed: bool,
}

impl Choices {
    fn u64(&mut self) -> u64 {
        let i = self.next;
        self.next += 1;
        let v = self.values[i % self.values.len()];
        v ^ (i as u64 / self.values.len() as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.u64() % n.max(1) as u64) as usize
    }
    /// True one time in `n`; proptest shrinks towards 0, i.e. towards "true" never.
    fn one_in(&mut self, n: u64) -> bool {
        self.u64() % n == n - 1
    }
    /// A flaw, one time in `n`, in a request that may have one.
    fn flaw(&mut self, n: u64) -> bool {
        self.flawed && self.one_in(n)
    }
}

const MAPS: [&str; 2] = ["fz", "sc"];

/// A value for `schema`, mostly valid, sometimes not.
fn value(spec: &Value, schema: &Value, c: &mut Choices, depth: usize) -> Value {
    let schema = resolve(spec, schema);
    if c.flaw(12) {
        // The wrong type.
        return [
            json!(null),
            json!(-1),
            json!("x"),
            json!([1]),
            json!({"a": 1}),
            json!(1e308),
        ][c.below(6)]
        .clone();
    }
    if let Some(branches) = schema["oneOf"].as_array() {
        return value(spec, &branches[c.below(branches.len())], c, depth);
    }
    if let Some(constant) = schema.get("const") {
        return constant.clone();
    }
    if let Some(items) = schema["prefixItems"].as_array() {
        return json!(
            items
                .iter()
                .map(|item| value(spec, item, c, depth + 1))
                .collect::<Vec<_>>()
        );
    }
    if let Some(options) = schema["enum"].as_array() {
        return match c.flaw(6) {
            true => json!("bogus"),
            false => options[c.below(options.len())].clone(),
        };
    }
    if let Some(examples) = schema["examples"].as_array()
        && !c.one_in(3)
    {
        return examples[c.below(examples.len())].clone();
    }
    match schema["type"].as_str().unwrap_or("") {
        "integer" => {
            // In i128, so that the bounds of an i64 or u64 range do not overflow.
            let bound = |key: &str| {
                let v = &schema[key];
                v.as_i64().map(i128::from).or(v.as_u64().map(i128::from))
            };
            let min = bound("minimum").unwrap_or(-5);
            let max = bound("maximum").unwrap_or(min + 10);
            let v = match c.below(4) {
                0 if c.flawed => min - 1 - c.below(3) as i128,
                1 if c.flawed => max + 1,
                _ => min + (c.u64() as i128) % (max - min + 1),
            };
            i64::try_from(v)
                .map(Value::from)
                .or_else(|_| u64::try_from(v).map(Value::from))
                .unwrap_or_else(|_| json!(v as f64))
        }
        "number" => {
            let values = [0.0, 1.5, -3.25, 1e300, 42.0];
            // A valid request keeps above a declared bound; a flawed one need not.
            let above = schema["exclusiveMinimum"].as_f64();
            let allowed: Vec<f64> = values
                .into_iter()
                .filter(|v| c.flawed || above.is_none_or(|m| *v > m))
                .collect();
            json!(allowed[c.below(allowed.len())])
        }
        "boolean" => json!(c.one_in(2)),
        "string" => {
            if schema["pattern"].is_string() && !c.flaw(4) {
                // A map id: one that exists, or a new one.
                return match c.below(4) {
                    i @ 0..2 => json!(MAPS[i]),
                    _ => json!(format!("n{}", c.below(1000))),
                };
            }
            let len = c.below(schema["maxLength"].as_u64().unwrap_or(12) as usize + 3);
            let alphabet: Vec<char> = "ab09_-. /%é\u{0}\"".chars().collect();
            json!(
                (0..len)
                    .map(|_| alphabet[c.below(alphabet.len())])
                    .collect::<String>()
            )
        }
        "array" if depth < 3 => {
            let min = schema["minItems"].as_u64().unwrap_or(0) as usize;
            let max = schema["maxItems"].as_u64().unwrap_or(3) as usize;
            let n = match c.flaw(5) {
                true => c.below(max + 3),
                false => min + c.below(max - min + 1),
            };
            json!(
                (0..n)
                    .map(|_| value(spec, &schema["items"], c, depth + 1))
                    .collect::<Vec<_>>()
            )
        }
        "object" if depth < 3 => {
            let required: Vec<&str> = schema["required"]
                .as_array()
                .map(|r| r.iter().filter_map(Value::as_str).collect())
                .unwrap_or_default();
            let mut object = serde_json::Map::new();
            if let Some(props) = schema["properties"].as_object() {
                for (name, prop) in props {
                    let wanted = match required.contains(&name.as_str()) {
                        true => !c.flaw(8),
                        false => c.one_in(2),
                    };
                    if wanted {
                        object.insert(name.clone(), value(spec, prop, c, depth + 1));
                    }
                }
            }
            if c.flaw(8) {
                object.insert("unknown".into(), json!(1));
            }
            Value::Object(object)
        }
        _ => json!("x"),
    }
}

/// A query or path parameter's text.
fn text(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        Value::Array(items) => items.iter().map(text).collect::<Vec<_>>().join(","),
        other => other.to_string(),
    }
}

fn encode(s: &str) -> String {
    form_urlencoded::byte_serialize(s.as_bytes()).collect()
}

/// One scan of the test places as rosbags serializes a PointCloud2 (one Python run).
static POINTCLOUD2: std::sync::LazyLock<Vec<u8>> =
    std::sync::LazyLock::new(|| common::pointcloud2_by_rosbags(&service::cloud(7), 1));

/// A body of `content_type` for `schema`.
fn body(spec: &Value, content_type: &str, schema: &Value, c: &mut Choices) -> (String, Vec<u8>) {
    let scan = |c: &mut Choices| match c.below(4) {
        0 if c.flawed => (0..c.below(200)).map(|_| c.u64() as u8).collect(),
        1 if c.flawed => {
            let mut bytes = service::scan(c.below(50) as u64);
            let at = c.below(bytes.len() / 4) * 4;
            bytes[at..at + 4]
                .copy_from_slice(&[f32::NAN, f32::INFINITY, 1e30][c.below(3)].to_le_bytes());
            bytes
        }
        _ => service::scan(c.below(50) as u64),
    };
    match content_type {
        "application/json" => {
            let v = value(spec, schema, c, 0);
            let mut bytes = v.to_string().into_bytes();
            if c.flaw(10) {
                bytes.truncate(c.below(bytes.len() + 1));
            }
            (content_type.into(), bytes)
        }
        "application/x-pcd" => {
            let cloud = service::cloud(c.below(50) as u64);
            let n = cloud.points.len();
            let declared = match c.flaw(4) {
                true => c.below(2 * n),
                false => n,
            };
            let mut pcd = format!(
                "VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n\
                 WIDTH {declared}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {declared}\nDATA ascii\n"
            );
            for p in &cloud.points {
                pcd.push_str(&format!("{} {} {} {}\n", p.x, p.y, p.z, p.intensity));
            }
            if c.flaw(4) {
                let cut = c.below(pcd.len());
                pcd.truncate(cut);
            }
            (content_type.into(), pcd.into_bytes())
        }
        // A valid request's scan is in the format its content type names.
        "application/x-npy" if !c.flawed => {
            let values = common::xyzi(&service::cloud(c.below(50) as u64));
            let npy = itdnet::npy::encode(&[values.len() / 4, 4], &values);
            (content_type.into(), npy)
        }
        "application/x-ply" if !c.flawed => {
            let cloud = service::cloud(c.below(50) as u64);
            let mut ply = format!(
                "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty float x\n\
                 property float y\nproperty float z\nproperty float intensity\nend_header\n",
                cloud.points.len()
            )
            .into_bytes();
            ply.extend(common::xyzi(&cloud).iter().flat_map(|v| v.to_le_bytes()));
            (content_type.into(), ply)
        }
        "application/x-ros2-pointcloud2" if !c.flawed => (content_type.into(), POINTCLOUD2.clone()),
        "application/x-boreas" if !c.flawed => (
            content_type.into(),
            common::boreas(&service::cloud(c.below(50) as u64)),
        ),
        "multipart/form-data" => {
            let mut manifest = value(spec, &schema["properties"]["manifest"], c, 0);
            // A valid batch has a part per manifest entry, each in the format its entry
            // names (the parts are KITTI records); a flawed one any number of any.
            let n = match (&mut manifest, c.flawed) {
                (Value::Array(entries), false) => {
                    for entry in entries.iter_mut().filter_map(Value::as_object_mut) {
                        entry.insert("format".into(), json!("kitti"));
                    }
                    entries.len()
                }
                _ => c.below(4),
            };
            let scans: Vec<Vec<u8>> = (0..n).map(|_| scan(c)).collect();
            multipart(&manifest, &scans)
        }
        _ => (content_type.into(), scan(c)),
    }
}

/// `bytes` in the Content-Encoding `encoding` (gzip, zstd; identity leaves them).
fn encoded(encoding: &str, bytes: Vec<u8>) -> Vec<u8> {
    match encoding {
        "gzip" => {
            use std::io::Write;
            let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
            gz.write_all(&bytes).unwrap();
            gz.finish().unwrap()
        }
        "zstd" => zstd::encode_all(&bytes[..], 1).unwrap(),
        _ => bytes,
    }
}

/// Whether `v` matches `schema` (the subset of JSON Schema the contract uses).
fn conforms(spec: &Value, schema: &Value, v: &Value) -> Result<(), String> {
    let schema = resolve(spec, schema);
    let fail = |why: &str| Err(format!("{why}: {v} against {schema}"));
    match schema["type"].as_str() {
        Some("object") => {
            let Some(object) = v.as_object() else {
                return fail("not an object");
            };
            for name in schema["required"].as_array().into_iter().flatten() {
                if !object.contains_key(name.as_str().unwrap_or("")) {
                    return fail(&format!("no {name}"));
                }
            }
            for (name, item) in object {
                if let Some(prop) = schema["properties"].get(name) {
                    conforms(spec, prop, item)?;
                } else if let Some(extra) = schema.get("additionalProperties")
                    && extra.is_object()
                {
                    conforms(spec, extra, item)?;
                }
            }
            Ok(())
        }
        Some("array") => {
            let Some(items) = v.as_array() else {
                return fail("not an array");
            };
            let n = items.len() as u64;
            if schema["minItems"].as_u64().is_some_and(|m| n < m)
                || schema["maxItems"].as_u64().is_some_and(|m| n > m)
            {
                return fail("length");
            }
            items
                .iter()
                .try_for_each(|item| conforms(spec, &schema["items"], item))
        }
        Some("string") if !v.is_string() => fail("not a string"),
        Some("integer") if !(v.is_i64() || v.is_u64()) => fail("not an integer"),
        Some("number") if !v.is_number() => fail("not a number"),
        Some("boolean") if !v.is_boolean() => fail("not a boolean"),
        _ => Ok(()),
    }
}

struct Operation {
    method: String,
    path: String,
    parameters: Vec<Value>,
    body: Vec<(String, Value)>,
    responses: serde_json::Map<String, Value>,
}

fn operations(spec: &Value) -> Vec<Operation> {
    let mut ops = Vec::new();
    for (path, item) in spec["paths"].as_object().unwrap() {
        let shared: Vec<Value> = item["parameters"].as_array().cloned().unwrap_or_default();
        for method in ["get", "post", "delete"] {
            let Some(op) = item.get(method) else { continue };
            let mut parameters: Vec<Value> =
                shared.iter().map(|p| resolve(spec, p).clone()).collect();
            for p in op["parameters"].as_array().into_iter().flatten() {
                parameters.push(resolve(spec, p).clone());
            }
            let body = op["requestBody"]["content"]
                .as_object()
                .map(|c| {
                    c.iter()
                        .map(|(t, m)| (t.clone(), m["schema"].clone()))
                        .collect()
                })
                .unwrap_or_default();
            ops.push(Operation {
                method: method.to_uppercase(),
                path: path.clone(),
                parameters,
                body,
                responses: op["responses"].as_object().unwrap().clone(),
            });
        }
    }
    ops
}

#[test]
fn requests_generated_from_the_contract_never_get_a_5xx_and_conform() {
    let spec = spec();
    let ops = operations(&spec);
    assert!(
        ops.len() >= 10,
        "every operation of the contract: {}",
        ops.len()
    );
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), None, &["--max-points", "20000"]);
    let writer = create_key(&server.data, "fuzz-writer", "write");
    let reader = create_key(&server.data, "fuzz-reader", "read");
    let ensure_maps = || {
        for id in MAPS {
            let r = server.call(Request::new("POST", "/v1/maps").key(&writer).body(
                "application/json",
                json!({"id": id, "descriptor": "scancontext"}).to_string(),
            ));
            assert!(r.status == 201 || r.status == 409, "{}", r.text());
        }
    };
    let statuses =
        std::cell::RefCell::new(std::collections::BTreeMap::<(String, u16), usize>::new());
    let mut runner = TestRunner::new(Config {
        cases: 6000,
        failure_persistence: None,
        ..Config::default()
    });
    let result = runner.run(&prop::collection::vec(any::<u64>(), 48), |values| {
        let flawed = values[0] % 2 == 1;
        let mut c = Choices {
            values,
            next: 1,
            flawed,
        };
        let op = &ops[c.below(ops.len())];
        ensure_maps();
        if op.method == "POST" && (op.path.ends_with("/scans") || op.path.ends_with("/batches")) {
            // The contract's example frame id, free again, so that an upload under it can
            // succeed (the frame-id operations below upload it; a second upload is a 409).
            for id in MAPS {
                server.call(
                    Request::new("DELETE", &format!("/v1/maps/{id}/scans/07%2F000000"))
                        .key(&writer),
                );
            }
        }
        if op.path.ends_with("/calibration") {
            // Six places driven past twice (sequences rv-a and rv-b, at the same poses), so
            // that a calibration can succeed: twelve scans with a revisit, at distance zero.
            let drive: Vec<Value> = ["rv-a", "rv-b"]
                .iter()
                .flat_map(|seq| {
                    (0..6).map(move |place| {
                        json!({"frame_id": format!("{seq}{place}"), "sequence": seq,
                               "pose": [1, 0, 0, 100 * place, 0, 1, 0, 0, 0, 0, 1, 0]})
                    })
                })
                .collect();
            let scans: Vec<Vec<u8>> = (0..12).map(|i| service::scan(i % 6)).collect();
            let (content_type, body) = multipart(&json!(drive), &scans);
            for id in MAPS {
                server.call(
                    Request::new("POST", &format!("/v1/maps/{id}/batches"))
                        .key(&writer)
                        .body(&content_type, body.clone()),
                );
            }
        }
        if op.path.contains("{frame_id}") {
            // The scan the contract's example names, so that reading or deleting it can succeed;
            // its answer is not checked (a fuzzed upload may hold that frame id with other
            // contents, a 409): the end of the test checks that some did succeed.
            for id in MAPS {
                let path = format!(
                    "/v1/maps/{id}/scans?frame_id=07%2F000000&pose=1,0,0,0,0,1,0,0,0,0,1,0"
                );
                server.call(
                    Request::new("POST", &path)
                        .key(&writer)
                        .body("application/octet-stream", service::scan(0)),
                );
            }
        }
        let mut path = op.path.clone();
        let (mut query, mut headers) = (Vec::new(), Vec::new());
        for p in &op.parameters {
            let v = text(&value(&spec, &p["schema"], &mut c, 0));
            let name = p["name"].as_str().unwrap();
            match p["in"].as_str() {
                Some("path") => path = path.replace(&format!("{{{name}}}"), &encode(&v)),
                // A valid request names most parameters; a flawed one any half of them.
                _ if c.below(4) >= if c.flawed { 2 } else { 3 } => {}
                Some("header") => headers.push((name, v)),
                _ => query.push(format!("{name}={}", encode(&v))),
            }
        }
        if c.flaw(10) {
            query.push("undeclared=1".into());
        }
        if !query.is_empty() {
            path = format!("{path}?{}", query.join("&"));
        }
        let mut request = Request::new(&op.method, &path);
        request = match c.below(6) {
            0 if c.flawed => request,
            1 if c.flawed => request.key(&reader),
            2 if c.flawed => request.header("authorization", "Bearer itd_forged"),
            _ => request.key(&writer),
        };
        if !op.body.is_empty() {
            let (t, schema) = &op.body[c.below(op.body.len())];
            let (mut content_type, mut bytes) = body(&spec, t, schema, &mut c);
            if c.flaw(12) {
                content_type = "text/csv".into();
            }
            // A valid request's body is encoded as its Content-Encoding says.
            if !c.flawed
                && let Some((_, encoding)) = headers.iter().find(|(n, _)| *n == "Content-Encoding")
            {
                bytes = encoded(encoding, bytes);
            }
            request = request.body(&content_type, bytes);
        }
        for (name, v) in headers {
            request = request.header(name, v);
        }
        let r = server
            .send(&request)
            .map_err(|e| TestCaseError::fail(format!("{path}: {e}")))?;
        *statuses
            .borrow_mut()
            .entry((format!("{} {}", op.method, op.path), r.status))
            .or_default() += 1;
        let shown = format!("{} {path} -> {} {}", op.method, r.status, r.text());
        prop_assert!(r.status < 500, "a server fault: {shown}");
        let declared = op.responses.get(&r.status.to_string());
        prop_assert!(
            declared.is_some(),
            "a status the contract does not declare: {shown}"
        );
        if r.status >= 400 {
            let body: Value = serde_json::from_slice(&r.body)
                .map_err(|e| TestCaseError::fail(format!("{e}: {shown}")))?;
            prop_assert!(
                body["code"].is_string() && body["message"].is_string(),
                "{shown}"
            );
        } else if let Some(schema) = declared
            .map(|d| resolve(&spec, d))
            .and_then(|d| d["content"]["application/json"]["schema"].as_object())
        {
            let body: Value = serde_json::from_slice(&r.body)
                .map_err(|e| TestCaseError::fail(format!("{e}: {shown}")))?;
            conforms(&spec, &Value::Object(schema.clone()), &body)
                .map_err(|e| TestCaseError::fail(format!("{e}: {shown}")))?;
        }
        Ok(())
    });
    if let Err(e) = result {
        panic!("{e}");
    }
    eprintln!("statuses by operation: {:?}", statuses.borrow());
    // The fuzzing reached past the refusals: some of every operation succeeded.
    for op in &ops {
        let name = format!("{} {}", op.method, op.path);
        let ok = statuses
            .borrow()
            .iter()
            .any(|((n, s), _)| *n == name && (200..300).contains(s));
        assert!(ok, "no success for {name}: {:?}", statuses.borrow());
    }
}

#[test]
fn every_operation_has_a_unique_operation_id_and_a_declared_tag() {
    // Generated clients name their methods and group them by these.
    let spec = spec();
    let declared: Vec<&str> = spec["tags"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["name"].as_str().unwrap())
        .collect();
    let mut ids = Vec::new();
    for (path, item) in spec["paths"].as_object().unwrap() {
        for (method, operation) in item.as_object().unwrap() {
            if method == "parameters" {
                continue;
            }
            let id = operation["operationId"].as_str();
            assert!(id.is_some(), "{method} {path} has no operationId");
            ids.push(id.unwrap().to_owned());
            let tags = operation["tags"]
                .as_array()
                .map(Vec::as_slice)
                .unwrap_or(&[]);
            assert!(
                !tags.is_empty() && tags.iter().all(|t| declared.contains(&t.as_str().unwrap())),
                "{method} {path}: tags {tags:?}, declared {declared:?}"
            );
        }
    }
    let count = ids.len();
    ids.sort();
    ids.dedup();
    assert_eq!(ids.len(), count, "operationIds repeat");
}
