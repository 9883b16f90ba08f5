//! A decoded scan, and what every decoder checks before it returns one: the types the
//! format modules ([`points`](super::points), [`pcd`](super::pcd)) share, below both so
//! that neither imports the other.

use std::path::PathBuf;

use thiserror::Error;

use crate::fsutil::IoError;

/// One LiDAR return in the sensor frame (x forward, y left, z up, metres).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Point {
    /// Forward, metres.
    pub x: f32,
    /// Left, metres.
    pub y: f32,
    /// Up, metres.
    pub z: f32,
    /// Reflectance or intensity as the format stores it (KITTI: 0 to 1).
    pub intensity: f32,
}

impl Point {
    /// Distance from the sensor origin, metres.
    pub fn range(&self) -> f32 {
        (self.x * self.x + self.y * self.y + self.z * self.z).sqrt()
    }
}

/// The names drivers and tools give a point's intensity, in the order they are preferred
/// where a cloud has several (an Ouster driver's has `intensity` and `reflectivity`).
pub const INTENSITY_FIELDS: [&str; 5] = [
    "intensity",
    "reflectivity",
    "reflectance",
    "scalar_intensity",
    "i",
];

/// The position in `names` (a format's field names, in order) of the intensity: the name
/// that comes first in [`INTENSITY_FIELDS`], in any case; `None` when there is none.
pub fn intensity_field<'a>(names: impl IntoIterator<Item = &'a str>) -> Option<usize> {
    names
        .into_iter()
        .enumerate()
        .filter_map(|(i, name)| {
            let rank = INTENSITY_FIELDS
                .iter()
                .position(|f| f.eq_ignore_ascii_case(name))?;
            Some((rank, i))
        })
        .min()
        .map(|(_, i)| i)
}

/// A decoded, validated scan.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointCloud {
    /// The returns, in the order the file stores them.
    pub points: Vec<Point>,
    /// Records the decoder left out for a NaN or infinite value: organized clouds (PCL's
    /// `is_dense = false`, the usual output of Ouster and Velodyne drivers) mark missing
    /// returns so.
    pub dropped: usize,
}

impl PointCloud {
    /// A cloud of these points, none dropped.
    pub fn new(points: Vec<Point>) -> Self {
        Self { points, dropped: 0 }
    }
}

/// Bounds a decoder enforces before it allocates.
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    /// Largest accepted number of points (a guard against hostile or corrupt input).
    pub max_points: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_points: 2_000_000,
        }
    }
}

/// Why a scan was refused.
#[derive(Debug, Error)]
pub enum PointsError {
    /// The byte count is not a whole number of records.
    #[error(
        "{len} bytes is not a whole number of {record_size}-byte records ({rest} bytes left \
         over){}",
        boreas_hint(*len, *record_size)
    )]
    PartialRecord {
        /// Bytes given.
        len: usize,
        /// Bytes per point record.
        record_size: usize,
        /// Bytes past the last whole record.
        rest: usize,
    },
    /// Every record has a NaN or infinite value: no return at all.
    #[error("every one of its {count} points has a NaN or infinite value: no return to use")]
    AllNonFinite {
        /// Records in the scan.
        count: usize,
    },
    /// The scan holds no point.
    #[error("the scan holds no point")]
    Empty,
    /// The scan holds more points than the limit allows.
    #[error("{count} points exceed the limit of {limit}")]
    TooManyPoints {
        /// Points in the scan.
        count: usize,
        /// The configured limit.
        limit: usize,
    },
    /// A PCD header line is malformed or missing.
    #[error("PCD header, line {line}: {reason}")]
    PcdHeader {
        /// 1-based line number in the file.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// PCD data disagree with the sizes the header declares.
    #[error("PCD data: {reason}")]
    PcdData {
        /// What is wrong, with the declared and the actual sizes.
        reason: String,
    },
    /// A PLY header line is malformed, or it declares no usable vertices.
    #[error("PLY header, line {line}: {reason}")]
    PlyHeader {
        /// 1-based line number in the file.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A PLY body disagrees with its header.
    #[error("PLY data: {reason}")]
    PlyData {
        /// What is wrong.
        reason: String,
    },
    /// A ROS 2 PointCloud2 message that cannot be read.
    #[error("PointCloud2: {reason}")]
    PointCloud2 {
        /// What is wrong, and where.
        reason: String,
    },
    /// A NumPy `.npy` scan that is not an N x 4 float array.
    #[error(".npy: {reason}")]
    Npy {
        /// What is wrong.
        reason: String,
    },
    /// The bytes begin as another format does: a PCD or PLY header, a NumPy array, a
    /// compressed stream, read as raw float records they would be garbage points.
    #[error(
        "the scan was given as {declared}, but its first bytes are those of {detected}: \
         send it with that format's content type, or convert it"
    )]
    Mislabelled {
        /// The format the scan was sent or named as.
        declared: &'static str,
        /// The format its first bytes show.
        detected: &'static str,
    },
    /// The file could not be read or written.
    #[error(transparent)]
    Io(#[from] IoError),
    /// A decoding error with the file it came from.
    #[error("{path}: {cause}")]
    InFile {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        cause: Box<PointsError>,
    },
}

