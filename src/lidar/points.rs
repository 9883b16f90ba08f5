//! Point clouds: decoding KITTI `.bin`, Boreas `.bin` and PCD, encoding KITTI `.bin`.
//!
//! Every decoder validates what it returns: a whole number of records, finite values,
//! at least one point, at most [`Limits::max_points`] points. Bad input is a
//! [`PointsError`] that says what is wrong and where, never a panic.

use std::path::Path;

use crate::fsutil::IoError;

pub use super::cloud::{Limits, Point, PointCloud, PointsError};
use super::cloud::{check_count, check_finite};

/// The on-disk formats this module reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// KITTI odometry: little-endian f32 records of x, y, z, reflectance.
    KittiBin,
    /// Boreas: little-endian f32 records of x, y, z, intensity, laser number, time.
    BoreasBin,
    /// Point Cloud Data, ASCII or binary.
    Pcd,
}

impl Format {
    /// The format a file name implies: `.pcd` is PCD, anything else KITTI `.bin`
    /// (Boreas `.bin` files cannot be told apart by name and must be asked for).
    pub fn from_path(path: &Path) -> Format {
        match path.extension().and_then(|e| e.to_str()) {
            Some(ext) if ext.eq_ignore_ascii_case("pcd") => Format::Pcd,
            _ => Format::KittiBin,
        }
    }
}

/// Decodes a KITTI `.bin` scan (x, y, z, reflectance as little-endian f32).
pub fn decode_kitti(bytes: &[u8], limits: Limits) -> Result<PointCloud, PointsError> {
    decode_f32_records(bytes, 4, limits)
}

/// Decodes a Boreas `.bin` scan (x, y, z, intensity, laser number, time as little-endian f32);
/// the laser number and time are dropped.
pub fn decode_boreas(bytes: &[u8], limits: Limits) -> Result<PointCloud, PointsError> {
    decode_f32_records(bytes, 6, limits)
}

/// Decodes `bytes` in the given format.
pub fn decode(bytes: &[u8], format: Format, limits: Limits) -> Result<PointCloud, PointsError> {
    match format {
        Format::KittiBin => decode_kitti(bytes, limits),
        Format::BoreasBin => decode_boreas(bytes, limits),
        Format::Pcd => super::pcd::decode_pcd(bytes, limits),
    }
}

/// Reads and decodes a scan file; errors name the file.
pub fn read(path: &Path, format: Format, limits: Limits) -> Result<PointCloud, PointsError> {
    let bytes = std::fs::read(path).map_err(IoError::at(path))?;
    decode(&bytes, format, limits).map_err(|cause| PointsError::InFile {
        path: path.to_owned(),
        cause: Box::new(cause),
    })
}

