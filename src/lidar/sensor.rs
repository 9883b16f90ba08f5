//! The LiDAR sensors itdnet knows, each described once: the range projection
//! ([`Projection`](super::projection::Projection)), the weather models
//! ([`weather::Sensor`](crate::weather::Sensor)) and the simulator's scanner
//! ([`sim::scanner::Sensor`](crate::sim::scanner::Sensor)) all take their parameters from
//! a sensor's [`Description`], and this is the one place that knows the sensors' names.

use std::fmt;
use std::str::FromStr;

use thiserror::Error;

/// A sensor, by the name the command line, the model manifest and the datasets use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Sensor {
    /// Velodyne HDL-64E, as in KITTI and Apollo-SouthBay.
    Hdl64,
    /// Ouster OS1-64 (gen 1), as in MulRan.
    Os1_64,
    /// A 128-beam Velodyne (VLS-128, Alpha Prime), as in Boreas.
    Vls128,
    /// Velodyne HDL-32E, as in NCLT and nuScenes.
    Hdl32,
    /// Velodyne VLP-16 (Puck), the common 16-beam sensor of small robots and shuttles.
    Vlp16,
}

/// No sensor has this name.
#[derive(Clone, Debug, Error, PartialEq)]
#[error("unknown sensor '{name}': known sensors are {}", Sensor::known_names())]
pub struct UnknownSensor {
    /// The name given.
    pub name: String,
}

impl Sensor {
    /// Every sensor, in the order the documentation lists them.
    pub const ALL: [Sensor; 5] = [
        Sensor::Hdl64,
        Sensor::Os1_64,
        Sensor::Vls128,
        Sensor::Hdl32,
        Sensor::Vlp16,
    ];

    /// What the sensor is, in numbers.
    pub fn description(self) -> &'static Description {
        match self {
            Sensor::Hdl64 => &HDL64,
            Sensor::Os1_64 => &OS1_64,
            Sensor::Vls128 => &VLS128,
            Sensor::Hdl32 => &HDL32,
            Sensor::Vlp16 => &VLP16,
        }
    }

    /// The name the command line and the files use.
    pub fn name(self) -> &'static str {
        self.description().name
    }

    /// Every name, comma-separated, for messages that list them.
    pub fn known_names() -> String {
        Sensor::ALL.map(Sensor::name).join(", ")
    }
}

impl FromStr for Sensor {
    type Err = UnknownSensor;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Sensor::ALL
            .into_iter()
            .find(|sensor| sensor.name() == s)
            .ok_or_else(|| UnknownSensor { name: s.to_owned() })
    }
}

impl fmt::Display for Sensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Beams evenly spaced in elevation: `beams` of them from `top_deg` down, `step_deg` apart.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeamRun {
    /// Beams in the run.
    pub beams: usize,
    /// Elevation of its top beam, degrees.
    pub top_deg: f64,
    /// Elevation between neighbouring beams, degrees.
    pub step_deg: f64,
}

/// A sensor's geometry and radiometry (docs/projection.md, docs/weather.md and
/// docs/simulator.md list the values and where they come from).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Description {
    /// The name.
    pub name: &'static str,
    /// Beam elevations, as runs from the top beam down.
    pub beam_runs: &'static [BeamRun],
    /// Upper edge of the vertical field the range image covers, degrees.
    pub fov_up_deg: f64,
    /// Lower edge of that field, degrees (negative is below the horizon).
    pub fov_down_deg: f64,
    /// Columns of the range image over 360 degrees of azimuth.
    pub image_columns: usize,
    /// Firings per revolution (the azimuth resolution is 360 / firings degrees).
    pub firings: usize,
    /// Revolutions per second.
    pub rate_hz: f64,
    /// Nearest reported range (the vehicle itself is nearer), metres.
    pub min_range: f64,
    /// Farthest range the recorded scans hold returns at, metres.
    pub max_range: f64,
    /// Farthest range the datasheet rates, metres: the weakest echo the sensor reports
    /// comes from there.
    pub rated_range: f64,
    /// Range accuracy, one standard deviation, metres.
    pub range_accuracy: f64,
    /// Full beam divergence, radians.
    pub divergence: f64,
    /// Detection threshold over the weakest reported echo's power (Hahner's noise-floor
    /// ratio).
    pub noise_floor_ratio: f64,
    /// Range at which a 10 % reflective target at normal incidence is still detected,
    /// metres.
    pub detection_range: f64,
    /// Share of beams lost at random.
    pub dropout: f64,
    /// Full scale of the stored intensities: 1 for KITTI's reflectance, 255 for the 8-bit
    /// counts of the others (Ouster, Boreas, HDL-32E, VLP-16).
    pub intensity_scale: f64,
    /// Height of the sensor frame's origin above the road on the dataset's vehicle, metres.
    pub mount_height: f64,
    /// Height of the beams' origin above the sensor frame's origin, metres.
    pub beam_height: f64,
    /// Spread (standard deviation of the logarithm) of the beams' intensity gains.
    pub gain_spread: f64,
    /// Share of weak beams.
    pub weak_beams: f64,
}

