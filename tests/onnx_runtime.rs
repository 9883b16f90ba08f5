//! ONNX Runtime from Rust runs a graph exported by torch's dynamo exporter and gives
//! torch's output; without the library, a command that needs it fails saying where it
//! looked.

mod common;

use itdnet::model::runtime::{Graph, Precision, Provider, SessionConfig};
use itdnet::npy;

#[test]
fn torch_exported_graph_gives_torch_output_through_ort() {
    let dir = tempfile::tempdir().unwrap();
    let status = std::process::Command::new(common::python())
        .args(["-m", "itdnet_training.tiny_graph", "--out"])
        .arg(dir.path())
        .current_dir(common::root().join("training"))
        .status()
        .expect("run .venv/bin/python (make venv)");
    assert!(status.success(), "the torch export failed");

    let input = npy::read(&dir.path().join("input.npy")).unwrap();
    let expected = npy::read(&dir.path().join("expected.npy")).unwrap();
    // fp32 parity: the CPU provider (OpenVINO may run a graph in bf16, ~1e-3 off).
    let cpu = SessionConfig::with_provider(Provider::Cpu);
    let mut graph = Graph::load(&dir.path().join("tiny.onnx"), &cpu, Precision::F32).unwrap();
    assert_eq!(graph.input().name, "range_image");
    assert_eq!(graph.output().name, "descriptor");
    assert!(graph.second_input().is_none());

    let (shape, output) = graph.run(&input.shape, &input.data, &[]).unwrap();
    assert_eq!(shape, expected.shape);
    let worst = common::max_abs_difference(&output, &expected.data);
    assert!(worst <= 1e-5, "max abs difference {worst}");

    // The batch is dynamic: one image alone gives the first row of the batch result.
    let one = input.data.len() / input.shape[0];
    let single_shape = [1, input.shape[1], input.shape[2], input.shape[3]];
    let (shape, single) = graph.run(&single_shape, &input.data[..one], &[]).unwrap();
    assert_eq!(shape, vec![1, expected.shape[1]]);
    let worst = common::max_abs_difference(&single, &expected.data);
    assert!(worst <= 1e-5, "batch of one differs by {worst}");
}

#[test]
fn a_missing_library_fails_the_command_naming_both_sources() {
    // Needs no ONNX Runtime: the library is looked for before anything is loaded.
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("libonnxruntime.so");
    let output = common::itdnet()
        .env("ORT_DYLIB_PATH", &missing)
        .args(["map", "build", "--seq", "00", "--descriptor", "itdnet"])
        .arg("--models")
        .arg(common::root().join("onnx"))
        .arg("--dataset")
        .arg(common::shared().join("data/kitti"))
        .arg("--out")
        .arg(dir.path().join("maps"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("ONNX Runtime not found"), "{stderr}");
    assert!(
        stderr.contains(&format!("ORT_DYLIB_PATH={}", missing.display())),
        "{stderr}"
    );
    assert!(stderr.contains(".venv"), "{stderr}");
    assert!(!dir.path().join("maps").exists(), "{stderr}");
}
