//! One degradation with its parameters, and the dispatch from it to its model.

use rand::SeedableRng;
use serde::Serialize;

use crate::lidar::points::PointCloud;

use super::output::Output;
use super::{
    BeamMissing, CrossSensor, Crosstalk, Degraded, FogParams, Kind, MotionBlur, RainParams, Rng,
    Sensor, Severity, SnowParams, WeatherError, WetGroundParams, fog, rain, snow, wet_ground,
};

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
    let mut degraded = out.into_degraded();
    if scale != 1.0 {
        degraded
            .cloud
            .points
            .iter_mut()
            .for_each(|p| p.intensity *= scale);
    }
    Ok(degraded)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lidar::{self, points::Point};
    use crate::weather::LABEL_WEATHER;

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
    fn intensity_outside_reflectance_range_is_refused() {
        let cloud = PointCloud::new(vec![Point {
            x: 10.0,
            y: 0.0,
            z: 0.0,
            intensity: 37.0,
        }]);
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
        let cloud = |intensity: f32| {
            PointCloud::new(
                (0..400)
                    .map(|i| Point {
                        x: 3.0 + i as f32 * 0.1,
                        y: (i % 7) as f32 - 3.0,
                        z: -1.0,
                        intensity,
                    })
                    .collect(),
            )
        };
        let fog = Weather::preset(Kind::Fog, Severity::Heavy);
        let in_reflectance = Sensor {
            intensity_scale: 1.0,
            ..Sensor::from(lidar::Sensor::Vls128)
        };
        let eight_bit =
            apply(&cloud(127.5), &fog, &Sensor::from(lidar::Sensor::Vls128), 3).unwrap();
        let reflectance = apply(&cloud(0.5), &fog, &in_reflectance, 3).unwrap();
        assert_eq!(eight_bit.labels, reflectance.labels);
        assert!(eight_bit.labels.contains(&LABEL_WEATHER));
        for (p, q) in eight_bit.cloud.points.iter().zip(&reflectance.cloud.points) {
            assert_eq!((p.x, p.y, p.z), (q.x, q.y, q.z));
            assert!((p.intensity - 255.0 * q.intensity).abs() < 1e-3);
        }
        assert_eq!(
            apply(&cloud(300.0), &fog, &Sensor::from(lidar::Sensor::Vls128), 3),
            Err(WeatherError::IntensityOutOfRange {
                index: 0,
                value: 300.0,
                scale: 255.0
            })
        );
        assert!(Sensor::preset("vlp32").is_err());
    }
}
