//! Spherical range projection: a point cloud to a 2 x H x W range image and back.
//!
//! The specification is `docs/projection.md`; `training/itdnet_training/projection.py`
//! implements the same arithmetic in numpy, and both are checked against the same
//! golden fixtures. Angles come from [`atan2`], a polynomial evaluated in f64 with the
//! same operations in the same order in both languages, so the two implementations
//! choose the same pixel for every point, bit for bit (libm and numpy's vectorised
//! trigonometry differ in the last ulp, which would move points that sit on a pixel edge).

use std::f64::consts::{FRAC_PI_2, PI};

use thiserror::Error;

use super::points::{Point, PointCloud};
use super::sensor::{Sensor, UnknownSensor};

/// The value of both channels in a pixel no point fell into.
pub const EMPTY: f32 = -1.0;

/// Sensor geometry and the range image it is projected to; the model manifest stores it
/// as it is.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Projection {
    /// The sensor's name (a [`Sensor`]'s, for the projections derived from one).
    pub sensor: String,
    /// Upper edge of the vertical field of view, degrees.
    pub fov_up_deg: f64,
    /// Lower edge of the vertical field of view, degrees (negative is below the horizon).
    pub fov_down_deg: f64,
    /// Rows (beams).
    pub height: usize,
    /// Columns over 360 degrees of azimuth (a power of two keeps FFTs fast).
    pub width: usize,
    /// Points closer than this are dropped (returns from the vehicle itself), metres.
    pub r_min: f64,
    /// Points farther than this are dropped; the range channel is range / r_max, metres.
    pub r_max: f64,
    /// The intensity channel is intensity / intensity_scale, clamped to [0, 1].
    pub intensity_scale: f64,
}

impl From<Sensor> for Projection {
    /// The sensor's field, beams and range limits, on its range image's columns.
    fn from(sensor: Sensor) -> Self {
        let d = sensor.description();
        Self {
            sensor: d.name.into(),
            fov_up_deg: d.fov_up_deg,
            fov_down_deg: d.fov_down_deg,
            height: d.beams(),
            width: d.image_columns,
            r_min: d.min_range,
            r_max: d.max_range,
            intensity_scale: d.intensity_scale,
        }
    }
}

/// Why a projection specification was refused.
#[derive(Debug, Error, PartialEq)]
pub enum ProjectionError {
    /// No sensor has this name.
    #[error(transparent)]
    UnknownSensor(#[from] UnknownSensor),
    /// The parameters cannot describe an image.
    #[error("invalid projection: {0}")]
    Invalid(String),
}

impl Projection {
    /// The default sensor's: KITTI's HDL-64E, +3 to -25 deg, 64 x 1024.
    pub fn hdl64() -> Self {
        Sensor::Hdl64.into()
    }

    /// The projection of the sensor called `name`.
    pub fn preset(name: &str) -> Result<Self, ProjectionError> {
        Ok(name.parse::<Sensor>()?.into())
    }

    /// Refuses parameters that cannot describe an image.
    pub fn validate(&self) -> Result<(), ProjectionError> {
        let invalid = |why: &str| Err(ProjectionError::Invalid(why.to_owned()));
        if self.height == 0 || self.width == 0 {
            return invalid("height and width must be positive");
        }
        let field_ok = self.fov_down_deg >= -90.0
            && self.fov_down_deg < self.fov_up_deg
            && self.fov_up_deg <= 90.0;
        if !field_ok {
            return invalid("need -90 <= fov_down_deg < fov_up_deg <= 90");
        }
        if !(self.r_min >= 0.0 && self.r_max > self.r_min && self.r_max.is_finite()) {
            return invalid("need 0 <= r_min < r_max, finite");
        }
        if !(self.intensity_scale > 0.0 && self.intensity_scale.is_finite()) {
            return invalid("intensity_scale must be positive and finite");
        }
        Ok(())
    }

    fn fov_up(&self) -> f64 {
        self.fov_up_deg * PI / 180.0
    }

