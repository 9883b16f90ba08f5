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

use rand_pcg::Pcg64Mcg;

pub mod corruptions;
pub mod dataset;
mod degradation;
mod error;
pub mod figures;
pub mod fog;
mod kind;
mod numeric;
mod output;
mod overrides;
pub mod rain;
mod rings;
mod sensor;
pub mod snow;
#[cfg(test)]
pub(crate) mod test_scans;
pub mod twin;
pub mod wet_ground;

pub use corruptions::{BeamMissing, CrossSensor, Crosstalk, MotionBlur};
pub use degradation::{Weather, apply};
pub use error::WeatherError;
pub(crate) use error::require;
pub use fog::FogParams;
pub use kind::{Kind, Severity};
pub(crate) use numeric::{poisson, simpson};
pub use output::Degraded;
pub(crate) use output::Output;
pub use overrides::Overrides;
pub use rain::RainParams;
pub use sensor::Sensor;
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
