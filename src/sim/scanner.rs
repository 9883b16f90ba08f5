//! The scanner: a spinning multi-beam LiDAR cast into the world.
//!
//! Rays form a grid of beams (rows, by elevation) and firing azimuths (columns). Every
//! primitive is splatted into the grid cells its angular bounds cover, keeping the nearest
//! hit per cell (a z-buffer: all rays share one origin, so this visits each ray only for
//! the primitives in front of it). The ground is then traced column by column along its
//! height profile. Each surviving hit becomes a return: range noise, intensity from the
//! surface's reflectivity and the incidence angle, and no return from sky, glass or
//! surfaces too dark to be detected at their range.

use std::f64::consts::PI;

use crate::lidar;
use crate::lidar::points::{Point, PointCloud};
use crate::lidar::pose::{self, Pose};

use super::SimError;
use super::geometry::{Shape, V3};
use super::rng::{Rng, Stream, hash, hash_str, unit};
use super::scene::{Label, Medium, Primitive, Reflection, Surface};
use super::world::World;

/// The most firings per revolution a sensor may have: four times the densest spinning
/// LiDAR's (Ouster's 2048), so a typo cannot ask for a scan of billions of rays.
pub const MAX_COLUMNS: usize = 8192;

/// A sensor's geometry and radiometry.
#[derive(Clone, Debug, PartialEq)]
pub struct Sensor {
    /// The name of the [`lidar::Sensor`] it derives from (it keys the beams' gains).
    pub name: String,
    /// Beam elevations, degrees, from the top beam down.
    pub elevations_deg: Vec<f64>,
    /// Firings per revolution (the azimuth resolution is 360 / columns degrees).
    pub columns: usize,
    /// Revolutions per second.
    pub rate_hz: f64,
    /// Standard deviation of the range noise, metres.
    pub range_sigma: f64,
    /// Returns nearer than this are dropped (the vehicle itself), metres.
    pub min_range: f64,
    /// Returns farther than this are dropped, metres.
    pub max_range: f64,
    /// Range at which a 10 % reflective target at normal incidence is still detected.
    pub detection_range: f64,
    /// Share of beams lost at random.
    pub dropout: f64,
    /// Height of the sensor frame's origin above the road, metres.
    pub mount_height: f64,
    /// Height of the beams' origin above the sensor frame's origin, metres: the HDL-64E's
    /// lasers sit about 0.2 m above the origin of KITTI's Velodyne frame, so near returns
    /// appear at higher elevations than the beam's own (fitted on the real scans).
    pub beam_height: f64,
    /// Spread (standard deviation of the logarithm) of the beams' intensity gains: each
    /// laser of a real sensor has its own, and KITTI's rings differ visibly in brightness.
    pub gain_spread: f64,
    /// Share of weak beams: half of them nearly dark (gain 0.02), half at 0.45. In the
    /// real KITTI scan 00/000000, 3 of 53 ground rings have a median reflectance of 0.0
    /// and 3 of 0.11-0.14, against 0.29 for the others.
    pub weak_beams: f64,
    /// Written intensity = reflectance (0 to 1) x this (KITTI stores 0 to 1, Ouster and
    /// Boreas 8-bit-like values).
    pub intensity_scale: f64,
}

impl From<lidar::Sensor> for Sensor {
    /// The sensor's beams, firings, noise, range limits and mount.
    fn from(sensor: lidar::Sensor) -> Self {
        let d = sensor.description();
        Self {
            name: d.name.into(),
            elevations_deg: d.elevations_deg(),
            columns: d.firings,
            rate_hz: d.rate_hz,
            range_sigma: d.range_accuracy,
            min_range: d.min_range,
            max_range: d.max_range,
            detection_range: d.detection_range,
            dropout: d.dropout,
            mount_height: d.mount_height,
            beam_height: d.beam_height,
            gain_spread: d.gain_spread,
            weak_beams: d.weak_beams,
            intensity_scale: d.intensity_scale,
        }
    }
}

impl Sensor {
    /// Velodyne HDL-64E as in KITTI, the default.
    pub fn hdl64() -> Self {
        lidar::Sensor::Hdl64.into()
    }