    fn fov(&self) -> f64 {
        (self.fov_up_deg - self.fov_down_deg) * PI / 180.0
    }

    /// The elevation of row `row`'s centre, radians: the direction [`Projection::unproject`]
    /// gives its pixels.
    pub fn row_elevation(&self, row: usize) -> f64 {
        self.fov_up() - (row as f64 + 0.5) / self.height as f64 * self.fov()
    }

    /// Every row's elevation, top row first, in f32: the LPR graph's `row_elevation` input,
    /// by which its bird's-eye branch recovers heights over this projection's own field.
    pub fn row_elevations(&self) -> Vec<f32> {
        (0..self.height)
            .map(|row| self.row_elevation(row) as f32)
            .collect()
    }

    /// The pixel (row, column) a point falls into and its range, or `None` when its range
    /// is outside [r_min, r_max]. Rows outside the vertical field are clamped to the edge
    /// rows, as OverlapTransformer does (KITTI has returns up to ~5 deg above +3 deg).
    pub fn pixel(&self, p: &Point) -> Option<(usize, usize, f64)> {
        let (k, r) = Geometry::new(self).pixel_index(p.x as f64, p.y as f64, p.z as f64);
        (k >= 0.0).then(|| (k as usize / self.width, k as usize % self.width, r))
    }

    /// Projects a cloud: per pixel the nearest point wins; of equally near points the
    /// first in the cloud wins.
    pub fn project(&self, cloud: &PointCloud) -> RangeImage {
        let (h, w) = (self.height, self.width);
        let geometry = Geometry::new(self);
        // The two halves of a large cloud on two threads (a query's latency: 2.3 ms for a
        // KITTI scan on one core), then merged; the first half's point wins a tie, as the
        // first in one pass would.
        let points = &cloud.points;
        let (nearest, source) = match points.len() >= PARALLEL_POINTS {
            false => geometry.scatter(points, 0, h * w),
            true => {
                let half = points.len().div_ceil(2 * CHUNK) * CHUNK;
                let ((mut nearest, mut source), (later, later_source)) = rayon::join(
                    || geometry.scatter(&points[..half], 0, h * w),
                    || geometry.scatter(&points[half..], half, h * w),
                );
                for k in 0..h * w {
                    if later[k] < nearest[k] {
                        nearest[k] = later[k];
                        source[k] = later_source[k];
                    }
                }
                (nearest, source)
            }
        };
        let mut data = vec![EMPTY; 2 * h * w];
        let (range, intensity) = data.split_at_mut(h * w);
        for k in 0..h * w {
            if source[k] != u32::MAX {
                let p = &cloud.points[source[k] as usize];
                range[k] = (nearest[k] / self.r_max) as f32;
                intensity[k] = (p.intensity as f64 / self.intensity_scale).clamp(0.0, 1.0) as f32;
            }
        }
        RangeImage {
            height: h,
            width: w,
            data,
        }
    }

    /// The inverse: one point per pixel whose range lies in [r_min, r_max], at the pixel's
    /// centre direction. Restored images are unprojected the same way, so a network
    /// output below r_min or above r_max (or [`EMPTY`]) yields no point.
    pub fn unproject(&self, image: &RangeImage) -> PointCloud {
        let (h, w) = (image.height, image.width);
        let mut points = Vec::new();
        for row in 0..h {
            let pitch = self.row_elevation(row);
            for col in 0..w {
                let r = image.range(row, col) as f64 * self.r_max;
                if !(r >= self.r_min && r <= self.r_max) {
                    continue;
                }
                let yaw = PI * (1.0 - 2.0 * (col as f64 + 0.5) / w as f64);
                points.push(Point {
                    x: (r * pitch.cos() * yaw.cos()) as f32,
                    y: (r * pitch.cos() * yaw.sin()) as f32,
                    z: (r * pitch.sin()) as f32,
                    intensity: (image.intensity(row, col).max(0.0) as f64 * self.intensity_scale)
                        as f32,
                });
            }
        }
        PointCloud::new(points)
    }
}

/// Points whose pixels are computed together before they are scattered.
const CHUNK: usize = 64;

/// Clouds of at least this many points are projected in two halves on two threads.
const PARALLEL_POINTS: usize = 16_384;

/// The projection's constants, derived once per scan.
struct Geometry {
    fov_up: f64,
    /// W / (2 pi) and H / fov: multiplications by these replace two divisions per point.
    columns_per_rad: f64,
    rows_per_rad: f64,
    r_min: f64,
    r_max: f64,
    columns: f64,
    last_row: f64,
    last_col: f64,
}

impl Geometry {
    fn new(spec: &Projection) -> Self {
        Self {
            fov_up: spec.fov_up(),
            columns_per_rad: spec.width as f64 / (2.0 * PI),
            rows_per_rad: spec.height as f64 / spec.fov(),
            r_min: spec.r_min,
            r_max: spec.r_max,
            columns: spec.width as f64,
            last_row: (spec.height - 1) as f64,
            last_col: (spec.width - 1) as f64,
        }
    }

