//! Physical parameters set explicitly on top of a severity's preset.

use super::{FogParams, Kind, Severity, SnowModel, Weather, WeatherError};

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

    /// The name of the first parameter given, if any.
    fn first_given(&self) -> Option<&'static str> {
        [
            ("alpha", self.alpha.is_some()),
            ("beta", self.beta.is_some()),
            ("rain rate", self.rain_rate.is_some()),
            ("snowfall rate", self.snowfall_rate.is_some()),
            ("terminal velocity", self.terminal_velocity.is_some()),
            ("snow model", self.snow_model.is_some()),
            ("water height", self.water_height.is_some()),
        ]
        .into_iter()
        .find_map(|(name, given)| given.then_some(name))
    }
}

impl Weather {
    /// A kind at a severity with some physical parameters set explicitly. Fog given only
    /// alpha takes the backscatter that goes with it (beta = 0.046 / MOR).
    pub fn with_overrides(
        kind: Kind,
        severity: Severity,
        overrides: &Overrides,
    ) -> Result<Weather, WeatherError> {
        let mut weather = Weather::preset(kind, severity);
        // Each kind takes the parameters it owns; one left over belongs to another kind.
        let mut o = *overrides;
        match &mut weather {
            Weather::Fog(fog) => {
                if let Some(alpha) = o.alpha.take() {
                    *fog = FogParams::from_alpha(alpha);
                }
                if let Some(beta) = o.beta.take() {
                    fog.beta = beta;
                }
            }
            Weather::Rain(rain) => {
                if let Some(rate) = o.rain_rate.take() {
                    rain.rate_mm_h = rate;
                }
            }
            Weather::Snow(snow) => {
                if let Some(rate) = o.snowfall_rate.take() {
                    snow.rate_mm_h = rate;
                }
                if let Some(v) = o.terminal_velocity.take() {
                    snow.terminal_velocity_m_s = v;
                }
                if let Some(model) = o.snow_model.take() {
                    snow.model = model;
                }
            }
            Weather::WetGround(wet) => {
                if let Some(h) = o.water_height.take() {
                    wet.water_height_mm = h;
                }
            }
            _ => {}
        }
        if let Some(option) = o.first_given() {
            return Err(WeatherError::NotApplicable { option, kind });
        }
        weather.validate()?;
        Ok(weather)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
