//! Sensor corruptions of the Robo3D benchmark, at its three severities (KITTI values).
//! Incomplete echo (dropping points on vehicles) needs semantic labels, which clean
//! scans here do not have; it is left out.

use rand::RngExt;
use rand::seq::index;
use rand_distr::StandardNormal;
use serde::Serialize;

use super::rings::rings;
use super::{LABEL_SCENE, LABEL_WEATHER, Output, Rng, Sensor, Severity, WeatherError, require};
use crate::lidar::points::{Point, PointCloud};

/// Whole rings missing: a share of the sensor's rings, drawn at random, return nothing.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct BeamMissing {
    /// Share of the sensor's rings deleted, in [0, 1].
    pub share: f64,
}

/// Crosstalk: a share of the points are echoes of another sensor's pulses, displaced by
/// Gaussian noise on x, y and z.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Crosstalk {
    /// Share of the points displaced.
    pub share: f64,
    /// Standard deviation of the displacement per axis, m.
    pub sigma_m: f64,
}

/// Motion blur: the whole scan shifted by one Gaussian offset per axis, and every point
/// jittered by its own, both of standard deviation `sigma_m`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct MotionBlur {
    /// Standard deviation per axis, m.
    pub sigma_m: f64,
}

/// Cross-sensor: the scan as a sensor with fewer rings and half the horizontal
/// resolution would see it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CrossSensor {
    /// Share of the sensor's rings kept, spread evenly over them, in (0, 1].
    pub share_kept: f64,
    /// Every `point_step`-th point of a kept ring is kept.
    pub point_step: usize,
}

/// `share` of `rings`, to the nearest ring.
fn rings_of(share: f64, rings: usize) -> usize {
    (share * rings as f64).round() as usize
}

impl BeamMissing {
    /// A quarter, half, three quarters of the rings (Robo3D's 16 / 32 / 48 of 64).
    pub fn preset(severity: Severity) -> Self {
        Self {
            share: severity.pick(0.25, 0.5, 0.75),
        }
    }

    pub(crate) fn validate(&self) -> Result<(), WeatherError> {
        require(
            (0.0..=1.0).contains(&self.share),
            "share of rings deleted",
            self.share,
            "in [0, 1]",
        )
    }

    /// Rings deleted of a sensor of `rings`.
    pub fn deleted(&self, rings: usize) -> usize {
        rings_of(self.share, rings)
    }

    pub(crate) fn apply(
        &self,
        cloud: &PointCloud,
        sensor: &Sensor,
        rng: &mut Rng,
        out: &mut Output,
    ) -> Result<(), WeatherError> {
        let ring_of = rings(cloud, sensor.rings)?;
        let mut missing = vec![false; sensor.rings];
        for ring in index::sample(rng, sensor.rings, self.deleted(sensor.rings)) {
            missing[ring] = true;
        }
        for (i, (p, &ring)) in cloud.points.iter().zip(&ring_of).enumerate() {
            if !missing[ring as usize] {
                out.push(*p, LABEL_SCENE, i);
            }
        }
        Ok(())
    }
}

impl Crosstalk {
    /// 0.6 / 0.8 / 1.0 % of the points, 3 m per axis.
    pub fn preset(severity: Severity) -> Self {
        Self {
            share: severity.pick(0.006, 0.008, 0.01),
            sigma_m: 3.0,
        }
    }

    pub(crate) fn validate(&self) -> Result<(), WeatherError> {
        require(
            (0.0..=1.0).contains(&self.share),
            "crosstalk share",
            self.share,
            "in [0, 1]",
        )?;
        require(
            (0.0..=100.0).contains(&self.sigma_m),
            "crosstalk sigma (m)",
            self.sigma_m,
            "in [0, 100]",
        )
    }

    pub(crate) fn apply(&self, cloud: &PointCloud, rng: &mut Rng, out: &mut Output) {
        let n = cloud.points.len();
        let mut hit = vec![false; n];
        let count = (self.share * n as f64).round() as usize;
        for i in index::sample(rng, n, count.min(n)) {
            hit[i] = true;
        }
        for ((i, p), &hit) in cloud.points.iter().enumerate().zip(&hit) {
            if hit {
                let q = shifted(p, gaussian(rng, self.sigma_m));
                out.push(q, LABEL_WEATHER, i);
            } else {
                out.push(*p, LABEL_SCENE, i);
            }
        }
    }
}

