//! The engine loads a fresh export of the `small` preset (graphs + manifest written by
//! `training/itdnet_training/export.py`), checks it, and describes real scans; the ITDNet
//! descriptor wraps it; the OpenVINO bf16 provider agrees with the CPU provider's fp32.

mod common;

use std::path::Path;
use std::sync::OnceLock;

use itdnet::descriptor::itdnet::Itdnet;
use itdnet::descriptor::{self, Describe, DescriptorOptions};
use itdnet::lidar::points::{self, Format, Limits, PointCloud};
use itdnet::lidar::sensor::Sensor;
use itdnet::lidar::source::ScanSource;
use itdnet::model::engine::{Engine, EngineError};
use itdnet::model::manifest::ManifestError;
use itdnet::model::runtime::{Provider, SessionConfig};

fn export(out: &Path) {
    let status = std::process::Command::new(common::python())
        .args([
            "-m",
            "itdnet_training.export",
            "--preset",
            "small",
            "--threshold",
            "0.5",
        ])
        .args(["--runs", "1", "--out"])
        .arg(out)
        .current_dir(common::root().join("training"))
        .stdout(std::process::Stdio::null())
        .status()
        .expect("run .venv/bin/python (make venv)");
    assert!(status.success(), "the export failed");
}

/// One export for every test of this file (an export takes tens of seconds).
fn exported() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        export(dir.path());
        dir
    })
    .path()
}

fn real_clouds(n: usize) -> Vec<PointCloud> {
    common::real_scans()
        .iter()
        .take(n)
        .map(|(_, _, path)| points::read(path, Format::KittiBin, Limits::default()).unwrap())
        .collect()
}

fn cosine(a: &[f32], b: &[f32]) -> f64 {
    let dot: f64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| f64::from(x) * f64::from(y))
        .sum();
    let n = |v: &[f32]| v.iter().map(|&x| f64::from(x).powi(2)).sum::<f64>().sqrt();
    dot / (n(a) * n(b))
}

#[test]
fn exported_graphs_load_and_describe_real_scans_batch_independently() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["manifest.json", "ldr.onnx", "lpr.onnx"] {
        std::fs::copy(exported().join(name), dir.path().join(name)).unwrap();
    }
    let cpu = SessionConfig::with_provider(Provider::Cpu);
    let mut engine = Engine::load(dir.path(), &cpu).unwrap();
    assert_eq!(engine.providers(), (Some(Provider::Cpu), Provider::Cpu));
    let size = engine.manifest().descriptor_size;
    let images: Vec<_> = real_clouds(2)
        .iter()
        .map(|cloud| engine.projection().project(cloud))
        .collect();

    let restored = engine.restore(&images).unwrap();
    assert_eq!(restored.len(), 2);
    assert_eq!(restored[0].data.len(), images[0].data.len());

    let both = engine.describe(&images).unwrap();
    let first = engine.describe(&images[..1]).unwrap();
    assert_eq!((both.len(), both[0].len()), (2, size));
    let norm: f32 = both[0].iter().map(|v| v * v).sum::<f32>().sqrt();
    assert!(
        (norm - 1.0).abs() < 1e-4,
        "descriptors are L2-normalised: {norm}"
    );
    let worst = both[0]
        .iter()
        .zip(&first[0])
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    assert!(
        worst < 1e-5,
        "a descriptor depends on its batch-mates by {worst}"
    );

    // A graph from another export is refused by its sha256.
    let lpr = dir.path().join("lpr.onnx");
    let mut bytes = std::fs::read(&lpr).unwrap();
    bytes.push(0);
    std::fs::write(&lpr, bytes).unwrap();
    let err = Engine::load(dir.path(), &cpu).err().unwrap();
    assert!(
        matches!(err, EngineError::Manifest(ManifestError::Mismatch { .. })),
        "{err}"
    );
}