    /// The sensor called `name`.
    pub fn preset(name: &str) -> Result<Self, SimError> {
        Ok(name.parse::<lidar::Sensor>()?.into())
    }

    /// Refuses a geometry the scanner cannot cast.
    pub fn validate(&self) -> Result<(), SimError> {
        let invalid = |why: &str| Err(SimError::InvalidSensor(format!("{}: {why}", self.name)));
        if self.elevations_deg.is_empty() || !(8..=MAX_COLUMNS).contains(&self.columns) {
            return invalid(&format!(
                "needs at least one beam and 8 to {MAX_COLUMNS} columns, got {}",
                self.columns
            ));
        }
        if !self.elevations_deg.windows(2).all(|w| w[0] > w[1])
            || self.elevations_deg.iter().any(|e| e.abs() >= 80.0)
        {
            return invalid("elevations must fall strictly from the top beam, within +-80 deg");
        }
        if !(self.min_range >= 0.0 && self.max_range > self.min_range && self.max_range.is_finite())
        {
            return invalid("need 0 <= min_range < max_range, finite");
        }
        if !(self.range_sigma >= 0.0
            && (0.0..1.0).contains(&self.dropout)
            && self.detection_range > 0.0)
        {
            return invalid("noise, dropout and detection range out of bounds");
        }
        Ok(())
    }
}

/// A scan and what each of its points hit.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Scan {
    /// The returns, in the sensor frame, beam by beam from the top beam down.
    pub cloud: PointCloud,
    /// What each point hit.
    pub labels: Vec<Label>,
    /// The ray (beam * columns + column) of each point.
    pub rays: Vec<u32>,
}

/// Index of the ground in the z-buffer, and of no hit.
const GROUND: u32 = u32::MAX - 1;
const NOTHING: u32 = u32::MAX;

/// The ground profile of a column is sampled every 5 cm near the sensor, and more coarsely
/// farther away (35 cm at 10 m, 1.25 m at 40 m), where consecutive beams are metres apart
/// on the ground anyway.
fn profile_step(s: f64) -> f64 {
    0.05 + 0.03 * s
}

/// Received power for a diffuse surface falls with the square of the range.
fn detected(power: f64, range: f64, detection_range: f64) -> bool {
    power * (detection_range / range).powi(2) >= 0.1
}

/// A sensor ready to cast: its ray directions in its own frame.
#[derive(Clone, Debug)]
pub struct Scanner {
    sensor: Sensor,
    /// Unit directions, column-major (column * beams + row): the ground is traced column
    /// by column, and a column's beams are then adjacent in memory.
    directions: Vec<V3>,
    elevations: Vec<f64>,
    /// Intensity gain of each beam, fixed per sensor preset.
    gains: Vec<f64>,
}

struct Frame<'a> {
    origin: V3,
    directions: Vec<V3>,
    primitives: &'a [Primitive],
    depth: Vec<f64>,
    who: Vec<u32>,
    slope: Vec<f32>,
    key: u64,
}

impl Scanner {
    /// A scanner for `sensor`, validated.
    pub fn new(sensor: Sensor) -> Result<Self, SimError> {
        sensor.validate()?;
        let elevations: Vec<f64> = sensor
            .elevations_deg
            .iter()
            .map(|e| e.to_radians())
            .collect();
        let mut directions = Vec::with_capacity(elevations.len() * sensor.columns);
        for c in 0..sensor.columns {
            let a = azimuth(c, sensor.columns);
            for &e in &elevations {
                directions.push(V3::new(e.cos() * a.cos(), e.cos() * a.sin(), e.sin()));
            }
        }
        let gains = (0..elevations.len())
            .map(|b| {
                let mut rng = Rng::new(&[hash_str(&sensor.name), b as u64]);
                let weak = rng.uniform() / sensor.weak_beams.max(f64::MIN_POSITIVE);
                let base = if weak < 0.5 {
                    0.02
                } else if weak < 1.0 {
                    0.45
                } else {
                    1.0
                };
                base * (sensor.gain_spread * rng.noise()).exp()
            })
            .collect();
        Ok(Self {
            sensor,
            directions,
            elevations,
            gains,
        })
    }

