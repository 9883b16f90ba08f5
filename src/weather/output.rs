//! What a model returns: the degraded scan, collected point by point.

use crate::lidar::points::{Point, PointCloud};

use super::Sensor;

/// A degraded scan.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Degraded {
    /// The points the sensor reports.
    pub cloud: PointCloud,
    /// Per point: [`LABEL_SCENE`](super::LABEL_SCENE) or [`LABEL_WEATHER`](super::LABEL_WEATHER).
    pub labels: Vec<u32>,
    /// Per point: the index of the clean point it comes from (the beam that measured it).
    pub source: Vec<u32>,
}

/// Collects a model's output and keeps only what the sensor reports: points within its
/// range limits, intensities clamped to reflectance [0, 1].
pub(crate) struct Output {
    /// The sensor's range limits, squared: checking them needs no square root.
    squared_limits: (f64, f64),
    degraded: Degraded,
}

impl Output {
    /// An empty output for `capacity` points from `sensor`.
    pub(super) fn new(sensor: &Sensor, capacity: usize) -> Self {
        let degraded = Degraded {
            cloud: PointCloud::new(Vec::with_capacity(capacity)),
            labels: Vec::with_capacity(capacity),
            source: Vec::with_capacity(capacity),
        };
        Self {
            squared_limits: (sensor.r_min * sensor.r_min, sensor.r_max * sensor.r_max),
            degraded,
        }
    }

    /// Reports `p`, measured by the beam of clean point `source`, unless it is out of range.
    /// Inlined: called once per point, and as a call the point goes through memory.
    #[inline]
    pub(crate) fn push(&mut self, p: Point, label: u32, source: usize) {
        let r2 = (p.x * p.x + p.y * p.y + p.z * p.z) as f64;
        if r2 >= self.squared_limits.0 && r2 <= self.squared_limits.1 {
            let d = &mut self.degraded;
            d.cloud.points.push(Point {
                intensity: p.intensity.clamp(0.0, 1.0),
                ..p
            });
            d.labels.push(label);
            d.source.push(source as u32);
        }
    }

    /// Reports the return of clean point `p`'s beam (`p` at range `r0`) at range `r` with
    /// `intensity`: the direction does not change.
    pub(crate) fn push_along(
        &mut self,
        p: &Point,
        r0: f64,
        r: f64,
        intensity: f64,
        label: u32,
        source: usize,
    ) {
        let scale = if r0 > 0.0 { r / r0 } else { 0.0 };
        let moved = Point {
            x: (p.x as f64 * scale) as f32,
            y: (p.y as f64 * scale) as f32,
            z: (p.z as f64 * scale) as f32,
            intensity: intensity as f32,
        };
        self.push(moved, label, source);
    }

    /// The points reported.
    pub(super) fn into_degraded(self) -> Degraded {
        self.degraded
    }
}
