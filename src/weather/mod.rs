//! Adverse weather for any scan: fog, rain, snow, wet ground and sensor corruptions.
//!
//! Every model follows the equations in `../shared/reference/WEATHER.md`; `docs/weather.md`
//! lists every parameter with its unit and the severities the datasets use. A model takes a
//! clean scan, the sensor that recorded it and a seed, and returns the degraded scan with a
//! label per point ([`LABEL_SCENE`] or [`LABEL_WEATHER`]) and the clean point each output
//! point comes from. The same (scan, weather, sensor, seed) always gives the same output.
//!
//! Conventions shared by every model:
//! - Intensities are KITTI reflectance in [0, 1]; a scan with a value outside is refused.
//! - A return in the clean scan was detected, so its power was at least the sensor's floor
//!   ([`Sensor::floor_power`]): its reflectance counts as at least the floor's
//!   ([`Sensor::effective_reflectance`]). KITTI's zero-reflectance returns are such floor
//!   echoes, the weakest the sensor reports, and the first that weather drowns.
//! - A weakened echo is lost below the detection threshold ([`Sensor::detection_power`]).
//! - No output point lies outside the sensor's range limits: a point a model moves there
//!   (or a clean point already there) is not reported.
//!
//! ```no_run
//! use itdnet::lidar::points::{self, Format, Limits};
//! use itdnet::weather::{self, Kind, Sensor, Severity, Weather};
//! let path = "../shared/data/kitti/sequences/00/velodyne/000000.bin";
//! let cloud = points::read(path.as_ref(), Format::KittiBin, Limits::default())?;
//! let fog = Weather::preset(Kind::Fog, Severity::Heavy);
//! let degraded = weather::apply(&cloud, &fog, &Sensor::hdl64(), 7)?;
//! println!("{} of {} points", degraded.cloud.points.len(), cloud.points.len());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::fmt;
use std::str::FromStr;

use rand::SeedableRng;
use rand_distr::{Distribution, Poisson};
use rand_pcg::Pcg64Mcg;
use serde::Serialize;
use thiserror::Error;

use crate::lidar::points::{Point, PointCloud};

pub mod corruptions;
pub mod dataset;
pub mod figures;
pub mod fog;
pub mod rain;
mod rings;
pub mod snow;
pub mod twin;
pub mod wet_ground;

pub use corruptions::{BeamMissing, CrossSensor, Crosstalk, MotionBlur};
pub use fog::FogParams;
pub use rain::RainParams;
pub use snow::{SnowModel, SnowParams};
pub use wet_ground::WetGroundParams;

/// Label of a return from the scene (SemanticKITTI's "unlabeled": we know no semantics).
pub const LABEL_SCENE: u32 = 0;
/// Label of a return from the weather itself or displaced by a corruption
/// (SemanticKITTI's "outlier").
pub const LABEL_WEATHER: u32 = 1;

/// The random generator of every model: PCG, whose output is fixed by its specification,
/// so a seed gives the same scan on every platform and every version of `rand`.
pub(crate) type Rng = Pcg64Mcg;

/// Why a degradation was refused.
#[derive(Debug, Error, PartialEq)]
pub enum WeatherError {
    /// A parameter is outside its physical range.
    #[error("{parameter} = {value}: {requirement}")]
    InvalidParameter {
        /// The parameter, with its unit.
        parameter: &'static str,
        /// The value given.
        value: f64,
        /// What it must satisfy.
        requirement: &'static str,
    },
    /// A physical parameter was given for a kind it does not belong to.
    #[error("{option} does not apply to {kind}")]
    NotApplicable {
        /// The parameter.
        option: &'static str,
        /// The kind asked for.
        kind: Kind,
    },
    /// An intensity is outside the sensor's scale.
    #[error(
        "point {index}: intensity {value} is outside [0, {scale}], the sensor's intensity scale \
         (KITTI stores reflectance in [0, 1]; 8-bit Ouster or Boreas scans need their sensor)"
    )]
    IntensityOutOfRange {
        /// Index of the point.
        index: usize,
        /// The intensity found.
        value: f32,
        /// The sensor's full scale.
        scale: f32,
    },
    /// The ring-based corruptions need a scan stored ring after ring, as KITTI's are.
    #[error(
        "the scan holds at least {found} rings but the sensor has {rings}: it is not stored ring by ring"
    )]
    NotRingOrdered {
        /// Rings counted from the point order.
        found: usize,
        /// Rings of the sensor.
        rings: usize,
    },
    /// A name that is not a kind, a severity or a snow model.
    #[error("unknown {what} '{name}': expected one of {expected}")]
    UnknownName {
        /// What was being named.
        what: &'static str,
        /// The name given.
        name: String,
        /// The accepted names.
        expected: String,
    },
}

