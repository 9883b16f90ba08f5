//! The decoders never panic: arbitrary bytes, and corruptions of valid files, give a
//! cloud or a typed error.

mod common;

use std::sync::LazyLock;

use itdnet::lidar::points::{Format, Limits, decode, encode_kitti};
use itdnet::lidar::points::{Point, PointCloud};
use proptest::prelude::*;

const FORMATS: [Format; 6] = [
    Format::KittiBin,
    Format::BoreasBin,
    Format::Pcd,
    Format::Ply,
    Format::Npy,
    Format::PointCloud2,
];

/// A valid PointCloud2 of 3 rows of 4 points, as rosbags serializes it.
static POINTCLOUD2: LazyLock<Vec<u8>> = LazyLock::new(|| {
    let points = (0..12)
        .map(|i| {
            let v = i as f32 * 2.0;
            Point {
                x: v,
                y: v + 0.5,
                z: v + 1.0,
                intensity: v + 1.5,
            }
        })
        .collect();
    common::pointcloud2_by_rosbags(&PointCloud::new(points), 3)
});

fn small_limits() -> Limits {
    Limits { max_points: 10_000 }
}

fn pcd_header(points: usize, data: &str) -> String {
    format!(
        "VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH {points}\nHEIGHT 1\nPOINTS {points}\nDATA {data}\n"
    )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        for format in FORMATS {
            let _ = decode(&bytes, format, small_limits());
        }
    }

    #[test]
    fn pcd_header_followed_by_arbitrary_body_never_panics(
        points in 0usize..50,
        ascii in any::<bool>(),
        body in proptest::collection::vec(any::<u8>(), 0..400),
    ) {
        let mut bytes = pcd_header(points, if ascii { "ascii" } else { "binary" }).into_bytes();
        bytes.extend_from_slice(&body);
        let _ = decode(&bytes, Format::Pcd, small_limits());
    }

    #[test]
    fn mutated_pcd_header_never_panics(
        cut in 0usize..140,
        byte in any::<u8>(),
        at in 0usize..140,
    ) {
        let mut bytes = (pcd_header(2, "binary")).into_bytes();
        bytes.extend_from_slice(&[0u8; 32]);
        if at < bytes.len() {
            bytes[at] = byte;
        }
        bytes.truncate(cut.min(bytes.len()));
        let _ = decode(&bytes, Format::Pcd, small_limits());
    }

    #[test]
    fn mutated_pointcloud2_never_panics(
        cut in 0usize..400,
        byte in any::<u8>(),
        at in 0usize..400,
    ) {
        let mut bytes = POINTCLOUD2.clone();
        if at < bytes.len() {
            bytes[at] = byte;
        }
        bytes.truncate(cut.min(bytes.len()));
        let _ = decode(&bytes, Format::PointCloud2, small_limits());
    }

    #[test]
    fn kitti_round_trip_of_finite_points(values in proptest::collection::vec(-1e6f32..1e6, 4..400)) {
        let points: Vec<Point> = values
            .chunks_exact(4)
            .map(|c| Point { x: c[0], y: c[1], z: c[2], intensity: c[3] })
            .collect();
        let cloud = PointCloud::new(points);
        prop_assert_eq!(decode(&encode_kitti(&cloud), Format::KittiBin, small_limits()).unwrap(), cloud);
    }
}
