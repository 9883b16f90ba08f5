//! The evaluator: its metrics equal `training/itdnet_training/metrics.py`'s on the same
//! descriptors (parity, 1e-6), and `itdnet eval` runs end to end on the tiny twin
//! (`simulate --tiny`, `weather-twin --tiny`, a `tiny` export) writing the table, the
//! figures and descriptors that the Python evaluator scores alike. The ITDNet descriptor
//! also builds and queries a map through the command line.

mod common;

use std::path::Path;
use std::process::Command;

use itdnet::eval::metrics::{self, Protocol};
use itdnet::eval::ssim;
use itdnet::lidar::projection::RangeImage;
use itdnet::npy;
use nalgebra::Vector3;
use serde_json::Value;

/// Scores `.npy` files in `dir` with the Python evaluator: place recognition on
/// database.npy / queries.npy with their positions (and frames, with `exclude_recent`),
/// FSS of queries against query_clean.npy when present, SSIM of images_a / images_b when
/// present. Prints one JSON object.
const PYTHON: &str = r#"
import json, math, sys
from pathlib import Path
import numpy as np
from itdnet_training import metrics

d = Path(sys.argv[1]); radius = float(sys.argv[2]); recent = sys.argv[3]
load = lambda n: np.load(d / n)
q, db = load("queries.npy"), load("database.npy")
qp = load("query_positions.npy").astype(np.float64)
dp = load("database_positions.npy").astype(np.float64)
if recent == "none":
    eligible, truth = metrics.protocol(qp, dp, radius)
else:
    frames = load("database_frames.npy").astype(np.int64)
    eligible, truth = metrics.protocol(qp, dp, radius, exclude_recent=int(recent), frames=frames)
out = metrics.place_recognition(q, db, eligible, truth)
if (d / "query_clean.npy").exists():
    out["fss"] = metrics.fss(q, load("query_clean.npy"))
if (d / "images_a.npy").exists():
    out["ssim"] = metrics.ssim(load("images_a.npy"), load("images_b.npy"))
clean = lambda v: None if isinstance(v, float) and not math.isfinite(v) else v
out = {k: ([clean(x) for x in v] if isinstance(v, list) else clean(v)) for k, v in out.items()}
print(json.dumps(out))
"#;

fn python_scores(dir: &Path, radius: f64, exclude_recent: Option<u32>) -> Value {
    let output = Command::new(common::python())
        .args(["-c", PYTHON])
        .arg(dir)
        .arg(radius.to_string())
        .arg(exclude_recent.map_or("none".into(), |r| r.to_string()))
        .current_dir(common::root().join("training"))
        .output()
        .expect("run .venv/bin/python (make venv)");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).unwrap()
}

fn close(rust: f64, python: &Value, what: &str) {
    match python.as_f64() {
        Some(p) => assert!((rust - p).abs() <= 1e-6, "{what}: Rust {rust}, Python {p}"),
        None => assert!(
            rust.is_nan() || rust.is_infinite(),
            "{what}: Rust {rust}, Python null"
        ),
    }
}

fn rows(data: &[f32], dim: usize) -> Vec<Vec<f32>> {
    data.chunks_exact(dim).map(<[f32]>::to_vec).collect()
}

