//! What a scan's numbers mean: the sensor that took it and the full scale of its
//! intensities (1 for KITTI's reflectance, 255 for Ouster's 8-bit counts).
//!
//! A map records the source of its scans ([`ScanSource`]); a query or an upload states its
//! own, or nothing, and [`fit`] decides whether it can be compared with the map's scans:
//! another sensor cannot (another beam layout and field of view), another intensity scale
//! is rescaled to the map's, and intensities above the full scale taken for a scan that
//! stated no scale are refused rather than clamped in silence ([`within_scale`]).
//!
//! ```
//! use itdnet::lidar::cloud::{Point, PointCloud};
//! use itdnet::lidar::sensor::Sensor;
//! use itdnet::lidar::source::{fit, ScanSource, Stated};
//! let map = ScanSource::of(Sensor::Hdl64); // reflectance in [0, 1]
//! let point = Point { x: 10.0, y: 0.0, z: 0.0, intensity: 200.0 };
//! let mut cloud = PointCloud::new(vec![point]);
//! assert!(fit(&map, &Stated::default(), &mut cloud).is_err());
//! let stated = Stated { sensor: None, intensity_scale: Some(255.0) };
//! let fitted = fit(&map, &stated, &mut cloud).unwrap();
//! assert!(fitted.rescaled && (cloud.points[0].intensity - 200.0 / 255.0).abs() < 1e-6);
//! ```

use serde::Serialize;
use thiserror::Error;

use super::cloud::PointCloud;
use super::projection::Projection;
use super::sensor::Sensor;

/// The sensor that took a map's scans, and the full scale of their intensities.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ScanSource {
    /// The sensor.
    #[serde(serialize_with = "sensor_name")]
    pub sensor: Sensor,
    /// The intensity of full reflectance in the scans' files.
    pub intensity_scale: f64,
}

fn sensor_name<S: serde::Serializer>(sensor: &Sensor, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(sensor.name())
}

impl Default for ScanSource {
    /// KITTI's: the HDL-64E, reflectance in [0, 1].
    fn default() -> Self {
        Self::of(Sensor::Hdl64)
    }
}

/// What a client says of its scans: the sensor, the intensity scale, both or neither.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Stated {
    /// The sensor; its own intensity scale unless `intensity_scale` is given.
    pub sensor: Option<Sensor>,
    /// The intensity of full reflectance.
    pub intensity_scale: Option<f64>,
}

/// How a scan was taken as its map's: read with this source, and whether its intensities
/// were rescaled to the map's scale.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Fitted {
    /// The scan's sensor and intensity scale.
    #[serde(flatten)]
    pub source: ScanSource,
    /// Whether its intensities were rescaled to the map's.
    pub rescaled: bool,
}

/// Why a scan cannot be compared with a map's scans.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum Misfit {
    /// The scan is from another sensor.
    #[error(
        "the map holds {map} scans; a {scan} scan cannot be compared with them (another beam \
         layout and field of view): query a map built from {scan} scans"
    )]
    OtherSensor {
        /// The map's sensor.
        map: Sensor,
        /// The scan's.
        scan: Sensor,
    },
    /// A scan that stated no intensity scale has intensities above the one taken for it.
    #[error(
        "the scan's intensities reach {max}, above the full scale {scale} taken for its \
         sensor ({sensor}): say what the scan's scale is (intensity_scale = 255 for 8-bit \
         intensities, 65535 for 16-bit)"
    )]
    AboveScale {
        /// The highest intensity in the scan.
        max: f32,
        /// The full scale taken for the scan.
        scale: f64,
        /// The sensor taken for it.
        sensor: Sensor,
    },
    /// The stated intensity scale is not a positive number within [`SCALE_RANGE`].
    #[error(
        "intensity_scale = {0:?} is not a full scale of intensities: a number from 1e-6 to 1e9 \
         (1 for KITTI's reflectances, 255 for 8-bit, 65535 for 16-bit intensities)"
    )]
    BadScale(f64),
}

