//! `itdnet map build` and `itdnet query` end to end on a tiny KITTI folder made of the
//! real scans: every scan finds itself at distance ~0, and the answer is a match.

mod common;

#[test]
fn map_build_then_query_finds_each_scan_itself_at_distance_zero() {
    let dir = tempfile::tempdir().unwrap();
    common::tiny_kitti(dir.path());
    let maps = dir.path().join("maps");
    let build = || common::map_build(dir.path(), &maps, &["--descriptor", "scancontext"]);
    let first = build();
    assert_eq!(
        (first["added"].as_u64(), first["total"].as_u64()),
        (Some(2), Some(2))
    );
    // Idempotent by frame id: a second build adds nothing.
    let second = build();
    assert_eq!(
        (second["added"].as_u64(), second["present"].as_u64()),
        (Some(0), Some(2))
    );

    for frame in [0u64, 5] {
        let scan = dir
            .path()
            .join(format!("sequences/00/velodyne/{frame:06}.bin"));
        let answer = common::query(&maps, &scan, &["--k", "2"]);
        assert_eq!(answer["map"], "00");
        assert_eq!(answer["descriptor"], "scancontext");
        assert_eq!(answer["threshold"].as_f64(), Some(0.13));
        assert_eq!(answer["match"], true);
        let places = answer["places"].as_array().unwrap();
        assert_eq!(places.len(), 2);
        let top = &places[0];
        assert_eq!(top["frame"].as_u64(), Some(frame));
        assert_eq!(top["frame_id"], format!("00/{frame:06}"));
        assert!(top["distance"].as_f64().unwrap() < 1e-6, "{top}");
        assert_eq!(top["yaw_deg"].as_f64(), Some(0.0));
        assert_eq!(top["pose"].as_array().unwrap().len(), 16);
        assert!(places[1]["distance"].as_f64().unwrap() > 1e-3);
    }
}

#[test]
fn query_with_a_threshold_below_the_distance_is_not_a_match() {
    let dir = tempfile::tempdir().unwrap();
    common::tiny_kitti(dir.path());
    std::fs::remove_file(dir.path().join("sequences/00/velodyne/000005.bin")).unwrap();
    let maps = dir.path().join("maps");
    common::map_build(dir.path(), &maps, &["--name", "only-0"]);
    let other = common::shared().join("data/kitti/sequences/00/velodyne/000005.bin");
    let answer = common::query(&maps, &other, &["--threshold", "0.0001"]);
    assert_eq!(answer["match"], false);
    assert_eq!(answer["places"][0]["frame_id"], "00/000000");
}

/// A KITTI folder of the real scans 00/000000 and 00/000005 and their Scan Context map
/// (`DIR/maps`).
fn scancontext_map_of_tiny_kitti() -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    common::tiny_kitti(dir.path());
    let maps = dir.path().join("maps");
    common::map_build(dir.path(), &maps, &["--descriptor", "scancontext"]);
    (dir, maps)
}

/// A KITTI folder of the real scan 00/000000 and its map (`DIR/maps`) described by the
/// shipped graphs, with their folder as `--models` takes it.
fn learned_map_of_00_000000() -> (tempfile::TempDir, std::path::PathBuf, String) {
    let dir = tempfile::tempdir().unwrap();
    common::tiny_kitti(dir.path());
    std::fs::remove_file(dir.path().join("sequences/00/velodyne/000005.bin")).unwrap();
    let maps = dir.path().join("maps");
    let models = common::root().join("onnx").to_str().unwrap().to_owned();
    common::map_build(
        dir.path(),
        &maps,
        &["--descriptor", "itdnet", "--models", &models],
    );
    (dir, maps, models)
}

