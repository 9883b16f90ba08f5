//! Scan Context (Kim & Kim, IROS 2018): the training-free baseline, written from the
//! facts in `../shared/reference/PEERS.md` (its code is CC BY-NC-SA and was not used).
//!
//! A scan becomes a rings x sectors matrix over the ground plane (20 x 60 over 80 m by
//! default): each bin holds the largest height above the ground (z + sensor height) of
//! the points that fall in it, 0 when none does. Rotating the sensor about z rolls the
//! matrix's columns, so two scans are compared over every column shift: the distance is
//! 1 - the mean cosine of the columns non-empty in both, minimised over shifts, and the
//! best shift is the relative yaw (6 deg a sector). All shifts come at once from FFT
//! circular cross-correlations along the sectors, exactly, in O(R S log S).
//!
//! The ring key (each ring's mean) does not change under rotation; a map indexes it to
//! find candidates, and a query re-ranks them with the full distance.

use std::f64::consts::PI;
use std::sync::Arc;

use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

use super::{Comparison, Describe, DescribeError, Rank};
use crate::lidar::points::PointCloud;
use crate::lidar::projection::atan2;

/// The name maps record.
pub const NAME: &str = "scancontext";

/// The usual match threshold on the distance (PEERS.md: 0.1 to 0.2).
pub const THRESHOLD: f32 = 0.13;

/// Ring-key candidates a query re-ranks by the full distance: every scan of a map up to
/// this size, as `itdnet eval` ranks them (the original's 10 lost most true matches under
/// weather, `place::query`); beyond, the nearest ring keys, at a cost linear in this
/// (BENCHMARKS.md, "Scan Context queries").
pub const RERANK_DEPTH: usize = 2000;

/// Returns nearer than this (metres from the sensor) are no part of the scene: no LiDAR
/// measures so close, and Ouster's and Livox's drivers write (0, 0, 0) for "no return",
/// which would put one false height in the same bin of every scan.
const NO_RETURN_M: f32 = 0.1;

/// The Scan Context descriptor with its geometry and FFT plans.
#[derive(Clone)]
pub struct ScanContext {
    rings: usize,
    sectors: usize,
    max_range: f32,
    sensor_height: f32,
    forward: Arc<dyn Fft<f64>>,
    inverse: Arc<dyn Fft<f64>>,
}

impl Default for ScanContext {
    /// The paper's geometry: 20 rings x 60 sectors over 80 m, sensor 2 m above ground.
    fn default() -> Self {
        Self::new(20, 60, 80.0, 2.0)
    }
}

impl ScanContext {
    /// A Scan Context of `rings` x `sectors` bins out to `max_range` metres, for a sensor
    /// `sensor_height` metres above the ground.
    pub fn new(rings: usize, sectors: usize, max_range: f32, sensor_height: f32) -> Self {
        let mut planner = FftPlanner::new();
        Self {
            rings,
            sectors,
            max_range,
            sensor_height,
            forward: planner.plan_fft_forward(sectors),
            inverse: planner.plan_fft_inverse(sectors),
        }
    }

    /// The rings x sectors matrix, row-major (ring 0 nearest, sector 0 starting behind
    /// the sensor at -180 deg, sectors counter-clockwise).
    pub fn matrix(&self, cloud: &PointCloud) -> Vec<f32> {
        let (rings, sectors) = (self.rings, self.sectors);
        let mut bins = vec![0.0f32; rings * sectors];
        let ring_width = self.max_range / rings as f32;
        let sector_width = 2.0 * PI / sectors as f64;
        for p in &cloud.points {
            if p.range() < NO_RETURN_M {
                continue;
            }
            let r = (p.x * p.x + p.y * p.y).sqrt();
            // A return as far above or below as the matrix reaches out is no part of the
            // scene it describes (and a height of 1e30 would overflow the distances).
            if r >= self.max_range || p.z.abs() >= self.max_range {
                continue;
            }
            let ring = ((r / ring_width) as usize).min(rings - 1);
            // atan2 is in (-pi, pi]: +pi lands on sector `sectors`, the same direction
            // as sector 0.
            let angle = atan2(p.y as f64, p.x as f64) + PI;
            let sector = (angle / sector_width) as usize % sectors;
            let bin = &mut bins[ring * sectors + sector];
            *bin = bin.max(p.z + self.sensor_height);
        }
        bins
    }