/// The intensity scales accepted: wide enough for every sensor's counts, narrow enough that
/// rescaling from one to another stays a finite, normal f32 factor.
pub const SCALE_RANGE: std::ops::RangeInclusive<f64> = 1e-6..=1e9;

impl Misfit {
    /// The option of the request at fault.
    pub fn field(&self) -> &'static str {
        match self {
            Misfit::OtherSensor { .. } => "sensor",
            Misfit::AboveScale { .. } | Misfit::BadScale(_) => "intensity_scale",
        }
    }
}

impl ScanSource {
    /// A sensor's scans as its files store them.
    pub fn of(sensor: Sensor) -> Self {
        Self {
            sensor,
            intensity_scale: sensor.description().intensity_scale,
        }
    }

    /// What `stated` says, the rest taken from `default`: a stated sensor brings its own
    /// scale unless a scale is stated too.
    pub fn stated(stated: &Stated, default: &ScanSource) -> Result<Self, Misfit> {
        let base = stated.sensor.map_or(*default, Self::of);
        let intensity_scale = stated.intensity_scale.unwrap_or(base.intensity_scale);
        if !SCALE_RANGE.contains(&intensity_scale) {
            return Err(Misfit::BadScale(intensity_scale));
        }
        Ok(Self {
            intensity_scale,
            ..base
        })
    }

    /// The projection that makes these scans into the images of graphs trained with
    /// `graphs`: the graphs' image size and ranges, the sensor's own vertical field (so
    /// that its beams fill the rows), intensities over this source's scale.
    pub fn projection(&self, graphs: &Projection) -> Projection {
        let mut projection = graphs.clone();
        if self.sensor.name() != graphs.sensor {
            let d = self.sensor.description();
            projection.sensor = d.name.into();
            projection.fov_up_deg = d.fov_up_deg;
            projection.fov_down_deg = d.fov_down_deg;
        }
        projection.intensity_scale = self.intensity_scale;
        projection
    }
}

/// Refuses a scan whose intensities pass `source`'s full scale, unless the client stated
/// the scale: a scale taken by default (the map's, or that of the sensor the client named)
/// is a guess that such a scan proves wrong, and its intensities would clamp in silence.
pub fn within_scale(
    source: &ScanSource,
    stated: &Stated,
    cloud: &PointCloud,
) -> Result<(), Misfit> {
    if stated.intensity_scale.is_some() {
        return Ok(());
    }
    let max = (cloud.points.iter())
        .map(|p| p.intensity)
        .fold(0.0f32, f32::max);
    // Half a count of slack: a scale is a full scale, and files round.
    if f64::from(max) > source.intensity_scale * 1.002 {
        return Err(Misfit::AboveScale {
            max,
            scale: source.intensity_scale,
            sensor: source.sensor,
        });
    }
    Ok(())
}

