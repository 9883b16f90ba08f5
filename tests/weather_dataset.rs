//! Degrading datasets in the KITTI layout, end to end: a tiny layout made from the real
//! KITTI scans in a temporary folder, the library's dataset and twin paths, and the
//! `itdnet weather*` commands.

mod common;

use std::path::{Path, PathBuf};

use itdnet::lidar::points::{self, Format, Limits};
use itdnet::weather::dataset::{self, Level, Run, Selection};
use itdnet::weather::twin::{self, Split, TwinOptions};
use itdnet::weather::{Kind, Sensor, Severity, Weather};

/// A KITTI layout of the real scans, each sequence with its poses, calibration and times,
/// and sequence 01 without scans (as in ../shared).
fn tiny_layout(dir: &Path) -> PathBuf {
    let root = dir.join("kitti");
    let shared = common::shared().join("data/kitti/sequences");
    for (seq, frame, path) in common::real_scans() {
        let to = root.join("sequences").join(&seq);
        std::fs::create_dir_all(to.join("velodyne")).unwrap();
        std::fs::copy(&path, to.join("velodyne").join(format!("{frame}.bin"))).unwrap();
        for name in ["poses.txt", "calib.txt", "times.txt"] {
            std::fs::copy(shared.join(&seq).join(name), to.join(name)).unwrap();
        }
    }
    std::fs::create_dir_all(root.join("sequences/01")).unwrap();
    root
}

fn labels(path: &Path) -> Vec<u32> {
    let bytes = std::fs::read(path).unwrap();
    bytes
        .chunks_exact(4)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

fn run(name: &str, levels: Vec<Level>) -> Run {
    Run {
        name: name.into(),
        levels,
        sensor: Sensor::hdl64(),
        seed: 3,
    }
}

fn level(kind: Kind, severity: Severity) -> Level {
    Level {
        name: severity.name().into(),
        weather: Weather::preset(kind, severity),
    }
}

#[test]
fn a_dataset_comes_out_in_the_same_layout_with_labels_and_parameters() {
    let dir = tempfile::tempdir().unwrap();
    let input = tiny_layout(dir.path());
    let scans = dataset::find_scans(&input, &Selection::default()).unwrap();
    assert_eq!(scans.len(), common::real_scans().len());
    let out = dir.path().join("out");
    let summary = dataset::degrade_dataset(
        &input,
        &scans,
        &Selection::default(),
        &out,
        &run("snow_heavy", vec![level(Kind::Snow, Severity::Heavy)]),
        &|_| {},
    )
    .unwrap();
    assert!(summary.total().weather_points > 0);
    let root = out.join("snow_heavy");
    for scan in &scans {
        let seq = root.join("sequences").join(&scan.sequence);
        let cloud = points::read(
            &seq.join("velodyne").join(format!("{}.bin", scan.frame)),
            Format::KittiBin,
            Limits::default(),
        )
        .unwrap();
        let labels = labels(&seq.join("labels").join(format!("{}.label", scan.frame)));
        assert_eq!(labels.len(), cloud.points.len());
        for name in ["poses.txt", "calib.txt", "times.txt"] {
            let copied = std::fs::read(seq.join(name)).unwrap();
            let original = std::fs::read(input.join("sequences").join(&scan.sequence).join(name));
            assert_eq!(copied, original.unwrap(), "{name}");
        }
        assert!(
            !seq.join("severity.txt").exists(),
            "one level: no severity list"
        );
    }
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("weather.json")).unwrap()).unwrap();
    let weather = &record["run"]["levels"][0]["weather"];
    assert_eq!(weather["kind"], "snow");
    assert_eq!(weather["rate_mm_h"], 2.5);
    assert_eq!(record["run"]["sensor"]["r_max"], 120.0);
    assert_eq!(
        record["summary"]["total"]["points_out"],
        summary.total().points_out
    );
    assert_eq!(record["complete"], true, "the record is completed last");
}

