//! Point clouds: decoding KITTI `.bin`, Boreas `.bin`, PCD, PLY and NumPy `.npy` (N x 4),
//! encoding KITTI `.bin`.
//!
//! Every decoder validates what it returns: a whole number of records, at least one point
//! with finite values (records with a NaN or infinite value are dropped and counted in
//! [`PointCloud::dropped`]), at most [`Limits::max_points`] points. Bad input is a
//! [`PointsError`] that says what is wrong and where, never a panic.

use std::path::Path;

use crate::fsutil::IoError;

pub use super::cloud::{Limits, Point, PointCloud, PointsError};
use super::cloud::{check_count, without_non_finite};

/// The on-disk formats this module reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// KITTI odometry: little-endian f32 records of x, y, z, reflectance.
    KittiBin,
    /// Boreas: little-endian f32 records of x, y, z, intensity, laser number, time.
    BoreasBin,
    /// Point Cloud Data, ASCII or binary.
    Pcd,
    /// PLY, ASCII or binary: the `vertex` element.
    Ply,
    /// A NumPy `.npy` array of N x 4 (or more) float32 or float64 columns: x, y, z,
    /// intensity, then any others (dropped).
    Npy,
    /// A ROS 2 `sensor_msgs/msg/PointCloud2` message in CDR, as a bag stores it
    /// ([`super::pointcloud2`]).
    PointCloud2,
}