#[test]
fn query_restores_a_learned_maps_scan_only_when_it_finds_no_match_as_it_came() {
    let (dir, maps, models) = learned_map_of_00_000000();
    let models = models.as_str();
    let query = |scan: &std::path::Path, args: &[&str]| {
        common::query(&maps, scan, &[&["--models", models][..], args].concat())
    };
    let (same, on) = (
        dir.path().join("sequences/00/velodyne/000000.bin"),
        common::shared().join("data/kitti/sequences/00/velodyne/000005.bin"),
    );

    // The map's own scan matches as it came: the LDR never sees it.
    let auto = query(&same, &[]);
    assert_eq!(
        (auto["match"].as_bool(), auto["restored"].as_bool()),
        (Some(true), Some(false))
    );
    assert!(
        auto["places"][0]["distance"].as_f64().unwrap() < 1e-4,
        "{auto}"
    );
    assert_eq!(query(&same, &["--restore", "always"])["restored"], true);
    // With no match as it came, the scan is restored and searched again, and the nearer
    // answer comes back: for this real revisit, 3.55 m on, the one as it came, since the
    // LDR moves real scans away from their place (docs/training.md).
    let strict = ["--threshold", "0.0001"];
    let retried = query(&on, &strict);
    let restored = query(&on, &[&strict[..], &["--restore", "always"]].concat());
    let as_sent = query(&on, &[&strict[..], &["--restore", "never"]].concat());
    let nearest = |a: &serde_json::Value| a["places"][0]["distance"].as_f64().unwrap();
    assert!(
        nearest(&restored) > nearest(&as_sent),
        "{restored} {as_sent}"
    );
    assert_eq!(
        (&retried["restored"], &retried["places"]),
        (&serde_json::json!(false), &as_sent["places"])
    );
    assert_eq!(restored["restored"], true);

    // In moderate snow (seed 3) the restored revisit is the nearer, by 0.01 (docs/training.md,
    // "Restoration on real scans"): that answer comes back, still no match.
    let snow = dir.path().join("snow.bin");
    common::run_ok(
        common::itdnet()
            .args([
                "weather",
                "--kind",
                "snow",
                "--severity",
                "moderate",
                "--seed",
                "3",
            ])
            .arg("--out")
            .arg(&snow)
            .arg(&on),
    );
    let auto = query(&snow, &[]);
    let never = query(&snow, &["--restore", "never"]);
    assert!(nearest(&auto) < nearest(&never), "{auto} {never}");
    assert_eq!(
        (
            &auto["restored"],
            &auto["match"],
            &auto["places"][0]["frame_id"]
        ),
        (
            &serde_json::json!(true),
            &serde_json::json!(false),
            &serde_json::json!("00/000000")
        )
    );
}

#[test]
fn a_real_scan_in_heavy_fog_matches_its_own_place_as_it_came() {
    let (dir, maps, models) = learned_map_of_00_000000();
    let models = models.as_str();
    let fog = dir.path().join("fog.bin");
    common::run_ok(
        common::itdnet()
            .args([
                "weather",
                "--kind",
                "fog",
                "--severity",
                "heavy",
                "--seed",
                "3",
                "--out",
            ])
            .arg(&fog)
            .arg(dir.path().join("sequences/00/velodyne/000000.bin")),
    );
    // Restored, this scan is over the threshold (docs/training.md, "Restoration on real
    // scans"); as it came it is within it, and auto keeps that answer.
    let answer = common::query(&maps, &fog, &["--models", models]);
    assert_eq!(answer["places"][0]["frame_id"], "00/000000", "{answer}");
    assert_eq!(
        (answer["match"].as_bool(), answer["restored"].as_bool()),
        (Some(true), Some(false)),
        "{answer}"
    );
}

#[test]
fn restoring_a_query_of_a_scan_context_map_is_refused_and_auto_describes_it_as_it_came() {
    let (_dir, maps) = scancontext_map_of_tiny_kitti();
    // A place the map lacks, so that under auto its nearest is no match: a learned map would
    // restore it and search again, a Scan Context map answers it as it came.
    let scan = common::shared().join("data/kitti/sequences/07/velodyne/000000.bin");
    let auto = common::query(&maps, &scan, &[]);
    assert_eq!(
        (auto["match"].as_bool(), auto["restored"].as_bool()),
        (Some(false), Some(false))
    );
    let output = common::itdnet()
        .args(["query", "--restore", "always", "--map"])
        .arg(&maps)
        .arg(&scan)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("map '00': this query cannot restore its scan: Scan Context reads"),
        "{stderr}"
    );
}

