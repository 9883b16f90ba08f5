//! The whole training pipeline at the `tiny` preset, as CI runs it: a tiny twin, its
//! weather twin, a few Union epochs, the export (with its ONNX Runtime parity check), and
//! the Rust engine loading and running what was exported.

mod common;

use std::path::Path;
use std::process::Command;

use itdnet::lidar::points::{self, Format, Limits};
use itdnet::model::engine::Engine;
use itdnet::model::runtime::SessionConfig;

fn run(command: &mut Command, what: &str) {
    let output = command.output().unwrap_or_else(|e| panic!("{what}: {e}"));
    assert!(
        output.status.success(),
        "{what} failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
}

fn python(args: &[&str], paths: &[(&str, &Path)]) -> Command {
    let mut command = Command::new(common::python());
    command
        .args(["-m"])
        .args(args)
        .args(
            paths
                .iter()
                .map(|(key, path)| format!("--{key}={}", path.display())),
        )
        .current_dir(common::root().join("training"));
    command
}

#[test]
fn tiny_twin_trains_in_union_mode_exports_and_runs_in_the_engine() {
    let dir = tempfile::tempdir().unwrap();
    let (clean, weather) = (dir.path().join("clean"), dir.path().join("weather"));
    let (train, onnx) = (dir.path().join("train"), dir.path().join("onnx"));
    run(
        common::itdnet()
            .args([
                "simulate", "--world", "kitti", "--seq", "03,07", "--tiny", "--out",
            ])
            .arg(&clean),
        "simulate",
    );
    run(
        common::itdnet()
            .args(["weather-twin", "--tiny"])
            .arg(&clean)
            .arg("--out")
            .arg(&weather),
        "weather-twin",
    );
    // Two epochs: one of the LDR (L_REC + lambda L_LTD), one of the LPR on restored queries.
    // The tiny twin's frames are ~9 m apart, so the triplet thresholds shrink with it.
    let union = [
        "itdnet_training.train",
        "--mode=union",
        "--preset=tiny",
        "--rows=16",
        "--columns=64",
        "--crop_columns=64",
        "--epochs=2",
        "--steps=3",
        "--batch=2",
        "--pos_m=10",
        "--neg_m=15",
        "--exclude_recent=0",
        "--train_sequences=03",
        "--val_sequence=07",
    ];
    run(
        &mut python(
            &union,
            &[
                ("clean", &clean),
                ("degraded", &weather.join("train/snow_mixed")),
                ("val_degraded", &weather.join("test/snow_mixed")),
                ("out", &train),
            ],
        ),
        "train",
    );
    let history: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(train.join("history.json")).unwrap())
            .unwrap();
    let trained: Vec<_> = history
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["trained"].as_str().unwrap().to_owned())
        .collect();
    assert_eq!(trained, ["ldr", "lpr"]);
    assert!(train.join("curves.png").is_file());

    run(
        &mut python(
            &["itdnet_training.export", "--runs=1"],
            &[("checkpoint", &train.join("ckpt.pt")), ("out", &onnx)],
        ),
        "export",
    );
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(onnx.join("manifest.json")).unwrap())
            .unwrap();
    // The threshold is the last validation's at 95 % precision, stated in the manifest; where
    // the tiny validation reached no such threshold, its F1max threshold, with no precision.
    let last = &history.as_array().unwrap()[1];
    if last["threshold_at_precision"].is_null() {
        assert_eq!(manifest["match_threshold"], last["threshold"]);
        assert!(manifest["match_precision"].is_null());
    } else {
        assert_eq!(manifest["match_threshold"], last["threshold_at_precision"]);
        assert_eq!(manifest["match_precision"], 0.95);
    }
    assert_eq!(manifest["validation"]["recall@1"], last["recall@1"]);
    for name in ["descriptor", "descriptor_through_both"] {
        let error = manifest["parity"][name].as_f64().unwrap();
        assert!(error <= 1e-4, "ONNX Runtime vs PyTorch, {name}: {error}");
    }

    let mut engine = Engine::load(&onnx, &SessionConfig::default()).unwrap();
    let scan = weather.join("test/snow_mixed/sequences/07/velodyne/000000.bin");
    let cloud = points::read(&scan, Format::KittiBin, Limits::default()).unwrap();
    let image = engine.projection().project(&cloud);
    let restored = engine.restore(&[image]).unwrap();
    let descriptor = &engine.describe(&restored).unwrap()[0];
    assert_eq!(descriptor.len(), engine.manifest().descriptor_size);
    let norm = descriptor.iter().map(|v| v * v).sum::<f32>().sqrt();
    assert!(
        (norm - 1.0).abs() < 1e-4,
        "an L2-normalised descriptor: {norm}"
    );
}