/// Checks a parameter against a condition, naming it when it fails.
pub(crate) fn require(
    ok: bool,
    parameter: &'static str,
    value: f64,
    requirement: &'static str,
) -> Result<(), WeatherError> {
    if ok {
        Ok(())
    } else {
        Err(WeatherError::InvalidParameter {
            parameter,
            value,
            requirement,
        })
    }
}

/// What degrades a scan.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Kind {
    /// Fog: attenuation and the fog's own echo.
    Fog,
    /// Rain: drop echoes, attenuation, range noise.
    Rain,
    /// Snowfall: flake echoes and occlusion.
    Snow,
    /// A water film on the ground.
    WetGround,
    /// Whole rings missing.
    BeamMissing,
    /// Echoes of other sensors.
    Crosstalk,
    /// Jitter of the whole scan and of each point.
    MotionBlur,
    /// A sensor with fewer rings and half the horizontal resolution.
    CrossSensor,
}

impl Kind {
    /// Every kind, in the order the documentation lists them.
    pub const ALL: [Kind; 8] = [
        Kind::Fog,
        Kind::Rain,
        Kind::Snow,
        Kind::WetGround,
        Kind::BeamMissing,
        Kind::Crosstalk,
        Kind::MotionBlur,
        Kind::CrossSensor,
    ];

    /// The name the command line and the folders use.
    pub fn name(self) -> &'static str {
        match self {
            Kind::Fog => "fog",
            Kind::Rain => "rain",
            Kind::Snow => "snow",
            Kind::WetGround => "wet-ground",
            Kind::BeamMissing => "beam-missing",
            Kind::Crosstalk => "crosstalk",
            Kind::MotionBlur => "motion-blur",
            Kind::CrossSensor => "cross-sensor",
        }
    }
}

/// Severity levels, as Robo3D names them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Severity {
    /// Light.
    Light,
    /// Moderate.
    Moderate,
    /// Heavy.
    Heavy,
}

impl Severity {
    /// Every severity, lightest first.
    pub const ALL: [Severity; 3] = [Severity::Light, Severity::Moderate, Severity::Heavy];

    /// The name the command line and the folders use.
    pub fn name(self) -> &'static str {
        match self {
            Severity::Light => "light",
            Severity::Moderate => "moderate",
            Severity::Heavy => "heavy",
        }
    }

    /// Picks the value of this severity from (light, moderate, heavy).
    pub(crate) fn pick<T>(self, light: T, moderate: T, heavy: T) -> T {
        match self {
            Severity::Light => light,
            Severity::Moderate => moderate,
            Severity::Heavy => heavy,
        }
    }
}

/// Parses one of `names` (the values of `all`), or says which names exist.
fn parse_name<T: Copy>(
    what: &'static str,
    s: &str,
    all: &[T],
    name: fn(T) -> &'static str,
) -> Result<T, WeatherError> {
    all.iter()
        .copied()
        .find(|&v| name(v) == s)
        .ok_or_else(|| WeatherError::UnknownName {
            what,
            name: s.to_owned(),
            expected: all.iter().map(|&v| name(v)).collect::<Vec<_>>().join(", "),
        })
}

impl FromStr for Kind {
    type Err = WeatherError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        parse_name("weather kind", s, &Kind::ALL, Kind::name)
    }
}

impl FromStr for Severity {
    type Err = WeatherError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        parse_name("severity", s, &Severity::ALL, Severity::name)
    }
}