/// A loop driven twice: 120 frames around a 200 m circle, then 60 more over its first
/// half, so frames 120-179 revisit frames 0-59 (positions off by up to 3 m). Descriptors:
/// a place's vector, plus noise that makes some revisits fail.
#[test]
fn metrics_equal_the_python_evaluator_on_the_same_descriptors() {
    let dir = tempfile::tempdir().unwrap();
    let (n, dim) = (180usize, 32usize);
    let places = common::unit_vectors(120, dim, 1);
    let noise = common::unit_vectors(n, dim, 2);
    let mut descriptors = Vec::with_capacity(n * dim);
    let mut positions = Vec::with_capacity(n);
    for i in 0..n {
        let place = i % 120;
        let angle = place as f64 / 120.0 * std::f64::consts::TAU;
        let offset = if i >= 120 { (i % 7) as f64 * 0.5 } else { 0.0 };
        positions.push(Vector3::new(
            (200.0 / std::f64::consts::TAU + offset) * angle.cos(),
            (200.0 / std::f64::consts::TAU) * angle.sin(),
            0.0,
        ));
        let weight = 0.3 + 0.1 * (i % 9) as f32;
        for k in 0..dim {
            descriptors.push(places[place * dim + k] + weight * noise[i * dim + k]);
        }
    }
    // Positions as f32 on both sides: the .npy files hold f32.
    let positions: Vec<Vector3<f64>> = positions
        .iter()
        .map(|p| p.map(|v| f64::from(v as f32)))
        .collect();
    let frames: Vec<u32> = (0..n as u32).map(|i| i * 2).collect();
    let flat = |p: &[Vector3<f64>]| {
        p.iter()
            .flat_map(|v| [v.x as f32, v.y as f32, v.z as f32])
            .collect::<Vec<_>>()
    };
    npy::write(&dir.path().join("queries.npy"), &[n, dim], &descriptors).unwrap();
    npy::write(&dir.path().join("database.npy"), &[n, dim], &descriptors).unwrap();
    npy::write(
        &dir.path().join("query_positions.npy"),
        &[n, 3],
        &flat(&positions),
    )
    .unwrap();
    npy::write(
        &dir.path().join("database_positions.npy"),
        &[n, 3],
        &flat(&positions),
    )
    .unwrap();
    let frames_f: Vec<f32> = frames.iter().map(|&f| f as f32).collect();
    npy::write(&dir.path().join("database_frames.npy"), &[n], &frames_f).unwrap();
    // FSS against shifted twins, SSIM of two 2 x 16 x 40 images per scan for 3 scans.
    let twins: Vec<f32> = descriptors
        .iter()
        .enumerate()
        .map(|(i, v)| v + 0.05 * noise[(i + 5) % (n * dim)])
        .collect();
    npy::write(&dir.path().join("query_clean.npy"), &[n, dim], &twins).unwrap();
    let (h, w) = (16, 40);
    let image = |seed: u64| -> Vec<f32> {
        common::unit_vectors(3 * 2 * h, w, seed)
            .iter()
            .map(|v| (v * 3.0).clamp(-1.0, 1.0))
            .collect()
    };
    let (a, b) = (image(3), image(4));
    let b: Vec<f32> = a.iter().zip(&b).map(|(x, y)| 0.7 * x + 0.3 * y).collect();
    npy::write(&dir.path().join("images_a.npy"), &[3, 2, h, w], &a).unwrap();
    npy::write(&dir.path().join("images_b.npy"), &[3, 2, h, w], &b).unwrap();

    let python = python_scores(dir.path(), 5.0, Some(50));
    let protocol = Protocol::new(&positions, &positions, 5.0, Some((50, &frames)));
    let (q, db) = (rows(&descriptors, dim), rows(&descriptors, dim));
    let ranking = metrics::rank(&q, &db, &protocol, metrics::depth(n, 20));
    let m = metrics::place_recognition(&ranking, &protocol, 20);
    assert!(
        m.queries_counted > 30,
        "the loop has revisits: {}",
        m.queries_counted
    );
    assert!(
        m.recall_1 > 0.0 && m.recall_1 < 1.0,
        "some revisits fail, some not: {}",
        m.recall_1
    );
    assert_eq!(
        python["queries_counted"].as_u64(),
        Some(m.queries_counted as u64)
    );
    assert_eq!(
        python["queries_searched"].as_u64(),
        Some(m.queries_searched as u64)
    );
    close(m.recall_1, &python["recall@1"], "R@1");
    close(m.recall_5, &python["recall@5"], "R@5");
    close(m.recall_1_percent, &python["recall@1%"], "R@1%");
    close(m.f1max, &python["f1max"], "F1max");
    close(m.threshold, &python["threshold"], "F1max threshold");
    for (i, r) in m.recall_curve.iter().enumerate() {
        close(*r, &python["recall_curve"][i], &format!("R@{}", i + 1));
    }
    close(metrics::fss(&q, &rows(&twins, dim)), &python["fss"], "FSS");
    let mut sum = ssim::SsimSum::default();
    for (x, y) in a.chunks_exact(2 * h * w).zip(b.chunks_exact(2 * h * w)) {
        let img = |d: &[f32]| RangeImage {
            height: h,
            width: w,
            data: d.to_vec(),
        };
        sum.add(ssim::ssim(&img(x), &img(y)).unwrap());
    }
    close(sum.mean(), &python["ssim"], "SSIM");
}