#[test]
fn openvino_describes_as_the_cpu_provider_and_restores_within_bf16_rounding() {
    let mut cpu = Engine::load(exported(), &SessionConfig::with_provider(Provider::Cpu)).unwrap();
    let mut openvino = Engine::load(
        exported(),
        &SessionConfig::with_provider(Provider::OpenVino),
    )
    .unwrap();
    // The project's environment has the onnxruntime-openvino wheel (DESIGN.md): a fallback
    // here would make this test compare the CPU provider with itself.
    assert_eq!(
        openvino.providers(),
        (Some(Provider::OpenVino), Provider::OpenVino),
        "the OpenVINO provider did not register"
    );
    let images: Vec<_> = real_clouds(4)
        .iter()
        .map(|cloud| cpu.projection().project(cloud))
        .collect();
    let direct = (
        cpu.describe(&images).unwrap(),
        openvino.describe(&images).unwrap(),
    );
    let (cpu_restored, openvino_restored) = (
        cpu.restore(&images).unwrap(),
        openvino.restore(&images).unwrap(),
    );
    let restored = (
        cpu.describe(&cpu_restored).unwrap(),
        openvino.describe(&openvino_restored).unwrap(),
    );
    // The LPR runs in f32 on either provider: a map's descriptors are the same wherever
    // they were made. The LDR may run in bf16 (where the CPU has it), which its
    // descriptors show.
    for ((cpu, openvino), bound) in [(direct, 1e-6), (restored, 1e-3)] {
        for (a, b) in cpu.iter().zip(&openvino) {
            let c = cosine(a, b);
            assert!(1.0 - c <= bound, "OpenVINO vs CPU provider cosine {c}");
        }
    }
}

#[test]
fn itdnet_descriptor_batches_equal_single_scans_and_take_the_manifest() {
    let options = DescriptorOptions {
        models: Some(exported().to_owned()),
        session: SessionConfig::with_provider(Provider::Cpu),
        restore: true,
        ..DescriptorOptions::default()
    };
    let mut net = descriptor::by_name("itdnet", &options).unwrap();
    let manifest = Engine::load(exported(), &options.session)
        .unwrap()
        .manifest()
        .clone();
    assert_eq!(net.name(), "itdnet");
    assert_eq!(net.dim(), manifest.descriptor_size);
    assert_eq!(net.threshold(), manifest.match_threshold);
    let clouds = real_clouds(3);
    let batch = net.describe_batch(&clouds).unwrap();
    assert_eq!(batch.len(), 3);
    for (cloud, batched) in clouds.iter().zip(&batch) {
        let single = net.describe(cloud).unwrap();
        let worst = single
            .iter()
            .zip(batched)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(
            worst < 1e-5,
            "batched and single descriptors differ by {worst}"
        );
    }
    // Restoring changes what the LPR sees: the LPR alone gives other descriptors.
    let mut plain = Itdnet::load(exported(), &options.session, false).unwrap();
    let unrestored = plain.describe_batch(&clouds).unwrap();
    assert_ne!(unrestored[0], batch[0]);

    let missing = descriptor::by_name("itdnet", &DescriptorOptions::default())
        .err()
        .unwrap();
    assert!(missing.to_string().contains("--models"), "{missing}");
}