impl fmt::Display for Kind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl fmt::Display for Severity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One degradation with all its parameters, in physical units.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Weather {
    /// Fog (Hahner et al. 2021).
    Fog(FogParams),
    /// Rain (LISA Monte Carlo drops).
    Rain(RainParams),
    /// Snowfall (Hahner et al. 2022, or LISA).
    Snow(SnowParams),
    /// Wet ground.
    WetGround(WetGroundParams),
    /// Robo3D beam missing.
    BeamMissing(BeamMissing),
    /// Robo3D crosstalk.
    Crosstalk(Crosstalk),
    /// Robo3D motion blur.
    MotionBlur(MotionBlur),
    /// Robo3D cross-sensor.
    CrossSensor(CrossSensor),
}

impl Weather {
    /// The documented parameters of a kind at a severity (docs/weather.md).
    pub fn preset(kind: Kind, severity: Severity) -> Weather {
        match kind {
            Kind::Fog => Weather::Fog(FogParams::preset(severity)),
            Kind::Rain => Weather::Rain(RainParams::preset(severity)),
            Kind::Snow => Weather::Snow(SnowParams::preset(severity)),
            Kind::WetGround => Weather::WetGround(WetGroundParams::preset(severity)),
            Kind::BeamMissing => Weather::BeamMissing(BeamMissing::preset(severity)),
            Kind::Crosstalk => Weather::Crosstalk(Crosstalk::preset(severity)),
            Kind::MotionBlur => Weather::MotionBlur(MotionBlur::preset(severity)),
            Kind::CrossSensor => Weather::CrossSensor(CrossSensor::preset(severity)),
        }
    }

    /// A kind at a severity with some physical parameters set explicitly. Fog given only
    /// alpha takes the backscatter that goes with it (beta = 0.046 / MOR).
    pub fn with_overrides(
        kind: Kind,
        severity: Severity,
        overrides: &Overrides,
    ) -> Result<Weather, WeatherError> {
        let mut weather = Weather::preset(kind, severity);
        let misplaced = |option| Err(WeatherError::NotApplicable { option, kind });
        let o = overrides;
        match &mut weather {
            Weather::Fog(fog) => {
                if let Some(alpha) = o.alpha {
                    *fog = FogParams::from_alpha(alpha);
                }
                if let Some(beta) = o.beta {
                    fog.beta = beta;
                }
            }
            Weather::Rain(rain) => {
                if let Some(rate) = o.rain_rate {
                    rain.rate_mm_h = rate;
                }
            }
            Weather::Snow(snow) => {
                if let Some(rate) = o.snowfall_rate {
                    snow.rate_mm_h = rate;
                }
                if let Some(v) = o.terminal_velocity {
                    snow.terminal_velocity_m_s = v;
                }
                if let Some(model) = o.snow_model {
                    snow.model = model;
                }
            }
            Weather::WetGround(wet) => {
                if let Some(h) = o.water_height {
                    wet.water_height_mm = h;
                }
            }
            _ => {}
        }
        let belongs = [
            ("alpha", o.alpha.is_some(), Kind::Fog),
            ("beta", o.beta.is_some(), Kind::Fog),
            ("rain rate", o.rain_rate.is_some(), Kind::Rain),
            ("snowfall rate", o.snowfall_rate.is_some(), Kind::Snow),
            (
                "terminal velocity",
                o.terminal_velocity.is_some(),
                Kind::Snow,
            ),
            ("snow model", o.snow_model.is_some(), Kind::Snow),
            ("water height", o.water_height.is_some(), Kind::WetGround),
        ];
        for (option, given, owner) in belongs {
            if given && owner != kind {
                return misplaced(option);
            }
        }
        weather.validate()?;
        Ok(weather)
    }

    /// The kind of this degradation.
    pub fn kind(&self) -> Kind {
        match self {
            Weather::Fog(_) => Kind::Fog,
            Weather::Rain(_) => Kind::Rain,
            Weather::Snow(_) => Kind::Snow,
            Weather::WetGround(_) => Kind::WetGround,
            Weather::BeamMissing(_) => Kind::BeamMissing,
            Weather::Crosstalk(_) => Kind::Crosstalk,
            Weather::MotionBlur(_) => Kind::MotionBlur,
            Weather::CrossSensor(_) => Kind::CrossSensor,
        }
    }