impl MotionBlur {
    /// 0.04 / 0.08 / 0.10 m.
    pub fn preset(severity: Severity) -> Self {
        Self {
            sigma_m: severity.pick(0.04, 0.08, 0.10),
        }
    }

    pub(crate) fn validate(&self) -> Result<(), WeatherError> {
        require(
            (0.0..=10.0).contains(&self.sigma_m),
            "motion blur sigma (m)",
            self.sigma_m,
            "in [0, 10]",
        )
    }

    pub(crate) fn apply(&self, cloud: &PointCloud, rng: &mut Rng, out: &mut Output) {
        let global = gaussian(rng, self.sigma_m);
        for (i, p) in cloud.points.iter().enumerate() {
            let own = gaussian(rng, self.sigma_m);
            let offset = [0, 1, 2].map(|k| global[k] + own[k]);
            let q = shifted(p, offset);
            out.push(q, LABEL_SCENE, i);
        }
    }
}

impl CrossSensor {
    /// Three quarters, half, a quarter of the rings (of 64: every 4th ring dropped, every
    /// 2nd, all but every 4th; Robo3D's 48 / 32 / 16), then every other point.
    pub fn preset(severity: Severity) -> Self {
        Self {
            share_kept: severity.pick(0.75, 0.5, 0.25),
            point_step: 2,
        }
    }

    pub(crate) fn validate(&self) -> Result<(), WeatherError> {
        require(
            self.share_kept > 0.0 && self.share_kept <= 1.0,
            "share of rings kept",
            self.share_kept,
            "in (0, 1]",
        )?;
        require(
            (1..=64).contains(&self.point_step),
            "point step",
            self.point_step as f64,
            "in [1, 64]",
        )
    }

    /// Rings kept of a sensor of `rings`: at least one.
    pub fn kept(&self, rings: usize) -> usize {
        rings_of(self.share_kept, rings).max(1)
    }

    /// Ring `ring` of `lasers` is kept when the even spread of `kept` rings over them
    /// steps past it: 48 of 64 drops every 4th, 32 every 2nd, 16 keeps every 4th.
    fn keeps(ring: usize, lasers: usize, kept: usize) -> bool {
        (ring + 1) * kept / lasers > ring * kept / lasers
    }

    pub(crate) fn apply(
        &self,
        cloud: &PointCloud,
        sensor: &Sensor,
        out: &mut Output,
    ) -> Result<(), WeatherError> {
        let ring_of = rings(cloud, sensor.rings)?;
        let kept = self.kept(sensor.rings);
        let mut kept_in_ring = vec![0usize; sensor.rings];
        for (i, (p, &ring)) in cloud.points.iter().zip(&ring_of).enumerate() {
            let ring = ring as usize;
            if Self::keeps(ring, sensor.rings, kept) {
                if kept_in_ring[ring].is_multiple_of(self.point_step) {
                    out.push(*p, LABEL_SCENE, i);
                }
                kept_in_ring[ring] += 1;
            }
        }
        Ok(())
    }
}

/// Three independent Gaussian values of standard deviation `sigma`, in the precision of
/// the coordinates they shift.
fn gaussian(rng: &mut Rng, sigma: f64) -> [f32; 3] {
    [0, 1, 2].map(|_| (sigma * rng.sample::<f64, _>(StandardNormal)) as f32)
}