#[test]
fn a_query_whose_reader_has_gone_ends_as_sigpipe_would_without_a_panic() {
    let (dir, maps) = scancontext_map_of_tiny_kitti();
    let mut child = common::itdnet()
        .arg("query")
        .arg("--map")
        .arg(&maps)
        .arg(dir.path().join("sequences/00/velodyne/000000.bin"))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The read end closes long before the answer is ready (`itdnet query ... | true`).
    drop(child.stdout.take());
    let output = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(141), "{stderr}");
    assert!(
        !stderr.contains("panicked") && !stderr.contains("error"),
        "{stderr}"
    );
}

/// `itdnet map calibrate` of the map "00" in `maps`, `exclude_recent` frames left out.
fn calibrate(maps: &std::path::Path, exclude_recent: &str, args: &[&str]) -> std::process::Command {
    let mut command = common::itdnet();
    command
        .args([
            "map",
            "calibrate",
            "--name",
            "00",
            "--exclude-recent",
            exclude_recent,
        ])
        .arg("--maps")
        .arg(maps)
        .args(args);
    command
}

#[test]
fn calibrating_a_map_of_two_scans_is_refused_for_too_few_revisits_and_clear_answers_null() {
    let (_dir, maps) = scancontext_map_of_tiny_kitti();
    let calibrate = |args: &[&str]| calibrate(&maps, "0", args).output().unwrap();
    let output = calibrate(&[]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("map '00' cannot be calibrated: 2 of its 2 scans have a revisit in it"),
        "{stderr}"
    );
    let output = calibrate(&["--clear"]);
    assert!(output.status.success());
    assert_eq!(
        String::from_utf8_lossy(&output.stdout).trim(),
        r#"{"calibration":null}"#
    );
}

#[test]
fn a_calibrated_map_answers_its_queries_with_its_own_threshold_until_cleared() {
    // A vehicle standing still: the real scan 00/000000 twelve times at one pose.
    let dir = tempfile::tempdir().unwrap();
    common::tiny_kitti(dir.path());
    let seq = dir.path().join("sequences/00");
    let scan = seq.join("velodyne/000000.bin");
    for frame in 1..12 {
        std::fs::copy(&scan, seq.join(format!("velodyne/{frame:06}.bin"))).unwrap();
    }
    std::fs::write(
        seq.join("poses.txt"),
        "1 0 0 0 0 1 0 0 0 0 1 0\n".repeat(12),
    )
    .unwrap();
    let maps = dir.path().join("maps");
    common::map_build(dir.path(), &maps, &["--descriptor", "scancontext"]);
    let calibrate = |args: &[&str]| {
        let out = common::run_ok(&mut calibrate(&maps, "5", args));
        serde_json::from_str::<serde_json::Value>(&out).unwrap()
    };
    let calibration = &calibrate(&[])["calibration"];
    // Every scan six frames or more from another has a revisit, all at distance ~0.
    assert_eq!(calibration["revisits"], 12, "{calibration}");
    let threshold = calibration["threshold"].as_f64().unwrap();
    assert!(threshold < 1e-6, "{calibration}");
    let answer = common::query(&maps, &scan, &[]);
    assert_eq!(
        (
            answer["threshold"].as_f64().map(|t| t as f32),
            answer["threshold_precision"].as_f64().map(|p| p as f32)
        ),
        (Some(threshold as f32), Some(0.95)),
        "{answer}"
    );
    assert_eq!(answer["match"], true, "{answer}");
    calibrate(&["--clear"]);
    let answer = common::query(&maps, &scan, &[]);
    assert_eq!(answer["threshold"].as_f64(), Some(0.13), "{answer}");
    assert!(answer.get("threshold_precision").is_none(), "{answer}");
}

#[test]
fn query_of_a_missing_map_directory_is_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let (_, _, scan) = &common::real_scans()[0];
    let output = common::itdnet()
        .arg("query")
        .arg("--map")
        .arg(dir.path().join("nowhere"))
        .arg(scan)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("no map store here"), "{stderr}");
}

#[test]
fn a_build_of_a_missing_sequence_says_so_and_makes_no_map_directory() {
    let dir = tempfile::tempdir().unwrap();
    common::tiny_kitti(dir.path());
    let maps = dir.path().join("maps");
    let output = common::itdnet()
        .args(["map", "build", "--seq", "09", "--descriptor", "scancontext"])
        .arg("--dataset")
        .arg(dir.path())
        .arg("--out")
        .arg(&maps)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        !output.status.success() && stderr.contains("sequences/09: no such sequence"),
        "{stderr}"
    );
    assert!(!maps.exists(), "no empty store is left behind");
}