    /// The sensor.
    pub fn sensor(&self) -> &Sensor {
        &self.sensor
    }

    /// Casts one revolution from `pose` (sensor to world) into the static world and the
    /// extra (dynamic) primitives. `key` seeds the noise: the same key gives the same scan.
    pub fn scan(&self, world: &World, dynamic: &[Primitive], pose: &Pose, key: u64) -> Scan {
        let rotation = pose.fixed_view::<3, 3>(0, 0).into_owned();
        let origin = pose::translation(pose) + rotation * V3::z() * self.sensor.beam_height;
        let mut primitives = Vec::new();
        world.static_objects(&origin, self.sensor.max_range, &mut primitives);
        primitives.extend_from_slice(dynamic);
        primitives.extend(self.vehicle(pose));
        let n = self.directions.len();
        let mut frame = Frame {
            origin,
            directions: self.directions.iter().map(|d| rotation * d).collect(),
            primitives: &primitives,
            depth: vec![f64::INFINITY; n],
            who: vec![NOTHING; n],
            slope: vec![0.0; n],
            key,
        };
        // How far the sensor leans from upright: angular bounds computed in the world
        // frame are widened by it.
        let tilt = rotation[(2, 2)].clamp(-1.0, 1.0).acos();
        let yaw = rotation[(1, 0)].atan2(rotation[(0, 0)]);
        // Front to back, so that a primitive's rays already hit nearer are skipped
        // before the intersection test.
        let mut order: Vec<(f64, usize)> = primitives
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let b = p.shape.bounds();
                let gap = (b.min - origin).sup(&(origin - b.max)).sup(&V3::zeros());
                (gap.norm(), i)
            })
            .collect();
        order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        for (nearest, index) in order {
            self.splat(&mut frame, index, nearest, yaw, tilt);
        }
        for column in 0..self.sensor.columns {
            self.trace_ground(&mut frame, world, column);
        }
        self.returns(&frame, world)
    }

    /// The vehicle carrying the sensor: a body 4.2 m long (2.2 m behind the mount) and a
    /// roof 1.45 m high around it. It shadows the lowest beams behind the sensor and
    /// returns nothing (KITTI has no returns from its own car).
    fn vehicle(&self, pose: &Pose) -> [Primitive; 2] {
        let rotation = pose.fixed_view::<3, 3>(0, 0);
        let yaw = rotation[(1, 0)].atan2(rotation[(0, 0)]);
        let road = pose::translation(pose) - V3::z() * self.sensor.mount_height;
        let part = |x: f64, z: f64, length, width, height| {
            let base = road + rotation * V3::new(x, 0.0, 0.0) + V3::z() * z;
            let shape = Shape::cuboid(base, length, width, height, yaw);
            Primitive::solid(shape, Surface::Glass, Label::Car)
        };
        [
            part(-0.1, 0.0, 4.2, 1.8, 0.95),
            part(0.0, 0.95, 2.0, 1.4, 0.5),
        ]
    }

    /// Tests the primitive against every ray within its angular bounds.
    fn splat(&self, frame: &mut Frame, index: usize, nearest_hit: f64, yaw: f64, tilt: f64) {
        let primitive = &frame.primitives[index];
        let b = primitive.shape.bounds();
        let (lo, hi) = (b.min - frame.origin, b.max - frame.origin);
        let nearest = (0.0f64.clamp(lo.x, hi.x), 0.0f64.clamp(lo.y, hi.y));
        let rho_min = (nearest.0 * nearest.0 + nearest.1 * nearest.1).sqrt();
        if rho_min > self.sensor.max_range {
            return;
        }
        let corners = primitive
            .shape
            .footprint()
            .map(|(x, y)| (x - frame.origin.x, y - frame.origin.y));
        let rho_max = corners
            .iter()
            .map(|c| c.0 * c.0 + c.1 * c.1)
            .fold(0.0, f64::max)
            .sqrt();
        let top = hi.z.atan2(if hi.z > 0.0 { rho_min } else { rho_max }) + tilt;
        let bottom = lo.z.atan2(if lo.z < 0.0 { rho_min } else { rho_max }) - tilt;
        let rows = self.elevations.partition_point(|&e| e > top)
            ..self.elevations.partition_point(|&e| e >= bottom);
        if rows.is_empty() {
            return;
        }
        let w = self.sensor.columns as i64;
        let columns = if rho_min < 1e-6 {
            0..=w - 1
        } else {
            // A box seen from outside spans less than half a turn: unwrap around its middle.
            let mid = (0.5 * (lo.y + hi.y)).atan2(0.5 * (lo.x + hi.x));
            let (mut a0, mut a1) = (0.0f64, 0.0f64);
            for c in corners {
                let delta = wrap(c.1.atan2(c.0) - mid);
                a0 = a0.min(delta);
                a1 = a1.max(delta);
            }
            let margin = tilt + 2.0 * 2.0 * PI / w as f64;
            let to_col =
                |a: f64| ((wrap(mid - yaw) + a + PI) / (2.0 * PI) * w as f64).floor() as i64;
            to_col(a0 - margin)..=to_col(a1 + margin)
        };
        let beams = self.elevations.len();
        for c in columns {
            let first = c.rem_euclid(w) as usize * beams;
            for k in first + rows.start..first + rows.end {
                if frame.depth[k] <= nearest_hit {
                    continue;
                }
                let Some(hit) = primitive
                    .shape
                    .intersect(&frame.origin, &frame.directions[k])
                else {
                    continue;
                };
                let pass = || {
                    unit(hash(&[
                        frame.key,
                        Stream::Pass as u64,
                        k as u64,
                        index as u64,
                    ]))
                };
                let t = match primitive.medium {
                    Medium::Solid => hit.t_in,
                    Medium::Screen { open } => {
                        if pass() < open {
                            continue;
                        }
                        hit.t_in
                    }
                    Medium::Foliage { density } => {
                        let t = hit.t_in.max(0.0) - (1.0 - pass()).ln() / density;
                        if t > hit.t_out {
                            continue;
                        }
                        t
                    }
                };
                if t > 0.0 && t < frame.depth[k] {
                    frame.depth[k] = t;
                    frame.who[k] = index as u32;
                }
            }
        }
    }

    /// Walks the ground profile under one column outwards, meeting the beams from the
    /// lowest up: a higher beam meets the ground farther out, so one pass serves them all.
    fn trace_ground(&self, frame: &mut Frame, world: &World, column: usize) {
        let beams = self.elevations.len();
        let o = frame.origin;
        let horizontal = {
            let d = frame.directions[column * beams];
            let (x, y) = (d.x, d.y);
            let n = (x * x + y * y).sqrt();
            (x / n, y / n)
        };
        let height = |s: f64| world.ground_height(o.x + s * horizontal.0, o.y + s * horizontal.1);
        // Start where the lowest beam would meet level ground, less 40 %: nothing nearer
        // can be hit unless the ground rises steeply under the car.
        let low = self.elevations[self.elevations.len() - 1];
        let start = if low < 0.0 {
            (0.6 * (o.z - height(0.0)) / (-low).tan()).max(0.5)
        } else {
            0.5
        };
        let (mut s, mut g) = (start, height(start));
        let mut previous: Option<(f64, f64)> = None;
        for row in (0..beams).rev() {
            let k = column * beams + row;
            let d = frame.directions[k];
            let q = (d.x * d.x + d.y * d.y).sqrt();
            let m = d.z / q;
            let limit = (frame.depth[k] * q).min(self.sensor.max_range);
            loop {
                let f = o.z + m * s - g;
                if f <= 0.0 {
                    let (hit, slope) = match previous {
                        Some((s0, g0)) => {
                            let f0 = o.z + m * s0 - g0;
                            (s0 + (s - s0) * f0 / (f0 - f), (g - g0) / (s - s0))
                        }
                        None => (s, 0.0),
                    };
                    let t = hit / q;
                    if t < frame.depth[k] {
                        frame.depth[k] = t;
                        frame.who[k] = GROUND;
                        frame.slope[k] = slope as f32;
                    }
                    break;
                }
                if s >= limit {
                    break;
                }
                previous = Some((s, g));
                s += profile_step(s);
                g = height(s);
            }
            if s >= self.sensor.max_range {
                return;
            }
        }
    }

    /// Turns the z-buffer into returns.
    fn returns(&self, frame: &Frame, world: &World) -> Scan {
        let sensor = &self.sensor;
        let (w, beams) = (sensor.columns, self.elevations.len());
        let mut rng = Rng::new(&[frame.key, Stream::Scan as u64]);
        // In memory order, one bucket per beam: the scan is written beam by beam, as KITTI
        // orders its points.
        let mut beams_out = vec![Scan::default(); beams];
        for (k, &who) in frame.who.iter().enumerate() {
            let (column, row) = (k / beams, k % beams);
            if who == NOTHING {
                continue; // sky
            }
            // Four draws per hit, returned or not, so that a lost return does not shift
            // the noise of the others.
            let (noise, gain, lost, leaf) =
                (rng.noise(), rng.noise(), rng.uniform(), rng.uniform());
            let t = frame.depth[k];
            let d = frame.directions[k];
            let p = frame.origin + d * t;
            let (reflection, cos, label) = if who == GROUND {
                let h = frame.directions[column * beams];
                let slope = frame.slope[k] as f64;
                let n =
                    V3::new(-slope * h.x, -slope * h.y, (h.x * h.x + h.y * h.y).sqrt()).normalize();
                let g = world.ground(p.x, p.y);
                (
                    Reflection::Diffuse(g.reflectivity),
                    n.dot(&d).abs(),
                    Label::Ground,
                )
            } else {
                let primitive = &frame.primitives[who as usize];
                // The splat found this hit; only a beam grazing an edge can miss it again.
                let Some(hit) = primitive.shape.intersect(&frame.origin, &d) else {
                    continue;
                };
                let cos = match primitive.medium {
                    Medium::Foliage { .. } => 0.3 + 0.7 * leaf, // leaves face every way
                    _ => hit.normal.dot(&d).abs(),
                };
                (primitive.surface.at(&hit), cos, primitive.label)
            };
            let (power, reflectance) = match reflection {
                Reflection::Lost => continue,
                // Car windows: half of the beams come back from the tinted glass or the seats.
                Reflection::Window if leaf < 0.5 => continue,
                Reflection::Window => (0.08, 0.08),
                // KITTI's reflectance depends little on the incidence angle.
                Reflection::Diffuse(r) => (r * cos, r * (0.75 + 0.25 * cos)),
                // Retroreflectors send the beam back whatever the incidence.
                Reflection::Retro(r) => (4.0 * r, r),
            };
            if lost < sensor.dropout || !detected(power, t, sensor.detection_range) {
                continue;
            }
            let range = t + sensor.range_sigma * noise;
            if range < sensor.min_range || range > sensor.max_range {
                continue;
            }
            // Far returns come back dimmer: KITTI's reflectance falls by half from 20 to 60 m.
            let falloff = 1.0 / (1.0 + (range / 45.0).powi(2));
            let intensity =
                (reflectance * falloff * self.gains[row] * (1.0 + 0.15 * gain)).clamp(0.0, 1.0);
            let s = self.directions[k] * range + V3::z() * sensor.beam_height;
            let out = &mut beams_out[row];
            out.cloud.points.push(Point {
                x: s.x as f32,
                y: s.y as f32,
                z: s.z as f32,
                intensity: (intensity * sensor.intensity_scale) as f32,
            });
            out.labels.push(label);
            out.rays.push((row * w + column) as u32);
        }
        let mut scan = Scan::default();
        for beam in beams_out {
            scan.cloud.points.extend(beam.cloud.points);
            scan.labels.extend(beam.labels);
            scan.rays.extend(beam.rays);
        }
        scan
    }
}