    /// Refuses parameters outside their physical range.
    pub fn validate(&self) -> Result<(), WeatherError> {
        match self {
            Weather::Fog(p) => p.validate(),
            Weather::Rain(p) => p.validate(),
            Weather::Snow(p) => p.validate(),
            Weather::WetGround(p) => p.validate(),
            Weather::BeamMissing(p) => p.validate(),
            Weather::Crosstalk(p) => p.validate(),
            Weather::MotionBlur(p) => p.validate(),
            Weather::CrossSensor(p) => p.validate(),
        }
    }
}

/// Physical parameters set explicitly on top of a severity (`None`: the severity's value).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Overrides {
    /// Fog extinction alpha, 1/m.
    pub alpha: Option<f64>,
    /// Fog backscatter beta, 1/(m sr).
    pub beta: Option<f64>,
    /// Rain rate, mm/h.
    pub rain_rate: Option<f64>,
    /// Snowfall rate (water equivalent), mm/h.
    pub snowfall_rate: Option<f64>,
    /// Terminal velocity of the flakes, m/s.
    pub terminal_velocity: Option<f64>,
    /// Which snow model.
    pub snow_model: Option<SnowModel>,
    /// Height of the water film on the ground, mm.
    pub water_height: Option<f64>,
}

impl Overrides {
    /// True when nothing is overridden: the severity's preset applies as it is.
    pub fn is_empty(&self) -> bool {
        *self == Overrides::default()
    }
}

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
    /// counts of Ouster and Boreas scans. The models work in reflectance [0, 1].
    pub intensity_scale: f64,
}

impl Sensor {
    /// Velodyne HDL-64E as in KITTI. r_min matches the `hdl64` projection (nearer returns
    /// are the car itself); r_max is the datasheet's, and its floor power 0.9 / r_max^2 is
    /// what the real KITTI scans show: fewer than 1 % of their non-zero returns are weaker.
    pub fn hdl64() -> Self {
        Self {
            rings: 64,
            r_min: 2.0,
            r_max: 120.0,
            divergence: 3e-3,
            range_accuracy: 0.02,
            noise_floor_ratio: 0.7,
            intensity_scale: 1.0,
        }
    }

    /// Ouster OS1-64 (the simulator's `os1-64`): 1-120 m, 0.18 deg divergence, 3 cm, 8-bit
    /// intensities.
    pub fn os1_64() -> Self {
        Self {
            rings: 64,
            r_min: 1.0,
            r_max: 120.0,
            divergence: 3.1e-3,
            range_accuracy: 0.03,
            noise_floor_ratio: 0.7,
            intensity_scale: 255.0,
        }
    }

    /// A 128-beam Velodyne like Boreas's (the simulator's `vls128`): 2-200 m, 3 cm, 8-bit
    /// intensities.
    pub fn vls128() -> Self {
        Self {
            rings: 128,
            r_min: 2.0,
            r_max: 200.0,
            divergence: 3e-3,
            range_accuracy: 0.03,
            noise_floor_ratio: 0.7,
            intensity_scale: 255.0,
        }
    }

