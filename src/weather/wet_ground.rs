//! Wet ground: a water film on the road reflects part of the beam away (Fresnel, air to
//! water, n = 1.33), so ground returns darken, most at grazing incidence, and those that
//! fall below the detection threshold are lost.
//!
//! The film covers a share f = clip(h / 1.2 mm, 0, 1) of the ground. Where it lies, the
//! beam crosses the surface twice (in, and back out after the diffuse reflection from the
//! road), each time keeping 1 - R(theta) of its power; by reciprocity the way out is taken
//! at the same angle. So a ground return's reflectance scales by (1 - f) + f (1 - R)^2.
//! The ground: a plane fitted to the lowest return of each cell of a polar grid within
//! 40 m, refined per cell by that cell's lowest return where it lies near the plane (the
//! road bends farther out); returns within 0.2 m of their cell's ground level are ground.

use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

use super::{LABEL_SCENE, Output, Sensor, Severity, WeatherError, require};
use crate::lidar::points::{Point, PointCloud};
// The projection's polynomial atan2: within 2e-9 rad of libm's, several times faster.
use crate::lidar::projection::atan2;

/// Refractive index of water.
const WATER_INDEX: f64 = 1.33;
/// Film height at which the whole ground is covered, mm.
const FULL_COVER_MM: f64 = 1.2;
/// Returns this near the local ground level are ground, m.
const GROUND_TOLERANCE: f64 = 0.2;
/// The polar grid: sectors, and range bins of 2 m from 2 to 80 m.
const SECTORS: usize = 32;
const BIN_WIDTH: f64 = 2.0;
const BINS: usize = 39;
/// The plane is fitted to the cells nearer than this, m; the road bends farther out.
const PLANE_REACH: f64 = 40.0;
/// Residual limits of the successive refits, m: outliers (roofs of cars, multipath below
/// the road) leave the seeds step by step.
const REFIT_LIMITS: [f64; 4] = [1.0, 0.5, 0.25, 0.15];
/// A fitted plane steeper than this is no road, (rise over run).
const MAX_SLOPE: f64 = 0.27;
/// A cell's lowest return sets the cell's own ground level when it lies this near the
/// plane, m (on KITTI 00 the road beyond 40 m rises 0.2-0.3 m above the near plane).
const CELL_LEVEL_LIMIT: f64 = 0.5;

/// Wet-ground parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct WetGroundParams {
    /// Height of the water film, mm.
    pub water_height_mm: f64,
}

impl WetGroundParams {
    /// 0.2 / 1.0 / 1.2 mm of water.
    pub fn preset(severity: Severity) -> Self {
        Self {
            water_height_mm: severity.pick(0.2, 1.0, 1.2),
        }
    }

    pub(crate) fn validate(&self) -> Result<(), WeatherError> {
        require(
            (0.0..=10.0).contains(&self.water_height_mm),
            "water height (mm)",
            self.water_height_mm,
            "in [0, 10]",
        )
    }
}

/// The ground plane z = a x + b y + c.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Plane {
    a: f64,
    b: f64,
    c: f64,
}

impl Plane {
    fn residual(&self, p: &Point) -> f64 {
        p.z as f64 - (self.a * p.x as f64 + self.b * p.y as f64 + self.c)
    }

    fn unit_normal(&self) -> Vector3<f64> {
        Vector3::new(-self.a, -self.b, 1.0).normalize()
    }

    /// Least squares through `points`; `None` when they do not fix a plane.
    fn fit<'a>(points: impl Iterator<Item = &'a Point>) -> Option<Plane> {
        let (mut m, mut v) = (Matrix3::<f64>::zeros(), Vector3::<f64>::zeros());
        for p in points {
            let row = Vector3::new(p.x as f64, p.y as f64, 1.0);
            m += row * row.transpose();
            v += row * p.z as f64;
        }
        let [a, b, c] = m.lu().solve(&v)?.into();
        Some(Plane { a, b, c })
    }
}