    /// Each ring's mean over its sectors: the rotation-invariant key.
    pub fn ring_key(&self, matrix: &[f32]) -> Vec<f32> {
        matrix
            .chunks_exact(self.sectors)
            .map(|ring| ring.iter().sum::<f32>() / self.sectors as f32)
            .collect()
    }

    /// The distance between two matrices, minimised over column shifts, and the yaw of
    /// the best shift. Columns empty in either matrix do not count; two matrices with no
    /// column non-empty in both are at distance 1.
    pub fn distance(&self, query: &[f32], candidate: &[f32]) -> Comparison {
        let (q_columns, q_mask) = self.unit_columns(query);
        let (c_columns, c_mask) = self.unit_columns(candidate);
        // cosines[s] = sum over columns c of <candidate_c, query_(c + s)>: one
        // cross-correlation per ring, summed in the frequency domain.
        let mut spectrum = vec![Complex::default(); self.sectors];
        for (q, c) in q_columns.iter().zip(&c_columns) {
            for (acc, (q, c)) in spectrum.iter_mut().zip(q.iter().zip(c)) {
                *acc += c.conj() * q;
            }
        }
        let cosines = self.inverse_real(spectrum);
        let common: Vec<Complex<f64>> = c_mask
            .iter()
            .zip(&q_mask)
            .map(|(c, q)| c.conj() * q)
            .collect();
        let common = self.inverse_real(common);
        let mut best = (1.0, 0);
        for (shift, (&cos, &n)) in cosines.iter().zip(&common).enumerate() {
            let n = n.round();
            if n >= 1.0 {
                let distance = 1.0 - cos / n;
                if distance < best.0 {
                    best = (distance, shift);
                }
            }
        }
        let sector_deg = 360.0 / self.sectors as f32;
        let yaw = best.1 as f32 * sector_deg;
        Comparison {
            distance: best.0.max(0.0) as f32,
            yaw_deg: Some(if yaw > 180.0 { yaw - 360.0 } else { yaw }),
        }
    }

    /// The spectra (along sectors) of each ring of the matrix with every column scaled
    /// to unit length, and the spectrum of the mask of non-empty columns.
    fn unit_columns(&self, matrix: &[f32]) -> (Vec<Vec<Complex<f64>>>, Vec<Complex<f64>>) {
        let (rings, sectors) = (self.rings, self.sectors);
        let norms: Vec<f64> = (0..sectors)
            .map(|s| {
                (0..rings)
                    .map(|r| (matrix[r * sectors + s] as f64).powi(2))
                    .sum::<f64>()
                    .sqrt()
            })
            .collect();
        let scale = |s: usize| if norms[s] > 0.0 { 1.0 / norms[s] } else { 0.0 };
        let columns = matrix
            .chunks_exact(sectors)
            .map(|ring| {
                let row = ring
                    .iter()
                    .enumerate()
                    .map(|(s, &v)| Complex::new(v as f64 * scale(s), 0.0))
                    .collect();
                self.forward_of(row)
            })
            .collect();
        let mask = (0..sectors)
            .map(|s| Complex::new(if norms[s] > 0.0 { 1.0 } else { 0.0 }, 0.0))
            .collect();
        (columns, self.forward_of(mask))
    }

    fn forward_of(&self, mut buffer: Vec<Complex<f64>>) -> Vec<Complex<f64>> {
        self.forward.process(&mut buffer);
        buffer
    }

    /// The inverse transform's real part, scaled by 1 / n (rustfft does not scale).
    fn inverse_real(&self, mut buffer: Vec<Complex<f64>>) -> Vec<f64> {
        self.inverse.process(&mut buffer);
        let n = self.sectors as f64;
        buffer.iter().map(|v| v.re / n).collect()
    }
}

