//! Synthetic scans for the models' tests.

use crate::lidar::points::{Point, PointCloud};

/// One point per (range, reflectance) pair, straight ahead and slightly down so that no
/// two share a direction: a beam each.
pub(crate) fn beams(ranges: &[f64], reflectance: f32) -> PointCloud {
    PointCloud::new(
        ranges
            .iter()
            .enumerate()
            .map(|(i, &r)| {
                let yaw = i as f64 * 1e-3;
                let pitch: f64 = -0.05;
                Point {
                    x: (r * pitch.cos() * yaw.cos()) as f32,
                    y: (r * pitch.cos() * yaw.sin()) as f32,
                    z: (r * pitch.sin()) as f32,
                    intensity: reflectance,
                }
            })
            .collect(),
    )
}

/// `rings` rings of `per_ring` points, starting at azimuth `start` (rad).
pub(crate) fn ordered_scan(rings: usize, per_ring: usize, start: f64) -> PointCloud {
    let mut points = Vec::new();
    for ring in 0..rings {
        let pitch = 0.03 - ring as f64 * 0.007;
        for k in 0..per_ring {
            let yaw = start + std::f64::consts::TAU * k as f64 / per_ring as f64;
            points.push(Point {
                x: (20.0 * pitch.cos() * yaw.cos()) as f32,
                y: (20.0 * pitch.cos() * yaw.sin()) as f32,
                z: (20.0 * pitch.sin()) as f32,
                intensity: 0.5,
            });
        }
    }
    PointCloud::new(points)
}

/// Asserts that `q` lies in the direction of `p` (to float precision).
pub(crate) fn assert_same_direction(q: &Point, p: &Point) {
    let (rq, rp) = (q.range(), p.range());
    for (a, b) in [
        (q.x / rq, p.x / rp),
        (q.y / rq, p.y / rp),
        (q.z / rq, p.z / rp),
    ] {
        assert!((a - b).abs() < 1e-6, "{q:?} from {p:?}");
    }
}

/// Ranges from `from` to `to` in steps of `step`, m.
pub(crate) fn ranges(from: f64, to: f64, step: f64) -> Vec<f64> {
    let n = ((to - from) / step).round() as usize;
    (0..=n).map(|i| from + i as f64 * step).collect()
}