/// The cell of the polar grid a point falls in.
fn cell(p: &Point) -> Option<usize> {
    let rho = (p.x as f64).hypot(p.y as f64);
    let bin = ((rho - 2.0) / BIN_WIDTH).floor();
    if !(0.0..BINS as f64).contains(&bin) {
        return None;
    }
    let yaw = atan2(p.y as f64, p.x as f64) + std::f64::consts::PI;
    let sector = ((yaw / std::f64::consts::TAU * SECTORS as f64) as usize).min(SECTORS - 1);
    Some(sector * BINS + bin as usize)
}

/// A scan's ground: a plane fitted near the sensor, and per cell of the polar grid how far
/// the ground there lies above it.
#[derive(Clone, Debug, PartialEq)]
struct Ground {
    plane: Plane,
    offset: Vec<Option<f64>>,
}

impl Ground {
    /// The ground of a scan whose points fall in `cells`, or `None` when it has no
    /// plausible one.
    fn find(cloud: &PointCloud, cells: &[Option<usize>]) -> Option<Ground> {
        let mut lowest: Vec<Option<&Point>> = vec![None; SECTORS * BINS];
        for (p, &cell) in cloud.points.iter().zip(cells) {
            if let Some(c) = cell
                && lowest[c].is_none_or(|q| p.z < q.z)
            {
                lowest[c] = Some(p);
            }
        }
        let mut seeds: Vec<&Point> = lowest
            .iter()
            .flatten()
            .copied()
            .filter(|p| (p.x as f64).hypot(p.y as f64) < PLANE_REACH)
            .collect();
        if seeds.len() < 3 {
            return None;
        }
        // Start level at the median height: robust to both kinds of outlier.
        seeds.sort_by(|p, q| p.z.total_cmp(&q.z));
        let mut plane = Plane {
            a: 0.0,
            b: 0.0,
            c: seeds[seeds.len() / 2].z as f64,
        };
        for limit in REFIT_LIMITS {
            seeds.retain(|p| plane.residual(p).abs() < limit);
            plane = Plane::fit(seeds.iter().copied())?;
        }
        if plane.a.hypot(plane.b) >= MAX_SLOPE {
            return None;
        }
        let offset = lowest
            .iter()
            .map(|p| {
                p.map(|p| plane.residual(p))
                    .filter(|r| r.abs() < CELL_LEVEL_LIMIT)
            })
            .collect();
        Some(Ground { plane, offset })
    }

    /// Whether `p`, in `cell`, is ground.
    fn contains(&self, p: &Point, cell: Option<usize>) -> bool {
        let level = cell.and_then(|c| self.offset[c]).unwrap_or(0.0);
        (self.plane.residual(p) - level).abs() < GROUND_TOLERANCE
    }
}

/// Unpolarised Fresnel reflectance from air into a medium of index `n` at incidence cosine
/// `cos_i`.
fn fresnel(cos_i: f64, n: f64) -> f64 {
    let cos_t = (1.0 - (1.0 - cos_i * cos_i) / (n * n)).sqrt();
    let s = ((cos_i - n * cos_t) / (cos_i + n * cos_t)).powi(2);
    let p = ((cos_t - n * cos_i) / (cos_t + n * cos_i)).powi(2);
    (s + p) / 2.0
}