/// Whether a scan of which the client said `stated` can be compared with the scans of a
/// map of `map`'s source; its intensities rescaled to the map's scale where they differ.
pub fn fit(map: &ScanSource, stated: &Stated, cloud: &mut PointCloud) -> Result<Fitted, Misfit> {
    let source = ScanSource::stated(stated, map)?;
    if source.sensor != map.sensor {
        return Err(Misfit::OtherSensor {
            map: map.sensor,
            scan: source.sensor,
        });
    }
    within_scale(&source, stated, cloud)?;
    let rescaled = source.intensity_scale != map.intensity_scale;
    if rescaled {
        let factor = (map.intensity_scale / source.intensity_scale) as f32;
        for point in &mut cloud.points {
            point.intensity *= factor;
        }
    }
    Ok(Fitted { source, rescaled })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lidar::cloud::Point;

    fn cloud(intensities: &[f32]) -> PointCloud {
        PointCloud::new(
            intensities
                .iter()
                .map(|&intensity| Point {
                    x: 5.0,
                    y: 0.0,
                    z: 0.0,
                    intensity,
                })
                .collect(),
        )
    }

    #[test]
    fn a_stated_sensor_brings_its_own_scale_unless_a_scale_is_stated() {
        let kitti = ScanSource::default();
        let os1 = Stated {
            sensor: Some(Sensor::Os1_64),
            intensity_scale: None,
        };
        assert_eq!(
            ScanSource::stated(&os1, &kitti).unwrap().intensity_scale,
            255.0
        );
        let os1_16bit = Stated {
            intensity_scale: Some(65535.0),
            ..os1
        };
        assert_eq!(
            ScanSource::stated(&os1_16bit, &kitti).unwrap(),
            ScanSource {
                sensor: Sensor::Os1_64,
                intensity_scale: 65535.0
            }
        );
        let bad = Stated {
            sensor: None,
            intensity_scale: Some(0.0),
        };
        assert_eq!(ScanSource::stated(&bad, &kitti), Err(Misfit::BadScale(0.0)));
        // Positive and finite, but its factor to the map's scale would overflow an f32.
        let tiny = Stated {
            sensor: None,
            intensity_scale: Some(1e-300),
        };
        assert_eq!(
            ScanSource::stated(&tiny, &kitti),
            Err(Misfit::BadScale(1e-300))
        );
    }

    #[test]
    fn eight_bit_intensities_fit_an_os1_map_as_they_are_and_an_hdl64_map_only_when_stated() {
        let os1 = ScanSource::of(Sensor::Os1_64);
        let mut scan = cloud(&[0.0, 17.0, 255.0]);
        let fitted = fit(&os1, &Stated::default(), &mut scan).unwrap();
        assert!(!fitted.rescaled);
        assert_eq!(scan.points[2].intensity, 255.0);

        let hdl64 = ScanSource::default();
        let err = fit(&hdl64, &Stated::default(), &mut scan).unwrap_err();
        assert_eq!(err.field(), "intensity_scale");
        assert!(err.to_string().contains("reach 255"), "{err}");
        let err = fit(
            &hdl64,
            &Stated {
                sensor: Some(Sensor::Os1_64),
                intensity_scale: None,
            },
            &mut scan,
        )
        .unwrap_err();
        assert_eq!(err.field(), "sensor");
        let fitted = fit(
            &hdl64,
            &Stated {
                sensor: None,
                intensity_scale: Some(255.0),
            },
            &mut scan,
        )
        .unwrap();
        assert!(fitted.rescaled);
        assert_eq!(fitted.source.intensity_scale, 255.0);
        assert_eq!(scan.points[2].intensity, 1.0);
        assert!((scan.points[1].intensity - 17.0 / 255.0).abs() < 1e-7);
    }

    #[test]
    fn naming_the_sensor_without_a_scale_still_refuses_intensities_above_its_scale() {
        let os1_map = ScanSource::of(Sensor::Os1_64);
        let mut sixteen_bit = cloud(&[0.0, 4000.0]);
        let named = Stated {
            sensor: Some(Sensor::Os1_64),
            intensity_scale: None,
        };
        let err = fit(&os1_map, &named, &mut sixteen_bit).unwrap_err();
        assert!(
            matches!(err, Misfit::AboveScale { scale: 255.0, .. }),
            "{err}"
        );
        let with_scale = Stated {
            intensity_scale: Some(65535.0),
            ..named
        };
        assert!(
            fit(&os1_map, &with_scale, &mut sixteen_bit)
                .unwrap()
                .rescaled
        );
    }

    #[test]
    fn another_sensors_projection_keeps_the_graphs_image_and_takes_the_sensors_field() {
        let graphs = Projection::hdl64();
        let own = ScanSource::default().projection(&graphs);
        assert_eq!(own, graphs);
        let os1 = ScanSource::of(Sensor::Os1_64).projection(&graphs);
        let d = Sensor::Os1_64.description();
        assert_eq!(
            (os1.height, os1.width, os1.r_max),
            (graphs.height, graphs.width, graphs.r_max)
        );
        assert_eq!(
            (os1.fov_up_deg, os1.fov_down_deg),
            (d.fov_up_deg, d.fov_down_deg)
        );
        assert_eq!(
            (os1.sensor.as_str(), os1.intensity_scale),
            ("os1-64", 255.0)
        );
    }
}