#[test]
fn query_refuses_a_k_or_threshold_the_service_would_refuse() {
    let (_, _, scan) = &common::real_scans()[0];
    for (flag, value, says) in [
        ("--k", "0", "0 is not in 1..=100"),
        ("--k", "101", "101 is not in 1..=100"),
        ("--threshold", "nan", "not a finite distance"),
        ("--threshold", "inf", "not a finite distance"),
        ("--threshold=-1", "", "not a finite distance"),
    ] {
        let output = common::itdnet()
            .args(["query", "--map", "nowhere", flag])
            .args((!value.is_empty()).then_some(value))
            .arg(scan)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{flag} {value}: {stderr}");
        assert!(stderr.contains(says), "{flag} {value}: {stderr}");
    }
}

/// 71 frames of 00 in `dir` (a thousandth of a real scan each, shifted per frame); their
/// velodyne folder.
fn seventy_one_frames(dir: &std::path::Path) -> std::path::PathBuf {
    common::tiny_kitti(dir);
    let velodyne = dir.join("sequences/00/velodyne");
    let real = std::fs::read(velodyne.join("000000.bin")).unwrap();
    let points: Vec<f32> = real
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect();
    for frame in 0..71 {
        let shifted: Vec<u8> = (points.chunks_exact(4).step_by(100))
            .flat_map(|p| [p[0] + frame as f32 * 0.5, p[1], p[2], p[3]])
            .flat_map(f32::to_le_bytes)
            .collect();
        std::fs::write(velodyne.join(format!("{frame:06}.bin")), shifted).unwrap();
    }
    velodyne
}

fn build_keeping_scans(dir: &std::path::Path, maps: &std::path::Path) -> std::process::Output {
    common::itdnet()
        .args(["map", "build", "--seq", "00", "--descriptor", "scancontext"])
        .args(["--keep-scans", "--dataset"])
        .arg(dir)
        .arg("--out")
        .arg(maps)
        .output()
        .unwrap()
}

#[test]
fn a_build_that_keeps_scans_adds_them_a_chunk_at_a_time_and_a_stopped_one_resumes() {
    // The last of 71 frames holds no return (every point at the origin, as drivers write
    // "no return"): the build stops there, naming it, with the first 64 (one chunk) in the map.
    let dir = tempfile::tempdir().unwrap();
    let velodyne = seventy_one_frames(dir.path());
    let last = velodyne.join("000070.bin");
    let whole = std::fs::read(&last).unwrap();
    std::fs::write(&last, vec![0u8; whole.len()]).unwrap();
    let maps = dir.path().join("maps");
    let stopped = build_keeping_scans(dir.path(), &maps);
    assert!(!stopped.status.success());
    let stderr = String::from_utf8_lossy(&stopped.stderr);
    assert!(
        stderr.contains("000070.bin (remove or replace it)"),
        "{stderr}"
    );
    assert_eq!(
        itdnet::map::Maps::open(&maps).unwrap().len("00").unwrap(),
        64
    );

    std::fs::write(&last, whole).unwrap();
    let resumed = build_keeping_scans(dir.path(), &maps);
    assert!(resumed.status.success(), "{resumed:?}");
    let report: serde_json::Value = serde_json::from_slice(&resumed.stdout).unwrap();
    assert_eq!(
        (report["added"].as_u64(), report["present"].as_u64()),
        (Some(7), Some(64))
    );
    assert_eq!(report["total"].as_u64(), Some(71));
}

#[test]
fn a_build_refuses_a_scan_file_cut_short_before_it_describes_any() {
    let dir = tempfile::tempdir().unwrap();
    let velodyne = seventy_one_frames(dir.path());
    let last = velodyne.join("000070.bin");
    let whole = std::fs::read(&last).unwrap();
    std::fs::write(&last, &whole[..whole.len() - 3]).unwrap();
    let maps = dir.path().join("maps");
    let refused = build_keeping_scans(dir.path(), &maps);
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(
        stderr.contains("000070.bin") && stderr.contains("bytes left over"),
        "{stderr}"
    );
    let store = itdnet::map::Maps::open(&maps).unwrap();
    assert!(
        store.len("00").is_err(),
        "no map is made of a sequence refused"
    );
}