/// The azimuth of a column: column 0 looks backwards, azimuth grows counter-clockwise,
/// as KITTI orders each beam's returns.
fn azimuth(column: usize, columns: usize) -> f64 {
    -PI + (column as f64 + 0.5) * 2.0 * PI / columns as f64
}

/// An angle wrapped to (-pi, pi].
fn wrap(a: f64) -> f64 {
    let r = a.rem_euclid(2.0 * PI);
    if r > PI { r - 2.0 * PI } else { r }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::geometry::Shape;
    use crate::sim::world::tests::straight_world;

    fn sensor_at(x: f64) -> Pose {
        let mut pose = Pose::identity();
        pose[(0, 3)] = x;
        pose[(2, 3)] = Sensor::hdl64().mount_height;
        pose
    }

    fn scanner() -> Scanner {
        Scanner::new(Sensor {
            columns: 256,
            ..Sensor::hdl64()
        })
        .unwrap()
    }

    #[test]
    fn lowest_beam_meets_the_level_road_below_the_sensor() {
        let world = straight_world(7);
        let scan = scanner().scan(&world, &[], &sensor_at(200.0), 1);
        let lowest = scan
            .rays
            .iter()
            .zip(&scan.labels)
            .zip(&scan.cloud.points)
            .filter(|((r, l), _)| **r as usize / 256 == 63 && **l == Label::Ground);
        let mut count = 0;
        for (_, p) in lowest {
            // Road at -1.73 m, or the sidewalk 12 cm higher.
            assert!((-1.8..-1.55).contains(&p.z), "{p:?}");
            count += 1;
        }
        assert!(count > 100, "{count}");
    }

    #[test]
    fn glass_hides_what_is_behind_it() {
        let world = straight_world(8);
        let pane = Primitive::solid(
            Shape::cuboid(V3::new(205.0, 0.0, -1.0), 0.1, 6.0, 6.0, 0.0),
            Surface::Glass,
            Label::Building,
        );
        let scan = scanner().scan(&world, &[pane], &sensor_at(200.0), 2);
        // Straight ahead, above the road: nothing comes back through the pane.
        let ahead = scan
            .cloud
            .points
            .iter()
            .filter(|p| p.x > 4.0 && p.y.abs() < 0.3 * p.x && p.z > -1.0);
        assert_eq!(ahead.count(), 0);
    }

    #[test]
    fn same_key_same_scan_other_key_other_noise() {
        let world = straight_world(9);
        let s = scanner();
        let pose = sensor_at(150.0);
        let (a, b, c) = (
            s.scan(&world, &[], &pose, 3),
            s.scan(&world, &[], &pose, 3),
            s.scan(&world, &[], &pose, 4),
        );
        assert_eq!(a, b);
        assert_ne!(a.cloud, c.cloud);
        let sigma = s.sensor().range_sigma as f32;
        let diffs: Vec<f32> = a
            .rays
            .iter()
            .zip(&a.cloud.points)
            .zip(&a.labels)
            .filter_map(|((r, p), l)| {
                let i = c.rays.iter().position(|q| q == r)?;
                (*l == Label::Ground && c.labels[i] == Label::Ground)
                    .then(|| p.range() - c.cloud.points[i].range())
            })
            .take(2000)
            .collect();
        let rms = (diffs.iter().map(|d| d * d).sum::<f32>() / diffs.len() as f32).sqrt();
        // Two independent noises: sqrt(2) sigma apart.
        assert!((rms / sigma - 2f32.sqrt()).abs() < 0.2, "{rms}");
    }

    #[test]
    fn presets_are_valid_and_unknown_names_refused() {
        for sensor in lidar::Sensor::ALL {
            Sensor::from(sensor).validate().unwrap();
        }
        assert_eq!(Sensor::hdl64().elevations_deg.len(), 64);
        assert_eq!(
            Sensor::from(lidar::Sensor::Vls128).elevations_deg.len(),
            128
        );
        assert!(matches!(
            Sensor::preset("vlp32"),
            Err(SimError::UnknownSensor(_))
        ));
        let bad = Sensor {
            elevations_deg: vec![1.0, 2.0],
            ..Sensor::hdl64()
        };
        assert!(bad.validate().is_err());
    }
}