#[test]
fn a_rerun_of_one_sequence_keeps_the_counts_of_the_others_and_an_interrupted_one_stays_pending() {
    let dir = tempfile::tempdir().unwrap();
    let input = tiny_layout(dir.path());
    let scans = dataset::find_scans(&input, &Selection::default()).unwrap();
    let out = dir.path().join("out");
    let record_path = out.join("fog_moderate/weather.json");
    let record = || -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(&record_path).unwrap()).unwrap()
    };
    let fog = run("fog_moderate", vec![level(Kind::Fog, Severity::Moderate)]);
    let every = Selection::default();
    let degrade = |scans: &[dataset::Scan]| {
        dataset::degrade_dataset(&input, scans, &every, &out, &fog, &|_| {}).unwrap()
    };
    let all = degrade(&scans);
    assert!(all.sequences.len() > 1, "the real scans span sequences");
    let of = |sequence: &str| -> Vec<dataset::Scan> {
        (scans.iter())
            .filter(|s| s.sequence == sequence)
            .cloned()
            .collect()
    };
    let (first, last) = (&scans[0].sequence, &scans[scans.len() - 1].sequence);
    assert_eq!(degrade(&of(first)).sequences.len(), 1);
    let counted = serde_json::to_value(&all.sequences).unwrap();
    assert_eq!(
        record()["summary"]["sequences"],
        counted,
        "the record still counts every sequence"
    );
    assert_eq!(record()["summary"]["total"]["scans"], scans.len());
    assert_eq!(record()["complete"], true);

    // A run of the first sequence interrupted: its record as that run wrote it first.
    let mut interrupted = record();
    interrupted["summary"]["sequences"]
        .as_object_mut()
        .unwrap()
        .remove(first.as_str());
    interrupted["pending"] = serde_json::json!([first]);
    interrupted["complete"] = false.into();
    std::fs::write(&record_path, interrupted.to_string()).unwrap();
    degrade(&of(last));
    assert_eq!(record()["complete"], false, "{first} is still pending");
    assert_eq!(record()["pending"], serde_json::json!([first]));
    degrade(&of(first));
    assert_eq!(record()["complete"], true);
    assert_eq!(record()["summary"]["sequences"], counted);
}

#[test]
fn a_run_folder_of_other_parameters_or_the_input_itself_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let input = tiny_layout(dir.path());
    let out = dir.path().join("out");
    let fog_of = |input: &Path, alpha: &str, frames: &str| {
        let output = common::itdnet()
            .args(["weather", "--kind", "fog", frames, "--alpha", alpha])
            .arg(input)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
        (output.status.success(), stderr)
    };
    let fog = |input: &Path, alpha: &str| fog_of(input, alpha, "--tiny");
    // 0.08: its beta (0.046 / MOR) does not read back from text to the same last bit.
    assert!(fog(&input, "0.08").0);
    let scan = out.join("fog_custom/sequences/00/velodyne/000000.bin");
    let first = std::fs::read(&scan).unwrap();
    let (taken, stderr) = fog(&input, "0.08");
    assert!(taken, "the same run again is taken: {stderr}");

    // Every frame into the folder of a run of 3 a sequence.
    let (taken, stderr) = fog_of(&input, "0.08", "--seed=0");
    assert!(
        !taken && stderr.contains("records a run of other frames"),
        "{stderr}"
    );
    let (taken, stderr) = fog(&input, "0.1");
    assert!(
        !taken && stderr.contains("records a run with other parameters"),
        "{stderr}"
    );
    // Another dataset into the same run folder.
    let moved = dir.path().join("moved");
    std::fs::rename(&input, &moved).unwrap();
    let (taken, stderr) = fog(&moved, "0.08");
    assert!(
        !taken && stderr.contains("another input dataset"),
        "{stderr}"
    );
    // A dataset whose own folder is where the run would go.
    let (taken, stderr) = fog(&out.join("fog_custom"), "0.08");
    assert!(
        !taken && stderr.contains("is the input dataset itself"),
        "{stderr}"
    );
    assert_eq!(
        std::fs::read(&scan).unwrap(),
        first,
        "the first run's scans are kept"
    );
}

#[test]
fn a_scan_given_as_its_own_output_or_beside_it_is_refused_and_kept() {
    let dir = tempfile::tempdir().unwrap();
    let (_, _, real) = &common::real_scans()[0];
    let scan = dir.path().join("scan.bin");
    std::fs::copy(real, &scan).unwrap();
    // The labels copy stands for a scan someone named .label: OUT.bin's labels go there.
    let labelled = dir.path().join("other.label");
    std::fs::copy(real, &labelled).unwrap();
    for (input, out, says) in [
        (&scan, "scan.bin", "the input scan itself"),
        (&scan, "scan.label", "a scan's output is a .bin file"),
        (&labelled, "other.bin", "the input scan itself"),
    ] {
        let output = common::itdnet()
            .args(["weather", "--kind", "fog"])
            .arg(input)
            .arg("--out")
            .arg(dir.path().join(out))
            .output()
            .unwrap();
        assert!(!output.status.success());
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(stderr.contains(says), "{out}: {stderr}");
        assert_eq!(std::fs::read(input).unwrap(), std::fs::read(real).unwrap());
    }
}

#[test]
fn a_scan_is_degraded_the_same_whatever_is_processed_with_it() {
    let dir = tempfile::tempdir().unwrap();
    let input = tiny_layout(dir.path());
    let all = dataset::find_scans(&input, &Selection::default()).unwrap();
    let only_07 = Selection {
        sequences: Some(vec!["07".into()]),
        ..Selection::default()
    };
    let some = dataset::find_scans(&input, &only_07).unwrap();
    assert_eq!(some.len(), 1);
    let r = run("rain", vec![level(Kind::Rain, Severity::Heavy)]);
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    dataset::degrade_dataset(&input, &all, &Selection::default(), &a, &r, &|_| {}).unwrap();
    dataset::degrade_dataset(&input, &some, &only_07, &b, &r, &|_| {}).unwrap();
    let file = "rain/sequences/07/velodyne/000000.bin";
    assert_eq!(
        std::fs::read(a.join(file)).unwrap(),
        std::fs::read(b.join(file)).unwrap()
    );
}