impl Description {
    /// Beams (rings).
    pub fn beams(&self) -> usize {
        self.beam_runs.iter().map(|run| run.beams).sum()
    }

    /// Beam elevations, degrees, from the top beam down.
    pub fn elevations_deg(&self) -> Vec<f64> {
        self.beam_runs
            .iter()
            .flat_map(|run| (0..run.beams).map(|i| run.top_deg - i as f64 * run.step_deg))
            .collect()
    }
}

/// Velodyne HDL-64E as in KITTI. The range image uses OverlapTransformer's field (+3 to
/// -25 deg, 64 x 1024); the lasers: the upper 32 from +2 to -8.33 deg at ~1/3 deg, the
/// lower 32 from -8.83 to -24.33 deg at 1/2 deg; 0.17 deg azimuth steps at 10 Hz. No
/// return beyond 80 m (none of the real KITTI scans has one), though the datasheet rates
/// 120 m: the floor power 0.9 / 120^2 is what the real scans show (fewer than 1 % of their
/// non-zero returns are weaker). The lasers sit about 0.2 m above the origin of KITTI's
/// Velodyne frame (fitted on the real scans); each laser has its own gain, and in scan
/// 00/000000, 3 of 53 ground rings have a median reflectance of 0.0 and 3 of 0.11-0.14,
/// against 0.29 for the others.
const HDL64: Description = Description {
    name: "hdl64",
    beam_runs: &[
        BeamRun {
            beams: 32,
            top_deg: 2.0,
            step_deg: 10.33 / 31.0,
        },
        BeamRun {
            beams: 32,
            top_deg: -8.83,
            step_deg: 0.5,
        },
    ],
    fov_up_deg: 3.0,
    fov_down_deg: -25.0,
    image_columns: 1024,
    firings: 2083,
    rate_hz: 10.0,
    min_range: 2.0,
    max_range: 80.0,
    rated_range: 120.0,
    range_accuracy: 0.02,
    divergence: 3e-3,
    noise_floor_ratio: 0.7,
    detection_range: 50.0,
    dropout: 0.005,
    intensity_scale: 1.0,
    mount_height: 1.73,
    beam_height: 0.2,
    gain_spread: 0.15,
    weak_beams: 0.12,
};

/// Ouster OS1-64 (gen 1): 64 uniform beams over +16.6 to -16.6 deg, 1024 columns, 1-120 m,
/// 0.18 deg divergence, 3 cm, 8-bit intensities.
const OS1_64: Description = Description {
    name: "os1-64",
    beam_runs: &[BeamRun {
        beams: 64,
        top_deg: 16.6,
        step_deg: 33.2 / 63.0,
    }],
    fov_up_deg: 16.6,
    fov_down_deg: -16.6,
    image_columns: 1024,
    firings: 1024,
    rate_hz: 10.0,
    min_range: 1.0,
    max_range: 120.0,
    rated_range: 120.0,
    range_accuracy: 0.03,
    divergence: 3.1e-3,
    noise_floor_ratio: 0.7,
    detection_range: 40.0,
    dropout: 0.005,
    intensity_scale: 255.0,
    mount_height: 1.8,
    beam_height: 0.0,
    gain_spread: 0.1,
    weak_beams: 0.0,
};