fn run(command: &mut Command) -> String {
    let output = command.output().unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8(output.stdout).unwrap()
}

#[test]
fn eval_runs_on_the_tiny_twin_and_agrees_with_python() {
    let dir = tempfile::tempdir().unwrap();
    let (sim, twin, models) = (
        dir.path().join("sim"),
        dir.path().join("twin"),
        dir.path().join("onnx"),
    );
    run(common::itdnet()
        .args(["simulate", "--tiny", "--seq", "00", "--out"])
        .arg(&sim));
    run(common::itdnet()
        .args(["weather-twin", "--tiny", "--split", "test", "--out"])
        .arg(&twin)
        .arg(&sim));
    let status = Command::new(common::python())
        .args([
            "-m",
            "itdnet_training.export",
            "--preset",
            "tiny",
            "--threshold",
            "0.5",
            "--runs",
            "1",
            "--out",
        ])
        .arg(&models)
        .current_dir(common::root().join("training"))
        .stdout(std::process::Stdio::null())
        .status()
        .expect("run .venv/bin/python (make venv)");
    assert!(status.success(), "the export failed");

    // Weather queries against their own clean scans (every query has a true match at
    // 0 m): the apollo protocol with the database run as query run.
    let eval = |out: &Path, extra: &[&str]| {
        run(common::itdnet()
            .args([
                "eval",
                "--protocol",
                "apollo",
                "--query-seq",
                "00",
                "--weather",
                "snow",
            ])
            .arg("--dataset")
            .arg(&sim)
            .arg("--weather-root")
            .arg(&twin)
            .arg("--models")
            .arg(&models)
            .arg("--out")
            .arg(out)
            .args(extra))
    };
    let union = dir.path().join("union");
    let table = eval(&union, &["--mode", "union"]);
    assert!(
        table.contains("| apollo | 00 | snow | union | itdnet |"),
        "{table}"
    );
    for file in [
        "results.json",
        "results.md",
        "recall_at_n.png",
        "precision_recall.png",
        "fss_matrix.png",
    ] {
        assert!(union.join(file).is_file(), "{file} missing");
    }
    let results: Value =
        serde_json::from_str(&std::fs::read_to_string(union.join("results.json")).unwrap())
            .unwrap();
    assert_eq!(results["queries"].as_u64(), Some(3));
    assert_eq!(results["place"]["queries_counted"].as_u64(), Some(3));
    let ssim = results["ssim"].as_f64().unwrap();
    assert!(ssim > 0.0 && ssim <= 1.0, "SSIM {ssim}");
    assert!(
        std::fs::read_to_string(union.join("results.md"))
            .unwrap()
            .contains("| R@1 |")
    );

    // The written descriptors through the Python evaluator give the same numbers.
    let python = python_scores(&union, 5.0, None);
    for key in ["recall@1", "recall@5", "recall@1%", "f1max"] {
        close(results["place"][key].as_f64().unwrap(), &python[key], key);
    }
    close(results["fss"].as_f64().unwrap(), &python["fss"], "FSS");

    // Direct (no restoration) on the CPU provider, and the KITTI protocol with its
    // exclusion shortened to fit three frames; Scan Context as the training-free row.
    let direct = dir.path().join("direct");
    eval(&direct, &["--mode", "direct", "--provider", "cpu"]);
    let results: Value =
        serde_json::from_str(&std::fs::read_to_string(direct.join("results.json")).unwrap())
            .unwrap();
    assert_eq!(results["config"]["providers"][1].as_str(), Some("cpu"));
    let kitti = dir.path().join("kitti");
    run(common::itdnet()
        .args([
            "eval",
            "--protocol",
            "kitti",
            "--seq",
            "00",
            "--weather",
            "fog",
            "--mode",
            "direct",
            "--descriptor",
            "scancontext",
            "--exclude-recent",
            "0",
            "--radius",
            "1000",
        ])
        .arg("--dataset")
        .arg(&sim)
        .arg("--weather-root")
        .arg(&twin)
        .arg("--out")
        .arg(&kitti));
    let results: Value =
        serde_json::from_str(&std::fs::read_to_string(kitti.join("results.json")).unwrap())
            .unwrap();
    // Frames 0, 1, 2: frame 0 has nothing earlier, frames 1 and 2 do.
    assert_eq!(results["place"]["queries_searched"].as_u64(), Some(2));
    assert!(
        results["ssim"].is_null(),
        "Scan Context has no images to compare"
    );
    let python = python_scores(&kitti, 1000.0, Some(0));
    close(
        results["place"]["recall@1"].as_f64().unwrap(),
        &python["recall@1"],
        "Scan Context R@1",
    );

    // The ITDNet descriptor builds a map and answers a query through the command line.
    let maps = dir.path().join("maps");
    let built: Value = serde_json::from_str(&run(common::itdnet()
        .args(["map", "build", "--seq", "00", "--descriptor", "itdnet"])
        .arg("--dataset")
        .arg(&sim)
        .arg("--models")
        .arg(&models)
        .arg("--out")
        .arg(&maps)))
    .unwrap();
    assert_eq!(built["added"].as_u64(), Some(5));
    let scan = sim.join("sequences/00/velodyne/000002.bin");
    let answer: Value = serde_json::from_str(&run(common::itdnet()
        .args(["query", "--restore", "never", "--k", "2"])
        .arg(&scan)
        .arg("--map")
        .arg(&maps)
        .arg("--models")
        .arg(&models)))
    .unwrap();
    assert_eq!(answer["descriptor"].as_str(), Some("itdnet"));
    assert_eq!(answer["places"][0]["frame"].as_u64(), Some(2), "{answer}");
    assert!(
        answer["places"][0]["distance"].as_f64().unwrap() < 1e-3,
        "{answer}"
    );
}