    /// Per pixel of a `pixels`-pixel image, the range of the nearest of `points` and its
    /// index in the cloud (`first` is the index of `points[0]`); infinity and `u32::MAX`
    /// where none fell. Pixel indices first, in a loop without branches that the compiler
    /// vectorises; then the scatter, which is serial.
    fn scatter(&self, points: &[Point], first: usize, pixels: usize) -> (Vec<f64>, Vec<u32>) {
        let mut nearest = vec![f64::INFINITY; pixels];
        let mut source = vec![u32::MAX; pixels];
        let (mut xs, mut ys, mut zs) = ([0f64; CHUNK], [0f64; CHUNK], [0f64; CHUNK]);
        let (mut ks, mut rs) = ([0f64; CHUNK], [0f64; CHUNK]);
        for (c, chunk) in points.chunks(CHUNK).enumerate() {
            // Independent points side by side in plain arrays: the compiler runs them in
            // SIMD lanes, which hides the latency of each point's long dependency chain.
            for (j, p) in chunk.iter().enumerate() {
                (xs[j], ys[j], zs[j]) = (p.x as f64, p.y as f64, p.z as f64);
            }
            for j in 0..CHUNK {
                (ks[j], rs[j]) = self.pixel_index(xs[j], ys[j], zs[j]);
            }
            for j in 0..chunk.len() {
                let (k, r) = (ks[j], rs[j]);
                if k >= 0.0 && r < nearest[k as usize] {
                    nearest[k as usize] = r;
                    source[k as usize] = (first + c * CHUNK + j) as u32;
                }
            }
        }
        (nearest, source)
    }

    /// Row-major pixel index (an integer in f64, -1 for none) and range of a point;
    /// branch-free.
    #[inline(always)]
    fn pixel_index(&self, x: f64, y: f64, z: f64) -> (f64, f64) {
        let rho = (x * x + y * y).sqrt();
        let r = (x * x + y * y + z * z).sqrt();
        let yaw = atan2(y, x);
        let pitch = atan2(z, rho);
        let u = (PI - yaw) * self.columns_per_rad;
        let v = (self.fov_up - pitch) * self.rows_per_rad;
        let col = u.floor().max(0.0).min(self.last_col);
        let row = v.floor().max(0.0).min(self.last_row);
        let k = row * self.columns + col;
        let inside = r >= self.r_min && r <= self.r_max;
        (if inside { k } else { -1.0 }, r)
    }
}

/// A projected scan: channel 0 is range / r_max, channel 1 is normalised intensity,
/// both [`EMPTY`] where no point fell.
#[derive(Clone, Debug, PartialEq)]
pub struct RangeImage {
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// 2 x height x width values, channel-major (C, H, W) as the networks take them.
    pub data: Vec<f32>,
}

impl RangeImage {
    /// Normalised range at a pixel.
    pub fn range(&self, row: usize, col: usize) -> f32 {
        self.data[row * self.width + col]
    }

