//! Why a degradation was refused, and the check every model's parameters go through.

use thiserror::Error;

use super::Kind;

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
        /// Index of the point in the cloud; the weather command names its record in the
        /// scan's file instead (records with a NaN are not in the cloud).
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