/// Encodes a cloud as KITTI `.bin` bytes.
pub fn encode_kitti(cloud: &PointCloud) -> Vec<u8> {
    let mut out = Vec::with_capacity(cloud.points.len() * 16);
    for p in &cloud.points {
        for v in [p.x, p.y, p.z, p.intensity] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Writes a cloud as a KITTI `.bin` file.
pub fn write_kitti(path: &Path, cloud: &PointCloud) -> Result<(), PointsError> {
    Ok(std::fs::write(path, encode_kitti(cloud)).map_err(IoError::at(path))?)
}

/// Records of `fields` little-endian f32 values whose first four are x, y, z, intensity.
fn decode_f32_records(
    bytes: &[u8],
    fields: usize,
    limits: Limits,
) -> Result<PointCloud, PointsError> {
    let record_size = fields * 4;
    let rest = bytes.len() % record_size;
    if rest != 0 {
        return Err(PointsError::PartialRecord {
            len: bytes.len(),
            record_size,
            rest,
        });
    }
    let count = bytes.len() / record_size;
    check_count(count, limits)?;
    let f = |r: &[u8], k: usize| {
        f32::from_le_bytes([r[4 * k], r[4 * k + 1], r[4 * k + 2], r[4 * k + 3]])
    };
    let points: Vec<Point> = bytes
        .chunks_exact(record_size)
        .map(|r| Point {
            x: f(r, 0),
            y: f(r, 1),
            z: f(r, 2),
            intensity: f(r, 3),
        })
        .collect();
    // A sum is non-finite if any term is (or if it overflows): one cheap pass, and only
    // then the exact search for the offending value.
    let all_finite = points
        .iter()
        .all(|p| (p.x + p.y + p.z + p.intensity).is_finite());
    if !all_finite {
        for (index, p) in points.iter().enumerate() {
            check_finite(index, p)?;
        }
    }
    Ok(PointCloud { points })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kitti_bytes(values: &[f32]) -> Vec<u8> {
        values.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    #[test]
    fn kitti_round_trip_keeps_every_value() {
        let cloud = PointCloud {
            points: vec![
                Point {
                    x: 1.0,
                    y: -2.0,
                    z: 0.5,
                    intensity: 0.25,
                },
                Point {
                    x: -30.0,
                    y: 4.0,
                    z: -1.75,
                    intensity: 1.0,
                },
            ],
        };
        let decoded = decode_kitti(&encode_kitti(&cloud), Limits::default()).unwrap();
        assert_eq!(decoded, cloud);
    }

    #[test]
    fn kitti_partial_record_is_refused_with_sizes() {
        let err = decode_kitti(&[0u8; 17], Limits::default()).unwrap_err();
        assert!(matches!(
            err,
            PointsError::PartialRecord {
                len: 17,
                record_size: 16,
                rest: 1
            }
        ));
    }

    #[test]
    fn non_finite_value_is_refused_with_its_index_and_field() {
        let bytes = kitti_bytes(&[1.0, 2.0, 3.0, 0.5, 1.0, f32::NAN, 3.0, 0.5]);
        let err = decode_kitti(&bytes, Limits::default()).unwrap_err();
        assert!(
            matches!(
                err,
                PointsError::NonFinite {
                    index: 1,
                    field: "y",
                    ..
                }
            ),
            "{err}"
        );
        let bytes = kitti_bytes(&[1.0, 2.0, 3.0, f32::INFINITY]);
        let err = decode_kitti(&bytes, Limits::default()).unwrap_err();
        assert!(matches!(
            err,
            PointsError::NonFinite {
                index: 0,
                field: "intensity",
                ..
            }
        ));
    }

    #[test]
    fn empty_scan_is_refused() {
        assert!(matches!(
            decode_kitti(&[], Limits::default()),
            Err(PointsError::Empty)
        ));
    }

    #[test]
    fn scan_above_point_limit_is_refused() {
        let bytes = kitti_bytes(&[0.0; 12]);
        let err = decode_kitti(&bytes, Limits { max_points: 2 }).unwrap_err();
        assert!(matches!(
            err,
            PointsError::TooManyPoints { count: 3, limit: 2 }
        ));
    }

    #[test]
    fn boreas_drops_laser_number_and_time() {
        let bytes = kitti_bytes(&[1.0, 2.0, 3.0, 40.0, 7.0, 0.01]);
        let cloud = decode_boreas(&bytes, Limits::default()).unwrap();
        assert_eq!(
            cloud.points,
            vec![Point {
                x: 1.0,
                y: 2.0,
                z: 3.0,
                intensity: 40.0
            }]
        );
        assert!(matches!(
            decode_boreas(&bytes[..16], Limits::default()),
            Err(PointsError::PartialRecord {
                record_size: 24,
                ..
            })
        ));
    }

    #[test]
    fn errors_name_the_file_and_chain_to_their_cause() {
        use std::error::Error as _;
        let missing = Path::new("/no/such/000000.bin");
        let err = read(missing, Format::KittiBin, Limits::default()).unwrap_err();
        assert!(
            err.to_string().starts_with("/no/such/000000.bin: "),
            "{err}"
        );
        let cause = err.source().expect("the I/O error is the source");
        assert!(cause.downcast_ref::<std::io::Error>().is_some());

        let dir = tempfile::tempdir().unwrap();
        let partial = dir.path().join("000000.bin");
        std::fs::write(&partial, [0u8; 17]).unwrap();
        let err = read(&partial, Format::KittiBin, Limits::default()).unwrap_err();
        let cause = err.source().expect("the decoding error is the source");
        assert!(cause.to_string().starts_with("17 bytes"), "{cause}");
    }

    #[test]
    fn format_is_guessed_from_extension() {
        assert_eq!(Format::from_path(Path::new("a/b.PCD")), Format::Pcd);
        assert_eq!(
            Format::from_path(Path::new("a/000001.bin")),
            Format::KittiBin
        );
    }
}