/// A 128-beam Velodyne like Boreas's Alpha Prime: +15 to -25 deg, beams densest (0.11 deg)
/// between +3 and -4.9 deg, 0.8 deg above, 0.5 deg below; 0.2 deg azimuth steps at 10 Hz;
/// 2-200 m, 3 cm, 8-bit intensities; a 128 x 2048 range image.
const VLS128: Description = Description {
    name: "vls128",
    beam_runs: &[
        BeamRun {
            beams: 15,
            top_deg: 15.0,
            step_deg: 0.8,
        },
        BeamRun {
            beams: 73,
            top_deg: 3.0,
            step_deg: 0.11,
        },
        BeamRun {
            beams: 40,
            top_deg: -5.42,
            step_deg: 0.5,
        },
    ],
    fov_up_deg: 15.0,
    fov_down_deg: -25.0,
    image_columns: 2048,
    firings: 1800,
    rate_hz: 10.0,
    min_range: 2.0,
    max_range: 200.0,
    rated_range: 200.0,
    range_accuracy: 0.03,
    divergence: 3e-3,
    noise_floor_ratio: 0.7,
    detection_range: 120.0,
    dropout: 0.005,
    intensity_scale: 255.0,
    mount_height: 2.0,
    beam_height: 0.0,
    gain_spread: 0.1,
    weak_beams: 0.0,
};

/// Velodyne HDL-32E: 32 beams at 1.33 deg from +10.67 to -30.67 deg; a firing every 46.08
/// us, 2170 per revolution at 10 Hz (0.17 deg); rated to 100 m, < 2 cm; 8-bit calibrated
/// reflectivity. The datasheet gives no 10 % target range nor divergence: the HDL-64E's
/// (50 m, 3 mrad) are assumed. A 32 x 1024 range image.
const HDL32: Description = Description {
    name: "hdl32",
    beam_runs: &[BeamRun {
        beams: 32,
        top_deg: 10.67,
        step_deg: 41.34 / 31.0,
    }],
    fov_up_deg: 10.67,
    fov_down_deg: -30.67,
    image_columns: 1024,
    firings: 2170,
    rate_hz: 10.0,
    min_range: 1.0,
    max_range: 100.0,
    rated_range: 100.0,
    range_accuracy: 0.02,
    divergence: 3e-3,
    noise_floor_ratio: 0.7,
    detection_range: 50.0,
    dropout: 0.005,
    intensity_scale: 255.0,
    mount_height: 1.8,
    beam_height: 0.0,
    gain_spread: 0.1,
    weak_beams: 0.0,
};

/// Velodyne VLP-16: 16 beams at 2 deg from +15 to -15 deg; 0.2 deg azimuth steps at 10 Hz
/// (1800 firings); rated to 100 m, 3 cm; 3 mrad horizontal divergence; 8-bit calibrated
/// reflectivity. The rest as the HDL-32E's (a 10 % target assumed seen to 50 m). A 16 x 1024
/// range image.
const VLP16: Description = Description {
    name: "vlp16",
    beam_runs: &[BeamRun {
        beams: 16,
        top_deg: 15.0,
        step_deg: 2.0,
    }],
    fov_up_deg: 15.0,
    fov_down_deg: -15.0,
    firings: 1800,
    range_accuracy: 0.03,
    ..HDL32
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_an_unknown_name_lists_the_known_ones() {
        for sensor in Sensor::ALL {
            assert_eq!(sensor.name().parse::<Sensor>(), Ok(sensor));
        }
        let err = "vlp32".parse::<Sensor>().unwrap_err();
        assert_eq!(
            err.to_string(),
            "unknown sensor 'vlp32': known sensors are hdl64, os1-64, vls128, hdl32, vlp16"
        );
    }

    #[test]
    fn elevations_fall_from_the_top_beam_and_count_the_beams() {
        for sensor in Sensor::ALL {
            let d = sensor.description();
            let elevations = d.elevations_deg();
            assert_eq!(elevations.len(), d.beams(), "{sensor}");
            assert!(elevations.windows(2).all(|w| w[0] > w[1]), "{sensor}");
        }
        let hdl64 = Sensor::Hdl64.description().elevations_deg();
        assert_eq!(hdl64[0], 2.0);
        assert_eq!(hdl64[31], 2.0 - 31.0 * (10.33 / 31.0));
        assert_eq!(hdl64[63], -8.83 - 31.0 * 0.5);
        assert_eq!(Sensor::Vls128.description().beams(), 128);
        let hdl32 = Sensor::Hdl32.description().elevations_deg();
        assert!((hdl32[31] + 30.67).abs() < 1e-9, "{}", hdl32[31]);
        assert_eq!(Sensor::Vlp16.description().elevations_deg()[15], -15.0);
    }
}