    /// Normalised intensity at a pixel.
    pub fn intensity(&self, row: usize, col: usize) -> f32 {
        self.data[self.height * self.width + row * self.width + col]
    }

    /// Share of pixels holding a point.
    pub fn valid_share(&self) -> f64 {
        let valid = self.data[..self.height * self.width]
            .iter()
            .filter(|&&v| v != EMPTY)
            .count();
        valid as f64 / (self.height * self.width) as f64
    }
}

/// Coefficients c0..c9 of atan(t) / t as a polynomial in s = t^2 on t in [0, 1], a
/// least-squares fit on Chebyshev nodes; the maximum error is 2.1e-9 rad (a pixel of a
/// 1024-column image is 6.1e-3 rad). Shared with `projection.py`.
const ATAN_COEFFS: [f64; 10] = [
    0.9999999990537065,
    -0.3333329671515482,
    0.19998542266985928,
    -0.14264389793838728,
    0.10953449852559692,
    -0.08407879226728915,
    0.05804045200157317,
    -0.03126450656077119,
    0.010962443145423287,
    -0.001804490181199415,
];

/// atan2(y, x) in (-pi, pi] by octant reduction and [`ATAN_COEFFS`]; 0 at the origin.
/// Written with selects rather than branches: the octant of a LiDAR point is random
/// from one point to the next, and mispredicted branches would dominate the projection.
#[inline(always)]
pub fn atan2(y: f64, x: f64) -> f64 {
    let (ax, ay) = (x.abs(), y.abs());
    let swap = ay > ax;
    let num = if swap { ax } else { ay };
    let den = if swap { ay } else { ax };
    // 0 / 0 only at the origin, where the select below returns 0.
    let t = num / den;
    let s = t * t;
    let mut p = ATAN_COEFFS[9];
    for c in ATAN_COEFFS[..9].iter().rev() {
        p = p * s + c;
    }
    let a = p * t;
    let a = if swap { FRAC_PI_2 - a } else { a };
    let a = if x < 0.0 { PI - a } else { a };
    let a = if y < 0.0 { -a } else { a };
    if den == 0.0 { 0.0 } else { a }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(x: f32, y: f32, z: f32, intensity: f32) -> Point {
        Point { x, y, z, intensity }
    }

    #[test]
    fn polynomial_atan2_matches_libm_everywhere() {
        let mut worst: f64 = 0.0;
        for i in 0..=2000 {
            let a = (i as f64 / 1000.0 - 1.0) * PI;
            for r in [1e-3, 1.0, 80.0] {
                let (y, x) = (r * a.sin(), r * a.cos());
                worst = worst.max((atan2(y, x) - y.atan2(x)).abs());
            }
        }
        assert!(worst < 3e-9, "worst error {worst}");
        assert_eq!(atan2(0.0, -1.0), PI);
        assert_eq!(atan2(0.0, 0.0), 0.0);
    }

    #[test]
    fn forward_point_lands_in_the_middle_column() {
        let spec = Projection::hdl64();
        let (row, col, r) = spec.pixel(&point(10.0, 0.0, 0.0, 0.5)).unwrap();
        assert_eq!(col, spec.width / 2);
        // 0 deg is 3/28 of the way down a +3..-25 deg field.
        assert_eq!(row, (3.0 / 28.0 * 64.0f64).floor() as usize);
        assert_eq!(r, 10.0);
    }

    #[test]
    fn left_point_is_left_of_centre_and_behind_wraps_to_the_edges() {
        let spec = Projection::hdl64();
        let left = spec.pixel(&point(0.0, 10.0, 0.0, 0.0)).unwrap().1;
        assert_eq!(left, spec.width / 4);
        let behind = spec.pixel(&point(-10.0, 0.0, 0.0, 0.0)).unwrap().1;
        assert_eq!(behind, 0);
        let behind_right = spec.pixel(&point(-10.0, -1e-4, 0.0, 0.0)).unwrap().1;
        assert_eq!(behind_right, spec.width - 1);
    }

    #[test]
    fn points_outside_range_limits_are_dropped_and_outside_fov_clamped() {
        let spec = Projection::hdl64();
        assert!(spec.pixel(&point(1.0, 0.0, 0.0, 0.0)).is_none());
        assert!(spec.pixel(&point(81.0, 0.0, 0.0, 0.0)).is_none());
        assert_eq!(spec.pixel(&point(10.0, 0.0, 5.0, 0.0)).unwrap().0, 0);
        assert_eq!(spec.pixel(&point(10.0, 0.0, -9.0, 0.0)).unwrap().0, 63);
    }

    #[test]
    fn nearest_point_wins_and_first_wins_a_tie() {
        let spec = Projection::hdl64();
        let cloud = PointCloud::new(vec![
            point(20.0, 0.0, 0.0, 0.1),
            point(10.0, 0.0, 0.0, 0.2),
            point(10.0, 0.0, 0.0, 0.3),
        ]);
        let image = spec.project(&cloud);
        let (row, col, _) = spec.pixel(&cloud.points[0]).unwrap();
        assert_eq!(image.range(row, col), (10.0 / 80.0) as f32);
        assert_eq!(image.intensity(row, col), 0.2);
        assert_eq!(image.data.iter().filter(|&&v| v != EMPTY).count(), 2);
    }

    #[test]
    fn a_large_cloud_projected_in_two_halves_is_the_one_pass_image_ties_to_the_first_half() {
        let spec = Projection::hdl64();
        // A ring of points, then the same ring again with other intensities: every pixel's
        // nearest points tie across the two halves, and the first copy must win.
        let ring: Vec<Point> = (0..PARALLEL_POINTS)
            .map(|i| {
                let yaw = i as f32 * 0.001;
                point(
                    15.0 * yaw.cos(),
                    15.0 * yaw.sin(),
                    (i % 50) as f32 * 0.1 - 3.0,
                    0.25,
                )
            })
            .collect();
        let again = ring.iter().map(|p| Point {
            intensity: 0.75,
            ..*p
        });
        let cloud = PointCloud::new(ring.iter().copied().chain(again).collect());
        let image = spec.project(&cloud);
        let (nearest, source) =
            Geometry::new(&spec).scatter(&cloud.points, 0, spec.height * spec.width);
        for k in 0..spec.height * spec.width {
            match source[k] {
                u32::MAX => assert_eq!(image.data[k], EMPTY),
                s => {
                    assert!((s as usize) < PARALLEL_POINTS);
                    assert_eq!(image.data[k], (nearest[k] / spec.r_max) as f32);
                    assert_eq!(image.data[spec.height * spec.width + k], 0.25);
                }
            }
        }
    }

    #[test]
    fn unproject_returns_points_near_the_originals() {
        let spec = Projection::hdl64();
        let cloud = PointCloud::new(vec![
            point(10.0, 5.0, -1.0, 0.5),
            point(-30.0, 2.0, 0.5, 1.0),
        ]);
        let back = spec.unproject(&spec.project(&cloud));
        assert_eq!(back.points.len(), 2);
        for original in &cloud.points {
            let nearest = back
                .points
                .iter()
                .map(|q| {
                    ((q.x - original.x).powi(2)
                        + (q.y - original.y).powi(2)
                        + (q.z - original.z).powi(2))
                    .sqrt()
                })
                .fold(f32::INFINITY, f32::min);
            // Half a pixel diagonal at this range: 0.44 deg x 0.18 deg at <= 30 m.
            assert!(nearest < 0.13 * original.range() / 10.0 + 0.05, "{nearest}");
        }
    }

    #[test]
    fn unknown_sensor_and_bad_parameters_are_refused() {
        assert!(matches!(
            Projection::preset("vlp32"),
            Err(ProjectionError::UnknownSensor(_))
        ));
        let mut spec = Projection::hdl64();
        spec.fov_up_deg = -30.0;
        assert!(spec.validate().is_err());
        for sensor in Sensor::ALL {
            Projection::from(sensor).validate().unwrap();
        }
    }
}