    /// The preset called `name`: `hdl64`, `os1-64` or `vls128` (the simulator's and the
    /// projection's names).
    pub fn preset(name: &str) -> Result<Self, WeatherError> {
        match name {
            "hdl64" => Ok(Self::hdl64()),
            "os1-64" => Ok(Self::os1_64()),
            "vls128" => Ok(Self::vls128()),
            _ => Err(WeatherError::UnknownName {
                what: "sensor",
                name: name.to_owned(),
                expected: "hdl64, os1-64, vls128".into(),
            }),
        }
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

/// A degraded scan.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Degraded {
    /// The points the sensor reports.
    pub cloud: PointCloud,
    /// Per point: [`LABEL_SCENE`] or [`LABEL_WEATHER`].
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
    fn new(sensor: &Sensor, capacity: usize) -> Self {
        let degraded = Degraded {
            cloud: PointCloud {
                points: Vec::with_capacity(capacity),
            },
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
}

/// Degrades `cloud` by `weather` as `sensor` would see it; deterministic in `seed`.
pub fn apply(
    cloud: &PointCloud,
    weather: &Weather,
    sensor: &Sensor,
    seed: u64,
) -> Result<Degraded, WeatherError> {
    weather.validate()?;
    sensor.validate()?;
    let scale = sensor.intensity_scale as f32;
    if let Some((index, p)) = cloud
        .points
        .iter()
        .enumerate()
        .find(|(_, p)| !(0.0..=scale).contains(&p.intensity))
    {
        return Err(WeatherError::IntensityOutOfRange {
            index,
            value: p.intensity,
            scale,
        });
    }
    // The models work in reflectance: other scales go down to it here and back up at the end.
    let reflectance;
    let cloud = if scale == 1.0 {
        cloud
    } else {
        let mut scaled = cloud.clone();
        scaled.points.iter_mut().for_each(|p| p.intensity /= scale);
        reflectance = scaled;
        &reflectance
    };
    let mut rng = Rng::seed_from_u64(seed);
    let mut out = Output::new(sensor, cloud.points.len());
    match weather {
        Weather::Fog(p) => fog::apply(cloud, p, sensor, &mut rng, &mut out),
        Weather::Rain(p) => rain::apply(cloud, p, sensor, &mut rng, &mut out),
        Weather::Snow(p) => snow::apply(cloud, p, sensor, &mut rng, &mut out),
        Weather::WetGround(p) => wet_ground::apply(cloud, p, sensor, &mut out),
        Weather::BeamMissing(p) => p.apply(cloud, sensor, &mut rng, &mut out)?,
        Weather::Crosstalk(p) => p.apply(cloud, &mut rng, &mut out),
        Weather::MotionBlur(p) => p.apply(cloud, &mut rng, &mut out),
        Weather::CrossSensor(p) => p.apply(cloud, sensor, &mut out)?,
    }
    let mut degraded = out.degraded;
    if scale != 1.0 {
        degraded
            .cloud
            .points
            .iter_mut()
            .for_each(|p| p.intensity *= scale);
    }
    Ok(degraded)
}

/// A Poisson count: inversion for the small means the models draw per beam, rand_distr's
/// sampler beyond (where e^-mean would underflow).
pub(crate) fn poisson(rng: &mut Rng, mean: f64) -> usize {
    if mean <= 0.0 {
        return 0;
    }
    if mean > 30.0 {
        return Poisson::new(mean).map_or(0, |d| d.sample(rng) as usize);
    }
    let u: f64 = rand::RngExt::random(rng);
    let (mut k, mut term) = (0, (-mean).exp());
    let mut cumulative = term;
    while u > cumulative && term > 0.0 {
        k += 1;
        term *= mean / k as f64;
        cumulative += term;
    }
    k
}

/// Composite Simpson rule of `f` on [a, b] with `n` (even) intervals.
pub(crate) fn simpson(f: impl Fn(f64) -> f64, a: f64, b: f64, n: usize) -> f64 {
    let h = (b - a) / n as f64;
    let inner: f64 = (1..n)
        .map(|i| f(a + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 })
        .sum();
    (f(a) + inner + f(b)) * h / 3.0
}

#[cfg(test)]
pub(crate) mod test_scans {
    //! Synthetic scans for the models' tests.
    use super::*;

    /// One point per (range, reflectance) pair, straight ahead and slightly down so that no
    /// two share a direction: a beam each.
    pub(crate) fn beams(ranges: &[f64], reflectance: f32) -> PointCloud {
        PointCloud {
            points: ranges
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
        }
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
        PointCloud { points }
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
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_list_the_known_ones() {
        for kind in Kind::ALL {
            assert_eq!(kind.name().parse::<Kind>().unwrap(), kind);
        }
        for severity in Severity::ALL {
            assert_eq!(severity.name().parse::<Severity>().unwrap(), severity);
        }
        let err = "hail".parse::<Kind>().unwrap_err();
        assert!(err.to_string().contains("fog, rain, snow"), "{err}");
    }

    #[test]
    fn every_preset_is_valid() {
        for kind in Kind::ALL {
            for severity in Severity::ALL {
                let weather = Weather::preset(kind, severity);
                weather.validate().unwrap();
                assert_eq!(weather.kind(), kind);
            }
        }
        Sensor::hdl64().validate().unwrap();
    }

    #[test]
    fn fog_given_alpha_alone_takes_its_backscatter() {
        let overrides = Overrides {
            alpha: Some(0.06),
            ..Overrides::default()
        };
        let Weather::Fog(fog) =
            Weather::with_overrides(Kind::Fog, Severity::Light, &overrides).unwrap()
        else {
            panic!("not fog")
        };
        assert_eq!(fog, FogParams::from_alpha(0.06));
    }

    #[test]
    fn a_parameter_of_another_kind_is_refused() {
        let overrides = Overrides {
            rain_rate: Some(10.0),
            ..Overrides::default()
        };
        let err = Weather::with_overrides(Kind::Fog, Severity::Light, &overrides).unwrap_err();
        assert_eq!(
            err,
            WeatherError::NotApplicable {
                option: "rain rate",
                kind: Kind::Fog
            }
        );
        let overrides = Overrides {
            rain_rate: Some(-1.0),
            ..Overrides::default()
        };
        assert!(matches!(
            Weather::with_overrides(Kind::Rain, Severity::Light, &overrides),
            Err(WeatherError::InvalidParameter { .. })
        ));
    }

    #[test]
    fn intensity_outside_reflectance_range_is_refused() {
        let cloud = PointCloud {
            points: vec![Point {
                x: 10.0,
                y: 0.0,
                z: 0.0,
                intensity: 37.0,
            }],
        };
        let fog = Weather::preset(Kind::Fog, Severity::Light);
        assert_eq!(
            apply(&cloud, &fog, &Sensor::hdl64(), 0),
            Err(WeatherError::IntensityOutOfRange {
                index: 0,
                value: 37.0,
                scale: 1.0
            })
        );
    }

    #[test]
    fn eight_bit_intensities_are_degraded_as_reflectance_and_written_back_in_their_scale() {
        let cloud = |intensity: f32| PointCloud {
            points: (0..400)
                .map(|i| Point {
                    x: 3.0 + i as f32 * 0.1,
                    y: (i % 7) as f32 - 3.0,
                    z: -1.0,
                    intensity,
                })
                .collect(),
        };
        let fog = Weather::preset(Kind::Fog, Severity::Heavy);
        let in_reflectance = Sensor {
            intensity_scale: 1.0,
            ..Sensor::vls128()
        };
        let eight_bit = apply(&cloud(127.5), &fog, &Sensor::vls128(), 3).unwrap();
        let reflectance = apply(&cloud(0.5), &fog, &in_reflectance, 3).unwrap();
        assert_eq!(eight_bit.labels, reflectance.labels);
        assert!(eight_bit.labels.contains(&LABEL_WEATHER));
        for (p, q) in eight_bit.cloud.points.iter().zip(&reflectance.cloud.points) {
            assert_eq!((p.x, p.y, p.z), (q.x, q.y, q.z));
            assert!((p.intensity - 255.0 * q.intensity).abs() < 1e-3);
        }
        assert_eq!(
            apply(&cloud(300.0), &fog, &Sensor::vls128(), 3),
            Err(WeatherError::IntensityOutOfRange {
                index: 0,
                value: 300.0,
                scale: 255.0
            })
        );
        assert!(Sensor::preset("hdl32").is_err());
    }

    #[test]
    fn poisson_counts_have_the_asked_mean() {
        let mut rng = Rng::seed_from_u64(1);
        for mean in [0.01, 0.7, 4.0, 80.0] {
            let n = 20_000;
            let total: usize = (0..n).map(|_| poisson(&mut rng, mean)).sum();
            let measured = total as f64 / n as f64;
            // Five standard errors of the mean.
            assert!(
                (measured - mean).abs() < 5.0 * (mean / n as f64).sqrt(),
                "{mean}: {measured}"
            );
        }
    }

    #[test]
    fn simpson_is_exact_for_cubics() {
        let v = simpson(|x| x * x * x - x, 0.0, 2.0, 2);
        assert!((v - 2.0).abs() < 1e-12, "{v}");
    }
}
