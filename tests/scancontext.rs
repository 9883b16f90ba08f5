//! Scan Context on a real KITTI scan: the scan rotated about z by k sectors is found at
//! distance ~0 with yaw k x 6 deg, and two different places are far apart.

mod common;

use itdnet::descriptor::scancontext::ScanContext;
use itdnet::descriptor::{Describe, Rank};
use itdnet::lidar::points::{self, Format, Limits, PointCloud};

fn real_scan(index: usize) -> PointCloud {
    let (_, _, path) = &common::real_scans()[index];
    points::read(path, Format::KittiBin, Limits::default()).unwrap()
}

fn rotated(cloud: &PointCloud, deg: f64) -> PointCloud {
    let (sin, cos) = deg.to_radians().sin_cos();
    let mut out = cloud.clone();
    for p in &mut out.points {
        let (x, y) = (p.x as f64, p.y as f64);
        p.x = (x * cos - y * sin) as f32;
        p.y = (x * sin + y * cos) as f32;
    }
    out
}

#[test]
fn real_scan_rotated_by_k_sectors_is_found_at_distance_zero_with_yaw_k_times_6_deg() {
    let mut sc = ScanContext::default();
    let scan = real_scan(0);
    let map = sc.describe(&scan).unwrap();
    for k in [1i32, 5, 17, 30, -12] {
        let query = sc.describe(&rotated(&scan, k as f64 * 6.0)).unwrap();
        let found = sc.distance(&query, &map);
        // Points within float rounding of a sector edge may change sides: ~0, not 0.
        assert!(found.distance < 0.01, "k {k}: {found:?}");
        let expected = if k == 30 { 180.0 } else { k as f32 * 6.0 };
        assert_eq!(found.yaw_deg, Some(expected), "k {k}");
    }
}

#[test]
fn scans_of_different_places_are_far_apart() {
    let mut sc = ScanContext::default();
    // real_scans() is sorted: 00/000000, 00/000005, 05/000000, 07/000000.
    let a = sc.describe(&real_scan(0)).unwrap();
    let b = sc.describe(&real_scan(2)).unwrap();
    let found = sc.distance(&a, &b);
    assert!(found.distance > 0.13, "{found:?}");
}

#[test]
fn a_query_reranks_the_whole_of_a_small_map_whatever_the_ring_keys_say() {
    use itdnet::map::{MapSpec, Maps};
    use itdnet::place::query::answer;

    let sc = ScanContext::default();
    // 60 random "places" (heights 0-2 m in every bin), then a query of place 17 whose two
    // nearest rings are buried under snow returns (4 m everywhere): its ring key moves far
    // from place 17's, while the column-shift distance, over all 20 rings, still finds it.
    let places: Vec<Vec<f32>> = common::unit_vectors(60, sc.dim(), 5)
        .chunks_exact(sc.dim())
        .map(|m| m.iter().map(|v| 2.0 * v.abs() / (v.abs() + 0.05)).collect())
        .collect();
    let mut query = places[17].clone();
    query[..2 * 60].iter_mut().for_each(|v| *v = 4.0);
    let dir = tempfile::tempdir().unwrap();
    let mut maps = Maps::create_or_open(dir.path()).unwrap();
    maps.ensure_map("m", &MapSpec::exact("scancontext", sc.key_dim()))
        .unwrap();
    let scans: Vec<_> = places
        .iter()
        .enumerate()
        .map(|(i, m)| common::numbered_scan(i, sc.key(m), Some(m.clone())))
        .collect();
    maps.add("m", &scans).unwrap();
    let by_key = maps.search("m", &sc.key(&query), 10).unwrap();
    assert!(
        by_key.iter().all(|hit| hit.place.frame_id != "17"),
        "the test needs place 17 outside the 10 nearest ring keys"
    );
    let found = answer(&mut maps, "m", &sc, &query, 1, None).unwrap();
    assert_eq!(found.places[0].place.frame_id, "17");
}