#[test]
fn itdnet_descriptor_refuses_a_scan_the_projection_keeps_nothing_of() {
    let options = DescriptorOptions {
        models: Some(exported().to_owned()),
        session: SessionConfig::with_provider(Provider::Cpu),
        ..DescriptorOptions::default()
    };
    let mut net = descriptor::by_name("itdnet", &options).unwrap();
    let mut millimetres = real_clouds(1).remove(0);
    for p in &mut millimetres.points {
        (p.x, p.y, p.z) = (p.x * 1e3, p.y * 1e3, p.z * 1e3);
    }
    let err = net.describe(&millimetres).unwrap_err();
    assert!(
        matches!(err, descriptor::DescribeError::NothingInRange { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("in metres"), "{err}");
}

#[test]
fn fused_descriptor_needs_its_calibrated_threshold_and_ranks_by_both_parts() {
    let options = DescriptorOptions {
        models: Some(exported().to_owned()),
        session: SessionConfig::with_provider(Provider::Cpu),
        restore: false,
        ..DescriptorOptions::default()
    };
    let refused = descriptor::by_name("itdnet-sc", &options).err().unwrap();
    assert!(
        refused.to_string().contains("fusion_threshold"),
        "{refused}"
    );

    // The same graphs with a calibration written into a copy of their manifest.
    let calibrated = common::with_fusion_threshold(exported(), 0.25);
    let options = DescriptorOptions {
        models: Some(calibrated.path().to_owned()),
        ..options
    };
    let mut fused = descriptor::by_name("itdnet-sc", &options).unwrap();
    let mut learned = descriptor::by_name("itdnet", &options).unwrap();
    assert_eq!((fused.name(), fused.threshold()), ("itdnet-sc", 0.25));
    let clouds = real_clouds(2);
    let both = fused.describe_batch(&clouds).unwrap();
    let alone = learned.describe_batch(&clouds).unwrap();
    let size = alone[0].len();
    assert_eq!(fused.key_dim(), size);
    assert_eq!(both[0].len(), fused.dim());
    // The key is the learned descriptor; Scan Context's matrix follows it.
    assert_eq!(fused.key(&both[0]), alone[0]);
    let matrix = itdnet::descriptor::scancontext::ScanContext::default().matrix(&clouds[0]);
    assert_eq!(&both[0][size..], matrix.as_slice());
    let itself = fused.compare(&both[0], &both[0]).unwrap();
    let other = fused.compare(&both[0], &both[1]).unwrap();
    assert!(
        itself.distance < 1e-4 && other.distance > itself.distance,
        "{itself:?} {other:?}"
    );
    assert_eq!(fused.rerank_depth(), itdnet::descriptor::fused::SHORTLIST);
}

#[test]
fn an_intensity_scale_reads_eight_bit_scans_as_the_graphs_read_reflectance() {
    let mut engine =
        Engine::load(exported(), &SessionConfig::with_provider(Provider::Cpu)).unwrap();
    let reflectance = real_clouds(1).remove(0);
    let mut eight_bit = reflectance.clone();
    eight_bit
        .points
        .iter_mut()
        .for_each(|p| p.intensity *= 255.0);
    let as_stored = engine.projection().project(&eight_bit);
    assert_ne!(as_stored, engine.projection().project(&reflectance));

    let scale = |intensity_scale| ScanSource {
        intensity_scale,
        ..ScanSource::default()
    };
    engine.set_source(&scale(255.0)).unwrap();
    let read = engine.projection().project(&eight_bit);
    engine.set_source(&scale(1.0)).unwrap();
    let expected = engine.projection().project(&reflectance);
    let error = common::max_abs_difference(&read.data, &expected.data);
    assert!(error < 1e-6, "{error}");
    for bad in [0.0, -1.0, f64::NAN] {
        assert!(matches!(
            engine.set_source(&scale(bad)),
            Err(EngineError::IntensityScale(_))
        ));
    }
}

#[test]
fn the_birds_eye_branch_reads_another_sensors_rows_at_their_own_elevations() {
    let mut engine =
        Engine::load(exported(), &SessionConfig::with_provider(Provider::Cpu)).unwrap();
    assert!(engine.manifest().graphs.lpr.row_elevation.is_some());
    let image = engine.projection().project(&real_clouds(1)[0]);
    let hdl64 = engine.describe(std::slice::from_ref(&image)).unwrap();
    // An HDL-32E's beams fill the same 64 rows over its own +10.67 to -30.67 deg: the same
    // pixels are other directions, so the same image is another place.
    engine.set_source(&ScanSource::of(Sensor::Hdl32)).unwrap();
    let rows = engine.projection().row_elevations();
    assert_eq!(rows.len(), 64);
    assert!((rows[0] - (10.67f32 - 0.5 * 41.34 / 64.0).to_radians()).abs() < 1e-6);
    let hdl32 = engine.describe(std::slice::from_ref(&image)).unwrap();
    assert!(
        cosine(&hdl64[0], &hdl32[0]) < 0.999,
        "the elevations were not fed"
    );
    engine.set_source(&ScanSource::default()).unwrap();
    assert_eq!(engine.describe(&[image]).unwrap(), hdl64);
}

#[test]
fn the_inference_queue_describes_each_sensors_images_at_that_sensors_elevations() {
    use itdnet::server::infer::{Graphs, InferenceQueue, Work};
    let cpu = SessionConfig::with_provider(Provider::Cpu);
    let mut engine = Engine::load(exported(), &cpu).unwrap();
    let image = engine.projection().project(&real_clouds(1)[0]);
    let sources = [ScanSource::default(), ScanSource::of(Sensor::Vlp16)];
    let expected: Vec<Vec<f32>> = sources
        .iter()
        .map(|source| {
            engine.set_source(source).unwrap();
            engine
                .describe(std::slice::from_ref(&image))
                .unwrap()
                .remove(0)
        })
        .collect();
    assert!(cosine(&expected[0], &expected[1]) < 0.999);
    let metrics = std::sync::Arc::new(itdnet::server::metrics::Metrics::default());
    let queue = InferenceQueue::start(vec![engine], 8, 8, metrics).unwrap();
    // Both jobs wait together and run in one batch, or one after the other: either way each
    // is described at its own sensor's rows.
    let work = Work::Describe { restore: false };
    let pending: Vec<_> = (sources.iter())
        .map(|&source| queue.submit(vec![image.clone()], source, work).unwrap())
        .collect();
    let runtime = tokio::runtime::Builder::new_current_thread()
        .build()
        .unwrap();
    for (pending, expected) in pending.into_iter().zip(&expected) {
        let output = runtime.block_on(pending.output()).unwrap();
        assert_eq!(&output.descriptors[0], expected);
    }
}
