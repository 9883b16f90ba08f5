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