#[test]
fn the_tiny_twin_mixes_severities_per_scan_and_lists_them() {
    let dir = tempfile::tempdir().unwrap();
    let input = tiny_layout(dir.path());
    let out = dir.path().join("twin");
    let options = TwinOptions {
        splits: vec![Split::Test, Split::Train],
        tiny: true,
        every: 1,
        seed: 0,
        sensor: Sensor::hdl64(),
    };
    let done = twin::generate(&input, &out, &options, &|_| {}).unwrap();
    let names: Vec<&str> = done.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "test/snow_mixed",
            "test/fog_mixed",
            "test/rain_mixed",
            "train/snow_mixed",
            "train/fog_mixed",
            "train/rain_mixed"
        ]
    );
    let test_fog = out.join("test/fog_mixed/sequences");
    assert!(test_fog.join("00/velodyne/000005.bin").is_file());
    assert!(test_fog.join("07/velodyne/000000.bin").is_file());
    assert!(!test_fog.join("05").exists(), "05 is a training sequence");
    let list = std::fs::read_to_string(test_fog.join("00/severity.txt")).unwrap();
    assert_eq!(list.lines().count(), 2);
    for line in list.lines() {
        let level = line.split_whitespace().nth(1).unwrap();
        assert!(["light", "moderate", "heavy"].contains(&level), "{line}");
    }
    let train_fog = std::fs::read_to_string(out.join("train/fog_mixed/sequences/05/severity.txt"));
    assert!(train_fog.unwrap().contains("alpha-"));
}

#[test]
fn weather_command_degrades_one_scan_and_records_its_parameters() {
    let dir = tempfile::tempdir().unwrap();
    let (_, _, scan) = &common::real_scans()[0];
    let out = dir.path().join("rainy.bin");
    let status = common::itdnet()
        .args(["weather", "--kind", "rain", "--rain-rate", "33"])
        .arg(scan)
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let cloud = points::read(&out, Format::KittiBin, Limits::default()).unwrap();
    assert_eq!(
        labels(&out.with_extension("label")).len(),
        cloud.points.len()
    );
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.with_extension("json")).unwrap())
            .unwrap();
    assert_eq!(record["weather"]["rate_mm_h"], 33.0);
}

#[test]
fn weather_command_names_a_dataset_run_by_kind_and_severity() {
    let dir = tempfile::tempdir().unwrap();
    let input = tiny_layout(dir.path());
    let out = dir.path().join("out");
    let status = common::itdnet()
        .args(["weather", "--kind", "fog", "--severity", "heavy", "--tiny"])
        .args(["--sequences", "00,07"])
        .arg(&input)
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    assert!(
        out.join("fog_heavy/sequences/07/labels/000000.label")
            .is_file()
    );
    assert!(!out.join("fog_heavy/sequences/05").exists());
}

#[test]
fn a_named_sequence_the_dataset_lacks_is_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let input = tiny_layout(dir.path());
    let out = dir.path().join("out");
    let output = common::itdnet()
        .args(["weather", "--kind", "fog", "--tiny", "--sequences", "00,7"])
        .arg(&input)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("no scans of sequence 7"), "{stderr}");
    assert!(!out.exists());
}

#[test]
fn a_parameter_of_another_weather_is_refused_with_a_message() {
    let dir = tempfile::tempdir().unwrap();
    let (_, _, scan) = &common::real_scans()[0];
    let output = common::itdnet()
        .args(["weather", "--kind", "rain", "--alpha", "0.1"])
        .arg(scan)
        .arg("--out")
        .arg(dir.path().join("x.bin"))
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("alpha does not apply to rain"), "{stderr}");
}

#[test]
fn weather_figures_command_draws_three_panels_per_kind() {
    let dir = tempfile::tempdir().unwrap();
    let (_, _, scan) = &common::real_scans()[0];
    let status = common::itdnet()
        .arg("weather-figures")
        .arg(scan)
        .arg("--out")
        .arg(dir.path())
        .status()
        .unwrap();
    assert!(status.success());
    for kind in Kind::ALL {
        let file = std::fs::File::open(dir.path().join(format!("{kind}.png"))).unwrap();
        let info = png::Decoder::new(std::io::BufReader::new(file))
            .read_info()
            .unwrap()
            .info()
            .clone();
        assert_eq!((info.width, info.height), (1024, 3 * 512 + 2 * 8), "{kind}");
    }
}

#[test]
fn weather_twin_refuses_every_zero() {
    let dir = tempfile::tempdir().unwrap();
    let output = common::itdnet()
        .args(["weather-twin", "--every", "0", "--out"])
        .arg(dir.path().join("out"))
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("--every"), "{stderr}");
}