impl Rank for ScanContext {
    fn name(&self) -> &'static str {
        NAME
    }

    fn threshold(&self) -> f32 {
        THRESHOLD
    }

    fn key(&self, descriptor: &[f32]) -> Vec<f32> {
        self.ring_key(descriptor)
    }

    fn compare(&self, query: &[f32], candidate: &[f32]) -> Option<Comparison> {
        Some(self.distance(query, candidate))
    }

    fn rerank_depth(&self) -> usize {
        RERANK_DEPTH
    }
}

impl Describe for ScanContext {
    fn dim(&self) -> usize {
        self.rings * self.sectors
    }

    /// The rings x sectors matrix; refused when no bin holds a point above the ground.
    fn describe(&mut self, cloud: &PointCloud) -> Result<Vec<f32>, DescribeError> {
        self.checked_matrix(cloud)
    }

    /// Scans in parallel: one matrix needs no state but the geometry.
    fn describe_batch(&mut self, clouds: &[PointCloud]) -> Result<Vec<Vec<f32>>, DescribeError> {
        let this = &*self;
        super::par_describe(clouds, |c| this.checked_matrix(c))
    }

    fn key_dim(&self) -> usize {
        self.rings
    }
}

impl ScanContext {
    /// [`ScanContext::matrix`], refused when no bin holds a point above the ground.
    fn checked_matrix(&self, cloud: &PointCloud) -> Result<Vec<f32>, DescribeError> {
        let matrix = self.matrix(cloud);
        if matrix.iter().all(|&v| v == 0.0) {
            return Err(DescribeError::NothingInRange {
                reason: format!(
                    "Scan Context bins points within {} m and above {} m below the sensor",
                    self.max_range, self.sensor_height
                ),
            });
        }
        Ok(matrix)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lidar::points::Point;

    /// Points at the centres of some bins, with heights that vary by bin: a scene with
    /// no rotational symmetry and no point near a bin boundary.
    fn scene(rotate_sectors: usize) -> PointCloud {
        let mut points = Vec::new();
        for ring in 0..20 {
            for sector in 0..60 {
                if (ring * 7 + sector * 3) % 5 == 0 {
                    continue;
                }
                let r = (ring as f64 + 0.5) * 4.0;
                let a = ((sector + rotate_sectors) as f64 + 0.5) * 6.0_f64.to_radians() - PI;
                let height = ((ring * 13 + sector * 29) % 17) as f32 * 0.3;
                points.push(Point {
                    x: (r * a.cos()) as f32,
                    y: (r * a.sin()) as f32,
                    z: height - 2.0,
                    intensity: 0.0,
                });
            }
        }
        PointCloud::new(points)
    }

    #[test]
    fn point_lands_in_its_ring_and_sector_with_height_above_ground() {
        let sc = ScanContext::default();
        // 10 m ahead (ring 2 of 4 m rings), 1 m below the sensor: 1 m above the ground.
        let cloud = PointCloud::new(vec![Point {
            x: 10.0,
            y: 0.0,
            z: -1.0,
            intensity: 0.0,
        }]);
        let m = sc.matrix(&cloud);
        // Straight ahead is 180 deg from sector 0's start: sector 30.
        assert_eq!(m[2 * 60 + 30], 1.0);
        assert_eq!(m.iter().filter(|&&v| v != 0.0).count(), 1);
    }

    #[test]
    fn a_point_as_far_above_as_the_rings_reach_is_left_out() {
        let sc = ScanContext::default();
        let point = |z| Point {
            x: 10.0,
            y: 0.0,
            z,
            intensity: 0.0,
        };
        let m = sc.matrix(&PointCloud::new(vec![point(-1.0), point(1e30)]));
        assert_eq!(m[2 * 60 + 30], 1.0);
        assert!(m.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn scene_rolled_by_k_sectors_is_found_at_zero_distance_with_yaw_k_times_6_deg() {
        let sc = ScanContext::default();
        let map = sc.matrix(&scene(0));
        for k in [0, 1, 7, 30, 45, 59] {
            let query = sc.matrix(&scene(k));
            let found = sc.distance(&query, &map);
            assert!(found.distance < 1e-6, "k {k}: {found:?}");
            let expected = if k > 30 {
                k as f32 * 6.0 - 360.0
            } else {
                k as f32 * 6.0
            };
            assert_eq!(found.yaw_deg, Some(expected), "k {k}");
        }
    }

    #[test]
    fn distance_counts_only_columns_non_empty_in_both() {
        let sc = ScanContext::new(2, 4, 8.0, 0.0);
        // Columns 0 and 1 match exactly; column 2 is empty in the candidate only.
        let query = [1.0, 1.0, 5.0, 0.0, 2.0, 1.0, 1.0, 0.0];
        let candidate = [1.0, 1.0, 0.0, 0.0, 2.0, 1.0, 0.0, 0.0];
        let found = sc.distance(&query, &candidate);
        assert!(found.distance < 1e-6, "{found:?}");
        assert_eq!(found.yaw_deg, Some(0.0));
    }

    #[test]
    fn orthogonal_columns_are_at_distance_one_and_empty_scans_too() {
        let sc = ScanContext::new(2, 1, 8.0, 0.0);
        assert_eq!(sc.distance(&[1.0, 0.0], &[0.0, 1.0]).distance, 1.0);
        assert_eq!(sc.distance(&[1.0, 0.0], &[0.0, 0.0]).distance, 1.0);
    }

    #[test]
    fn fft_distance_equals_the_brute_force_minimum_over_shifts() {
        let sc = ScanContext::default();
        let a = sc.matrix(&scene(0));
        let mut b = sc.matrix(&scene(11));
        b.iter_mut().step_by(7).for_each(|v| *v *= 0.5);
        let brute = (0..60)
            .map(|shift| {
                let (mut sum, mut n) = (0.0f64, 0);
                for c in 0..60 {
                    let q: Vec<f64> = (0..20)
                        .map(|r| a[r * 60 + (c + shift) % 60] as f64)
                        .collect();
                    let d: Vec<f64> = (0..20).map(|r| b[r * 60 + c] as f64).collect();
                    let (nq, nd) = (norm(&q), norm(&d));
                    if nq > 0.0 && nd > 0.0 {
                        sum += q.iter().zip(&d).map(|(x, y)| x * y).sum::<f64>() / (nq * nd);
                        n += 1;
                    }
                }
                1.0 - sum / n as f64
            })
            .fold(f64::INFINITY, f64::min);
        let found = sc.distance(&a, &b);
        assert!(
            (found.distance as f64 - brute).abs() < 1e-6,
            "{found:?} vs {brute}"
        );
    }

    fn norm(v: &[f64]) -> f64 {
        v.iter().map(|x| x * x).sum::<f64>().sqrt()
    }

    #[test]
    fn ring_key_does_not_change_under_rotation() {
        let sc = ScanContext::default();
        let a = sc.ring_key(&sc.matrix(&scene(0)));
        let b = sc.ring_key(&sc.matrix(&scene(23)));
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-5);
        }
    }

    #[test]
    fn scan_with_nothing_in_range_is_refused() {
        let far = PointCloud::new(vec![Point {
            x: 100.0,
            ..Point::default()
        }]);
        let err = ScanContext::default().describe(&far).unwrap_err();
        assert!(matches!(err, DescribeError::NothingInRange { .. }), "{err}");
    }

    #[test]
    fn returns_at_the_origin_are_no_returns() {
        let mut sc = ScanContext::default();
        let origin = PointCloud::new(vec![Point::default(); 3]);
        let err = sc.describe(&origin).unwrap_err();
        assert!(matches!(err, DescribeError::NothingInRange { .. }), "{err}");
        let mut marked = scene(0);
        marked.points.extend(origin.points);
        assert_eq!(sc.matrix(&marked), sc.matrix(&scene(0)));
    }
}