pub(crate) fn apply(
    cloud: &PointCloud,
    params: &WetGroundParams,
    sensor: &Sensor,
    out: &mut Output,
) {
    let cells: Vec<Option<usize>> = cloud.points.iter().map(cell).collect();
    let Some(ground) = Ground::find(cloud, &cells) else {
        tracing::warn!("wet ground: no ground plane found, the scan is left dry");
        for (i, p) in cloud.points.iter().enumerate() {
            out.push(*p, LABEL_SCENE, i);
        }
        return;
    };
    let cover = (params.water_height_mm / FULL_COVER_MM).clamp(0.0, 1.0);
    let normal = ground.plane.unit_normal();
    let detection = sensor.detection_power();
    for (i, (p, &cell)) in cloud.points.iter().zip(&cells).enumerate() {
        if !ground.contains(p, cell) {
            out.push(*p, LABEL_SCENE, i);
            continue;
        }
        let r = p.range() as f64;
        let direction = Vector3::new(p.x as f64, p.y as f64, p.z as f64) / r;
        let transmitted = 1.0 - fresnel(direction.dot(&normal).abs(), WATER_INDEX);
        let kept = (1.0 - cover) + cover * transmitted * transmitted;
        if sensor.effective_reflectance(p.intensity, r) * kept / (r * r) < detection {
            continue;
        }
        let intensity = (p.intensity as f64 * kept) as f32;
        out.push(Point { intensity, ..*p }, LABEL_SCENE, i);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weather::{Weather, apply as degrade};

    /// A road 1.73 m below the sensor, flat to 40 m and rising by 0.3 m beyond, in rings
    /// of increasing range, and a wall.
    fn road_and_wall(reflectance: f32) -> PointCloud {
        let mut points = Vec::new();
        for ring in 0..50 {
            let rho = 3.0 + ring as f64 * 1.5;
            let z = if rho < 40.0 { -1.73 } else { -1.43 };
            for k in 0..360 {
                let yaw = (k as f64).to_radians();
                points.push(Point {
                    x: (rho * yaw.cos()) as f32,
                    y: (rho * yaw.sin()) as f32,
                    z,
                    intensity: reflectance,
                });
            }
        }
        for k in 0..100 {
            points.push(Point {
                x: 15.0,
                y: -5.0 + k as f32 * 0.1,
                z: 0.5,
                intensity: reflectance,
            });
        }
        PointCloud::new(points)
    }

    #[test]
    fn fresnel_is_two_percent_head_on_and_total_at_grazing() {
        assert!((fresnel(1.0, WATER_INDEX) - 0.02).abs() < 0.001);
        assert!(fresnel(1e-4, WATER_INDEX) > 0.99);
    }

    #[test]
    fn the_road_is_ground_where_it_rises_and_the_wall_is_not() {
        let cloud = road_and_wall(0.3);
        let cells: Vec<Option<usize>> = cloud.points.iter().map(cell).collect();
        let ground = Ground::find(&cloud, &cells).unwrap();
        let plane = ground.plane;
        assert!(plane.a.abs() < 1e-6 && plane.b.abs() < 1e-6, "{plane:?}");
        assert!((plane.c + 1.73).abs() < 1e-5, "{plane:?}");
        for (p, &c) in cloud.points.iter().zip(&cells) {
            assert_eq!(ground.contains(p, c), p.z < 0.0, "{p:?}");
        }
    }

    #[test]
    fn wet_ground_darkens_the_road_more_with_range_and_leaves_the_wall() {
        let cloud = road_and_wall(0.3);
        let weather = Weather::WetGround(WetGroundParams::preset(Severity::Heavy));
        let out = degrade(&cloud, &weather, &Sensor::hdl64(), 0).unwrap();
        let mut previous = (0.0f32, f32::INFINITY);
        for (q, &s) in out.cloud.points.iter().zip(&out.source) {
            let p = cloud.points[s as usize];
            assert_eq!((q.x, q.y, q.z), (p.x, p.y, p.z));
            if p.z > 0.0 {
                assert_eq!(q.intensity, p.intensity, "the wall stays dry");
            } else if p.range() > previous.0 + 1.0 {
                assert!(q.intensity < previous.1, "{q:?}");
                previous = (p.range(), q.intensity);
            }
        }
        let lost = cloud.points.len() - out.cloud.points.len();
        assert!(
            lost > 360,
            "far, grazing road returns fall below the floor: {lost}"
        );
    }

    #[test]
    fn no_water_changes_nothing() {
        let cloud = road_and_wall(0.3);
        let weather = Weather::WetGround(WetGroundParams {
            water_height_mm: 0.0,
        });
        let out = degrade(&cloud, &weather, &Sensor::hdl64(), 0).unwrap();
        assert_eq!(out.cloud, cloud);
    }
}
