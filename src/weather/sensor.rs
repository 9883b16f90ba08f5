//! The sensor that recorded a scan, as far as the weather models need it.

use serde::Serialize;

use crate::lidar;

use super::{WeatherError, require};

/// The sensor that recorded the scan, as far as the weather models need it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Sensor {
    /// Lasers (rings).
    pub rings: usize,
    /// Nearest reported range (blind zone), m.
    pub r_min: f64,
    /// Farthest reported range, m; also sets the floor power 0.9 / r_max^2.
    pub r_max: f64,
    /// Full beam divergence, rad.
    pub divergence: f64,
    /// Range accuracy (one standard deviation at the detection threshold), m.
    pub range_accuracy: f64,
    /// Detection threshold over floor power (Hahner's noise-floor ratio).
    pub noise_floor_ratio: f64,
    /// Full scale of the stored intensities: 1 for KITTI's reflectance, 255 for the 8-bit
    /// counts of the others (Ouster, Boreas, HDL-32E, VLP-16). The models work in
    /// reflectance [0, 1].
    pub intensity_scale: f64,
}

impl From<lidar::Sensor> for Sensor {
    /// The sensor's range limits up to its rated range, divergence, accuracy and scale.
    fn from(sensor: lidar::Sensor) -> Self {
        let d = sensor.description();
        Self {
            rings: d.beams(),
            r_min: d.min_range,
            r_max: d.rated_range,
            divergence: d.divergence,
            range_accuracy: d.range_accuracy,
            noise_floor_ratio: d.noise_floor_ratio,
            intensity_scale: d.intensity_scale,
        }
    }
}

impl Sensor {
    /// Velodyne HDL-64E as in KITTI, the default. r_min matches the `hdl64` projection
    /// (nearer returns are the car itself); r_max is the datasheet's.
    pub fn hdl64() -> Self {
        lidar::Sensor::Hdl64.into()
    }

    /// The sensor called `name` (the simulator's and the projection's names).
    pub fn preset(name: &str) -> Result<Self, WeatherError> {
        let sensor =
            name.parse::<lidar::Sensor>()
                .map_err(|unknown| WeatherError::UnknownName {
                    what: "sensor",
                    name: unknown.name,
                    expected: lidar::Sensor::known_names(),
                })?;
        Ok(sensor.into())
    }

    /// The weakest echo power in clean scans, reflectance / m^2 (WEATHER.md's P_min).
    pub fn floor_power(&self) -> f64 {
        0.9 / (self.r_max * self.r_max)
    }

    /// The weakest echo power the sensor detects, reflectance / m^2.
    pub fn detection_power(&self) -> f64 {
        self.noise_floor_ratio * self.floor_power()
    }

    /// The reflectance a clean return at range `r` had at least: it was detected.
    pub fn effective_reflectance(&self, intensity: f32, r: f64) -> f64 {
        (intensity as f64).max(self.floor_power() * r * r)
    }

    /// Refuses a sensor that cannot exist.
    pub fn validate(&self) -> Result<(), WeatherError> {
        require(self.rings > 0, "rings", self.rings as f64, "at least one")?;
        require(self.r_min >= 0.0, "r_min (m)", self.r_min, "not negative")?;
        require(
            self.r_max > self.r_min && self.r_max.is_finite(),
            "r_max (m)",
            self.r_max,
            "finite, above r_min",
        )?;
        require(
            self.divergence > 0.0 && self.divergence < 0.1,
            "divergence (rad)",
            self.divergence,
            "in (0, 0.1)",
        )?;
        require(
            self.range_accuracy >= 0.0 && self.range_accuracy < 1.0,
            "range accuracy (m)",
            self.range_accuracy,
            "in [0, 1)",
        )?;
        require(
            self.noise_floor_ratio > 0.0 && self.noise_floor_ratio <= 1.0,
            "noise floor ratio",
            self.noise_floor_ratio,
            "in (0, 1]",
        )?;
        require(
            self.intensity_scale > 0.0 && self.intensity_scale.is_finite(),
            "intensity scale",
            self.intensity_scale,
            "positive and finite",
        )
    }
}