/// A binary scalar of a point field, as PLY and PointCloud2 declare them: its size in
/// bytes and how to read it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    /// The type of a PLY property type name.
    pub fn of_ply_name(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    /// The type of a `sensor_msgs/PointField` datatype constant (INT8 = 1 to FLOAT64 = 8).
    pub fn of_point_field(datatype: u8) -> Option<Scalar> {
        use Scalar::*;
        [I8, U8, I16, U16, I32, U32, F32, F64]
            .get(usize::from(datatype).checked_sub(1)?)
            .copied()
    }

    pub fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    /// The value at the start of `b` (at least `size` bytes).
    pub fn read(self, b: &[u8], big_endian: bool) -> f64 {
        macro_rules! num {
            ($t:ty, $n:expr) => {{
                let bytes: [u8; $n] = b[..$n].try_into().expect("sized by the caller");
                if big_endian {
                    <$t>::from_be_bytes(bytes) as f64
                } else {
                    <$t>::from_le_bytes(bytes) as f64
                }
            }};
        }
        match self {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => num!(i16, 2),
            Scalar::U16 => num!(u16, 2),
            Scalar::I32 => num!(i32, 4),
            Scalar::U32 => num!(u32, 4),
            Scalar::F32 => num!(f32, 4),
            Scalar::F64 => num!(f64, 8),
        }
    }
}

/// The lines of a text header at the start of `bytes`, as PCD and PLY begin: each line's
/// 1-based number, its text without the newline, trimmed (`None` where it is not UTF-8),
/// and the offset just past it (where a body that follows it starts).
pub(crate) fn header_lines(bytes: &[u8]) -> impl Iterator<Item = (usize, Option<&str>, usize)> {
    let (mut offset, mut number) = (0, 0);
    std::iter::from_fn(move || {
        if offset >= bytes.len() {
            return None;
        }
        number += 1;
        let end = bytes[offset..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |i| offset + i);
        let line = std::str::from_utf8(&bytes[offset..end]).ok().map(str::trim);
        offset = (end + 1).min(bytes.len());
        Some((number, line, offset))
    })
}

/// What a KITTI `.bin` of `len` bytes that is a whole number of Boreas records may be: the
/// two formats share the extension, and only the size can tell them apart.
fn boreas_hint(len: usize, record_size: usize) -> &'static str {
    match record_size == 16 && len.is_multiple_of(24) {
        true => {
            ": it is a whole number of 24-byte Boreas records; a Boreas scan is read as one \
                 (itdnet query --format boreas, Content-Type application/x-boreas)"
        }
        false => "",
    }
}

/// Checks the count against the limits before anything is allocated.
pub(crate) fn check_count(count: usize, limits: Limits) -> Result<(), PointsError> {
    if count == 0 {
        return Err(PointsError::Empty);
    }
    if count > limits.max_points {
        return Err(PointsError::TooManyPoints {
            count,
            limit: limits.max_points,
        });
    }
    Ok(())
}

/// The cloud of `points` without those that have a NaN or infinite value (counted in
/// [`PointCloud::dropped`]); refused when none is left.
pub(crate) fn without_non_finite(mut points: Vec<Point>) -> Result<PointCloud, PointsError> {
    let finite = |p: &Point| {
        p.x.is_finite() && p.y.is_finite() && p.z.is_finite() && p.intensity.is_finite()
    };
    // A sum is non-finite if any term is (or if it overflows): one cheap pass first.
    if points
        .iter()
        .all(|p| (p.x + p.y + p.z + p.intensity).is_finite())
    {
        return Ok(PointCloud::new(points));
    }
    let count = points.len();
    points.retain(finite);
    if points.is_empty() {
        return Err(PointsError::AllNonFinite { count });
    }
    Ok(PointCloud {
        dropped: count - points.len(),
        points,
    })
}