impl Format {
    /// The format a file name implies: `.pcd` is PCD, `.ply` PLY, `.npy` NumPy, `.cdr` a
    /// serialized PointCloud2, anything else KITTI `.bin` (Boreas `.bin` files cannot be told
    /// apart by name and must be asked for).
    pub fn from_path(path: &Path) -> Format {
        match path.extension().and_then(|e| e.to_str()) {
            Some(ext) if ext.eq_ignore_ascii_case("pcd") => Format::Pcd,
            Some(ext) if ext.eq_ignore_ascii_case("ply") => Format::Ply,
            Some(ext) if ext.eq_ignore_ascii_case("npy") => Format::Npy,
            Some(ext) if ext.eq_ignore_ascii_case("cdr") => Format::PointCloud2,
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

/// The signatures files begin with: the bytes, what they are called, and the format they
/// open (none: a compressed stream sent without its Content-Encoding). Raw float records
/// have none, and each signature read as the first coordinate (a little-endian
/// f32) is absurd: `# .P` is 1.2e10 m, `VERS` 9e11 m, `ply\n` 1e-32 m, the NumPy magic
/// 2e8 m, gzip's (with no flag or a file name) 8e-40 or 4e-34 m, zstd's -1.5e37 m, a
/// little-endian CDR message's 3.6e-43 m. So no real scan is refused by them.
const SIGNATURES: [(&[u8], &str, Option<Format>); 9] = [
    (b"# .PCD", "PCD", Some(Format::Pcd)),
    (b"VERSION ", "PCD", Some(Format::Pcd)),
    (b"ply\nformat ", "PLY", Some(Format::Ply)),
    (b"ply\r\nformat ", "PLY", Some(Format::Ply)),
    (b"\x93NUMPY", "a NumPy .npy array", Some(Format::Npy)),
    (b"\x1f\x8b\x08\x00", "gzip", None),
    (b"\x1f\x8b\x08\x08", "gzip", None),
    (b"\x28\xb5\x2f\xfd", "zstd", None),
    (
        b"\x00\x01\x00\x00",
        "a CDR-serialized ROS 2 message (PointCloud2)",
        Some(Format::PointCloud2),
    ),
];

/// What the signature `bytes` begin with names, unless it is `format`'s own.
fn detect_other(bytes: &[u8], format: Format) -> Option<&'static str> {
    SIGNATURES
        .iter()
        .find(|(magic, _, _)| bytes.starts_with(magic))
        .filter(|(_, _, of)| *of != Some(format))
        .map(|(_, name, _)| *name)
}

impl Format {
    /// What the format is called in messages.
    pub fn name(self) -> &'static str {
        match self {
            Format::KittiBin => "KITTI .bin (float32 x y z reflectance)",
            Format::BoreasBin => "Boreas .bin (float32 x y z intensity laser time)",
            Format::Pcd => "PCD",
            Format::Ply => "PLY",
            Format::Npy => "a NumPy .npy array",
            Format::PointCloud2 => "a ROS 2 PointCloud2 message (CDR)",
        }
    }
}

/// Decodes `bytes` in the given format. Bytes that begin with another format's signature
/// (a PLY sent as PCD, a PCD or a gzip stream sent as raw records) are refused, naming
/// what they are (`PointsError::Mislabelled`).
pub fn decode(bytes: &[u8], format: Format, limits: Limits) -> Result<PointCloud, PointsError> {
    if let Some(detected) = detect_other(bytes, format) {
        return Err(PointsError::Mislabelled {
            declared: format.name(),
            detected,
        });
    }
    match format {
        Format::KittiBin => decode_kitti(bytes, limits),
        Format::BoreasBin => decode_boreas(bytes, limits),
        Format::Pcd => super::pcd::decode_pcd(bytes, limits),
        Format::Ply => super::ply::decode_ply(bytes, limits),
        Format::Npy => decode_npy(bytes, limits),
        Format::PointCloud2 => super::pointcloud2::decode_pointcloud2(bytes, limits),
    }
}

/// Decodes a NumPy `.npy` array of N rows of x, y, z, intensity (and any further columns,
/// dropped), float32 or float64.
pub fn decode_npy(bytes: &[u8], limits: Limits) -> Result<PointCloud, PointsError> {
    let array = crate::npy::parse(bytes).map_err(|reason| PointsError::Npy { reason })?;
    let [rows, columns] = array.shape[..] else {
        return Err(PointsError::Npy {
            reason: format!(
                "shape {:?}: a scan is a 2-D array of N rows of x y z intensity",
                array.shape
            ),
        });
    };
    if columns < 4 {
        return Err(PointsError::Npy {
            reason: format!("{columns} columns: a scan has 4 (x y z intensity) or more"),
        });
    }
    check_count(rows, limits)?;
    let points: Vec<Point> = array
        .data
        .chunks_exact(columns)
        .map(|r| Point {
            x: r[0],
            y: r[1],
            z: r[2],
            intensity: r[3],
        })
        .collect();
    without_non_finite(points)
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

/// Whether a KITTI `.bin` file of `len` bytes can be a scan within `limits`: a whole number
/// of records, at least one, at most the limit. Known from the file's size alone, so that
/// a sequence's files can be checked before any is read.
pub fn check_kitti_size(len: u64, limits: Limits) -> Result<(), PointsError> {
    check_records(usize::try_from(len).unwrap_or(usize::MAX), 4, limits).map(|_| ())
}

/// The number of records of `fields` f32 values in `len` bytes, checked against `limits`.
fn check_records(len: usize, fields: usize, limits: Limits) -> Result<usize, PointsError> {
    let record_size = fields * 4;
    let rest = len % record_size;
    if rest != 0 {
        return Err(PointsError::PartialRecord {
            len,
            record_size,
            rest,
        });
    }
    let count = len / record_size;
    check_count(count, limits)?;
    Ok(count)
}

/// Records of `fields` little-endian f32 values whose first four are x, y, z, intensity.
fn decode_f32_records(
    bytes: &[u8],
    fields: usize,
    limits: Limits,
) -> Result<PointCloud, PointsError> {
    let record_size = fields * 4;
    check_records(bytes.len(), fields, limits)?;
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
    without_non_finite(points)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kitti_bytes(values: &[f32]) -> Vec<u8> {
        values.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    #[test]
    fn another_formats_file_sent_as_raw_records_is_refused_naming_it() {
        let pcd = format!(
            "{:<64}",
            "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        );
        let ply = format!("{:<64}", "ply\nformat binary_little_endian 1.0\n");
        let mut npy = b"\x93NUMPY\x01\x00".to_vec();
        npy.resize(128, b' ');
        for (bytes, detected) in [
            (pcd.into_bytes(), "PCD"),
            (ply.into_bytes(), "PLY"),
            (npy, "a NumPy .npy array"),
        ] {
            assert_eq!(bytes.len() % 16, 0, "a whole number of KITTI records");
            for format in [Format::KittiBin, Format::BoreasBin] {
                let err = decode(&bytes, format, Limits::default()).unwrap_err();
                assert!(
                    matches!(err, PointsError::Mislabelled { detected: d, .. } if d == detected),
                    "{err}"
                );
                assert!(err.to_string().contains(detected), "{err}");
            }
        }
        // A file of one signed format declared as another is named too.
        let ply = format!("{:<64}", "ply\nformat binary_little_endian 1.0\n").into_bytes();
        for format in [Format::Pcd, Format::Npy, Format::PointCloud2] {
            let err = decode(&ply, format, Limits::default()).unwrap_err();
            assert!(
                matches!(
                    err,
                    PointsError::Mislabelled {
                        detected: "PLY",
                        ..
                    }
                ),
                "{format:?}: {err}"
            );
        }
        // Real records pass, whatever their first value.
        let bytes = kitti_bytes(&[1.25e-3, 2.0, -1.7, 0.3]);
        assert_eq!(
            decode(&bytes, Format::KittiBin, Limits::default())
                .unwrap()
                .points
                .len(),
            1
        );
    }

    #[test]
    fn kitti_round_trip_keeps_every_value() {
        let cloud = PointCloud::new(vec![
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
        ]);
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
        assert!(!err.to_string().contains("Boreas"), "{err}");
        // Three Boreas points (72 bytes) are four and a half KITTI records.
        let boreas = decode_kitti(&[0u8; 72], Limits::default()).unwrap_err();
        assert!(boreas.to_string().contains("--format boreas"), "{boreas}");
    }

    #[test]
    fn non_finite_records_are_dropped_and_counted_and_a_scan_of_only_them_refused() {
        let bytes = kitti_bytes(&[1.0, 2.0, 3.0, 0.5, 1.0, f32::NAN, 3.0, 0.5]);
        let cloud = decode_kitti(&bytes, Limits::default()).unwrap();
        assert_eq!((cloud.points.len(), cloud.dropped), (1, 1));
        assert_eq!(cloud.points[0].x, 1.0);
        let bytes = kitti_bytes(&[1.0, 2.0, 3.0, f32::INFINITY, f32::NAN, 0.0, 0.0, 0.0]);
        let err = decode_kitti(&bytes, Limits::default()).unwrap_err();
        assert!(
            matches!(err, PointsError::AllNonFinite { count: 2 }),
            "{err}"
        );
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
        assert_eq!(Format::from_path(Path::new("mesh.ply")), Format::Ply);
        assert_eq!(
            Format::from_path(Path::new("a/000001.bin")),
            Format::KittiBin
        );
    }
}
