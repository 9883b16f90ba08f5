//! The kinds of weather and their severities, by the names the command line and the
//! folders use.

use std::fmt;
use std::str::FromStr;

use serde::Serialize;

use super::WeatherError;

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
}