#[test]
fn clean_queries_with_a_weather_root_are_refused_before_anything_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let output = common::itdnet()
        .args(["eval", "--descriptor", "scancontext", "--weather", "clean"])
        .args(["--protocol", "kitti", "--seq", "00", "--dataset"])
        .arg(dir.path().join("nowhere"))
        .arg("--weather-root")
        .arg(dir.path().join("fog"))
        .arg("--out")
        .arg(dir.path().join("out"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(
        stderr.contains("--weather-root would not be read"),
        "{stderr}"
    );
}

#[test]
fn eval_refuses_a_scan_in_millimetres_or_above_the_graphs_intensity_scale_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    common::tiny_kitti(dir.path());
    let scan = dir.path().join("sequences/00/velodyne/000005.bin");
    let real = std::fs::read(&scan).unwrap();
    let eval = |change: &dyn Fn(usize, f32) -> f32| {
        let changed: Vec<u8> = (real.chunks_exact(4).enumerate())
            .map(|(i, b)| change(i % 4, f32::from_le_bytes(b.try_into().unwrap())))
            .flat_map(f32::to_le_bytes)
            .collect();
        std::fs::write(&scan, changed).unwrap();
        let output = common::itdnet()
            .args(["eval", "--descriptor", "itdnet", "--weather", "clean"])
            .args(["--protocol", "kitti", "--seq", "00", "--models"])
            .arg(common::root().join("onnx"))
            .arg("--dataset")
            .arg(dir.path())
            .arg("--out")
            .arg(dir.path().join("out"))
            .output()
            .unwrap();
        assert!(!output.status.success());
        String::from_utf8_lossy(&output.stderr).into_owned()
    };
    let millimetres = eval(&|field, v| if field < 3 { v * 1e3 } else { v });
    assert!(
        millimetres.contains("000005.bin") && millimetres.contains("in metres"),
        "{millimetres}"
    );
    let eight_bit = eval(&|field, v| if field == 3 { v * 255.0 } else { v });
    assert!(
        eight_bit.contains("000005.bin") && eight_bit.contains("--intensity-scale"),
        "{eight_bit}"
    );
}