fn shifted(p: &Point, offset: [f32; 3]) -> Point {
    Point {
        x: p.x + offset[0],
        y: p.y + offset[1],
        z: p.z + offset[2],
        intensity: p.intensity,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weather::test_scans::ordered_scan;
    use crate::weather::{Weather, apply as degrade};

    fn run(weather: Weather, cloud: &PointCloud) -> crate::weather::Degraded {
        degrade(cloud, &weather, &Sensor::hdl64(), 21).unwrap()
    }

    #[test]
    fn beam_missing_deletes_whole_rings() {
        let cloud = ordered_scan(64, 100, 0.0);
        for severity in Severity::ALL {
            let p = BeamMissing::preset(severity);
            let out = run(Weather::BeamMissing(p), &cloud);
            assert_eq!(out.cloud.points.len(), (64 - p.deleted(64)) * 100);
            let mut per_ring = [0; 64];
            for &s in &out.source {
                per_ring[s as usize / 100] += 1;
            }
            assert!(per_ring.iter().all(|&n| n == 0 || n == 100), "{per_ring:?}");
        }
    }

    #[test]
    fn ring_presets_take_their_share_of_every_sensors_rings() {
        for lidar_sensor in crate::lidar::Sensor::ALL {
            let sensor = Sensor::from(lidar_sensor);
            let cloud = ordered_scan(sensor.rings, 100, 0.0);
            for (quarters, severity) in (1..).zip(Severity::ALL) {
                let quarter = sensor.rings / 4;
                let missing = Weather::BeamMissing(BeamMissing::preset(severity));
                let out = degrade(&cloud, &missing, &sensor, 21).unwrap();
                let left = sensor.rings - quarters * quarter;
                assert_eq!(
                    out.cloud.points.len(),
                    left * 100,
                    "{lidar_sensor} {severity:?}"
                );
                let cross = Weather::CrossSensor(CrossSensor::preset(severity));
                let out = degrade(&cloud, &cross, &sensor, 21).unwrap();
                let kept = (4 - quarters) * quarter;
                assert_eq!(
                    out.cloud.points.len(),
                    kept * 50,
                    "{lidar_sensor} {severity:?}"
                );
            }
        }
    }

    #[test]
    fn cross_sensor_keeps_evenly_spread_rings_and_every_other_point() {
        let cloud = ordered_scan(64, 100, 0.0);
        let kept_rings = |p: CrossSensor| -> Vec<usize> {
            let out = run(Weather::CrossSensor(p), &cloud);
            assert_eq!(out.cloud.points.len(), p.kept(64) * 50);
            let mut rings: Vec<usize> = out.source.iter().map(|&s| s as usize / 100).collect();
            rings.dedup();
            rings
        };
        let light = kept_rings(CrossSensor::preset(Severity::Light));
        assert!(light.iter().all(|r| r % 4 != 0), "{light:?}");
        let moderate = kept_rings(CrossSensor::preset(Severity::Moderate));
        assert_eq!(moderate, (0..32).map(|k| 2 * k + 1).collect::<Vec<_>>());
        let heavy = kept_rings(CrossSensor::preset(Severity::Heavy));
        assert_eq!(heavy, (0..16).map(|k| 4 * k + 3).collect::<Vec<_>>());
    }

    #[test]
    fn crosstalk_displaces_the_stated_share_and_labels_it() {
        let cloud = ordered_scan(64, 500, 0.0);
        let p = Crosstalk::preset(Severity::Heavy);
        let out = run(Weather::Crosstalk(p), &cloud);
        let displaced = out.labels.iter().filter(|&&l| l == LABEL_WEATHER).count();
        // 320 displaced; a few may land in the blind zone and are not reported.
        assert!((300..=320).contains(&displaced), "{displaced}");
        for ((q, &label), &s) in out.cloud.points.iter().zip(&out.labels).zip(&out.source) {
            let moved = *q != cloud.points[s as usize];
            assert_eq!(moved, label == LABEL_WEATHER);
        }
    }

    #[test]
    fn motion_blur_jitters_every_point_by_about_sigma() {
        let cloud = ordered_scan(64, 500, 0.0);
        let p = MotionBlur::preset(Severity::Heavy);
        let out = run(Weather::MotionBlur(p), &cloud);
        assert_eq!(out.cloud.points.len(), cloud.points.len());
        let squared: f64 = out
            .cloud
            .points
            .iter()
            .zip(&cloud.points)
            .map(|(q, p)| ((q.x - p.x) as f64).powi(2))
            .sum();
        // Global and own offsets add: the spread per axis is sqrt(2) sigma, give or take
        // the one global draw.
        let rms = (squared / cloud.points.len() as f64).sqrt();
        assert!(rms > 0.5 * p.sigma_m && rms < 3.0 * p.sigma_m, "{rms}");
    }
}
