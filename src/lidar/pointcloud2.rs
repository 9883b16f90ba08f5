//! ROS 2 `sensor_msgs/msg/PointCloud2` as a bag stores it and DDS carries it: the message
//! serialized in CDR (a 4-byte encapsulation header, `00 01 00 00` for little-endian, then
//! each field aligned to its size from the header's end), its points in the layout its own
//! field list gives: any offsets, PointField datatypes and byte order, row padding. The
//! coordinates are the fields `x`, `y`, `z`; the intensity is the first of
//! [`INTENSITY_FIELDS`](super::cloud::INTENSITY_FIELDS) the cloud has (0 when none is
//! there). NaN points (an organized cloud's missing returns) are dropped and counted.

use super::cloud::{
    Limits, Point, PointCloud, PointsError, Scalar, check_count, intensity_field,
    without_non_finite,
};

/// CDR's encapsulation headers: big- and little-endian plain CDR.
const CDR_BE: [u8; 2] = [0, 0];
const CDR_LE: [u8; 2] = [0, 1];

fn error(reason: impl Into<String>) -> PointsError {
    PointsError::PointCloud2 {
        reason: reason.into(),
    }
}

/// A reader of CDR primitives, aligned from the start of the payload.
struct Cdr<'a> {
    payload: &'a [u8],
    at: usize,
    big_endian: bool,
}

impl<'a> Cdr<'a> {
    fn take(&mut self, size: usize, align: usize, what: &str) -> Result<&'a [u8], PointsError> {
        let start = self.at.next_multiple_of(align);
        let end = start
            .checked_add(size)
            .filter(|&end| end <= self.payload.len())
            .ok_or_else(|| {
                error(format!(
                    "the message ends at byte {} of its payload, before its {what}",
                    self.payload.len()
                ))
            })?;
        self.at = end;
        Ok(&self.payload[start..end])
    }

    fn u8(&mut self, what: &str) -> Result<u8, PointsError> {
        Ok(self.take(1, 1, what)?[0])
    }

    fn u32(&mut self, what: &str) -> Result<u32, PointsError> {
        let bytes: [u8; 4] = self.take(4, 4, what)?.try_into().expect("4 bytes taken");
        Ok(match self.big_endian {
            true => u32::from_be_bytes(bytes),
            false => u32::from_le_bytes(bytes),
        })
    }

    /// A sequence of bytes: its length, then the bytes.
    fn bytes(&mut self, what: &str) -> Result<&'a [u8], PointsError> {
        let len = self.u32(what)? as usize;
        self.take(len, 1, what)
    }

    /// A string: its length with the closing NUL, then its bytes and the NUL.
    fn string(&mut self, what: &str) -> Result<String, PointsError> {
        let bytes = self.bytes(what)?;
        let text = bytes.strip_suffix(&[0]).unwrap_or(bytes);
        Ok(String::from_utf8_lossy(text).into_owned())
    }
}

/// One entry of the message's field list, as far as reading points needs it.
struct Field {
    name: String,
    offset: usize,
    scalar: Option<Scalar>,
    datatype: u8,
}

/// Decodes a CDR-serialized `sensor_msgs/msg/PointCloud2`.
pub fn decode_pointcloud2(bytes: &[u8], limits: Limits) -> Result<PointCloud, PointsError> {
    let (header, payload) = bytes
        .split_at_checked(4)
        .ok_or_else(|| error(format!("{} bytes: not a CDR message", bytes.len())))?;
    let big_endian = match [header[0], header[1]] {
        CDR_BE => true,
        CDR_LE => false,
        other => {
            return Err(error(format!(
                "the message begins {:02x} {:02x}, not a CDR encapsulation header (a \
                 PointCloud2 from a ROS 2 bag or topic begins 00 01 00 00)",
                other[0], other[1]
            )));
        }
    };
    let mut cdr = Cdr {
        payload,
        at: 0,
        big_endian,
    };
    cdr.u32("header.stamp.sec")?;
    cdr.u32("header.stamp.nanosec")?;
    cdr.string("header.frame_id")?;
    let height = cdr.u32("height")? as usize;
    let width = cdr.u32("width")? as usize;
    let field_count = cdr.u32("fields")?;
    let mut fields = Vec::new();
    for n in 0..field_count {
        let what = format!("fields[{n}]");
        let name = cdr.string(&what)?;
        let offset = cdr.u32(&what)? as usize;
        let datatype = cdr.u8(&what)?;
        cdr.u32(&what)?; // count: one value per point for the fields read here
        fields.push(Field {
            name,
            offset,
            scalar: Scalar::of_point_field(datatype),
            datatype,
        });
    }
    let points_big_endian = cdr.u8("is_bigendian")? != 0;
    let point_step = cdr.u32("point_step")? as usize;
    let row_step = cdr.u32("row_step")? as usize;
    let data = cdr.bytes("data")?;

    let count = height
        .checked_mul(width)
        .ok_or_else(|| error(format!("height {height} x width {width} overflows")))?;
    check_count(count, limits)?;
    let names: Vec<&str> = fields.iter().map(|f| f.name.as_str()).collect();
    let find = |name: &str| -> Result<Option<(usize, Scalar)>, PointsError> {
        let Some(field) = fields.iter().find(|f| f.name == name) else {
            return Ok(None);
        };
        let scalar = field.scalar.ok_or_else(|| {
            error(format!(
                "field '{name}' has datatype {}, not one of PointField's 1 (INT8) to 8 (FLOAT64)",
                field.datatype
            ))
        })?;
        if field.offset + scalar.size() > point_step {
            return Err(error(format!(
                "field '{name}' at offset {} does not fit in point_step {point_step}",
                field.offset
            )));
        }
        Ok(Some((field.offset, scalar)))
    };
    let coordinate = |axis: &str| {
        find(axis)?.ok_or_else(|| {
            error(format!(
                "no field '{axis}' (fields: {})",
                if names.is_empty() {
                    "none".to_owned()
                } else {
                    names.join(", ")
                }
            ))
        })
    };
    let xyz = [coordinate("x")?, coordinate("y")?, coordinate("z")?];
    let intensity = match intensity_field(fields.iter().map(|f| f.name.as_str())) {
        Some(i) => find(&fields[i].name)?,
        None => None,
    };
    if width > 0 && row_step < width * point_step {
        return Err(error(format!(
            "row_step {row_step} is shorter than width {width} x point_step {point_step}"
        )));
    }
    // The last row needs only its points, not its padding.
    let needed = (height - 1) * row_step + width * point_step;
    if data.len() < needed {
        return Err(error(format!(
            "data holds {} bytes where height {height}, width {width}, point_step {point_step} \
             and row_step {row_step} need {needed}",
            data.len()
        )));
    }
    let read = |record: &[u8], (offset, scalar): (usize, Scalar)| {
        scalar.read(&record[offset..], points_big_endian) as f32
    };
    let points = (0..height)
        .flat_map(|row| (0..width).map(move |column| row * row_step + column * point_step))
        .map(|start| {
            let record = &data[start..start + point_step];
            Point {
                x: read(record, xyz[0]),
                y: read(record, xyz[1]),
                z: read(record, xyz[2]),
                intensity: intensity.map_or(0.0, |field| read(record, field)),
            }
        })
        .collect();
    without_non_finite(points)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A CDR writer for the test messages, little- or big-endian.
    struct Writer {
        out: Vec<u8>,
        big: bool,
    }

    impl Writer {
        fn new(big: bool) -> Self {
            let header = if big { CDR_BE } else { CDR_LE };
            Self {
                out: vec![header[0], header[1], 0, 0],
                big,
            }
        }
        fn align(&mut self, n: usize) {
            while !(self.out.len() - 4).is_multiple_of(n) {
                self.out.push(0);
            }
        }
        fn u8(&mut self, v: u8) {
            self.out.push(v);
        }
        fn u32(&mut self, v: u32) {
            self.align(4);
            let bytes = if self.big {
                v.to_be_bytes()
            } else {
                v.to_le_bytes()
            };
            self.out.extend_from_slice(&bytes);
        }
        fn bytes(&mut self, b: &[u8]) {
            self.u32(b.len() as u32);
            self.out.extend_from_slice(b);
        }
        fn string(&mut self, s: &str) {
            self.bytes(&[s.as_bytes(), &[0]].concat());
        }
    }

    /// A message of `rows` x `columns` points of x, y, z as f32 at offsets 0, 4, 8 and a
    /// u16 `ring` at 12 and an f32 `intensity` at 16 (point_step 20), each row padded by 4
    /// bytes; the CDR in `cdr_big` order, the points in `points_big` order.
    fn message(points: &[[f32; 4]], columns: usize, cdr_big: bool, points_big: bool) -> Vec<u8> {
        let rows = points.len() / columns;
        let (point_step, row_step) = (20, 20 * columns + 4);
        let f = |v: f32| {
            if points_big {
                v.to_be_bytes()
            } else {
                v.to_le_bytes()
            }
        };
        let mut data = Vec::new();
        for row in points.chunks(columns) {
            for p in row {
                data.extend_from_slice(&f(p[0]));
                data.extend_from_slice(&f(p[1]));
                data.extend_from_slice(&f(p[2]));
                data.extend_from_slice(&[0, 7]);
                data.extend_from_slice(&[0, 0]);
                data.extend_from_slice(&f(p[3]));
            }
            data.extend_from_slice(&[0xAA; 4]);
        }
        let mut w = Writer::new(cdr_big);
        w.u32(1_700_000_000);
        w.u32(5);
        w.string("os_sensor");
        w.u32(rows as u32);
        w.u32(columns as u32);
        let fields = [
            ("x", 0, 7),
            ("y", 4, 7),
            ("z", 8, 7),
            ("ring", 12, 4),
            ("intensity", 16, 7),
        ];
        w.u32(fields.len() as u32);
        for (name, offset, datatype) in fields {
            w.string(name);
            w.u32(offset);
            w.u8(datatype);
            w.u32(1);
        }
        w.u8(u8::from(points_big));
        w.u32(point_step as u32);
        w.u32(row_step as u32);
        w.bytes(&data);
        w.u8(1);
        w.out
    }

    const POINTS: [[f32; 4]; 6] = [
        [1.0, 2.0, 3.0, 10.0],
        [4.0, 5.0, 6.0, 20.0],
        [7.0, 8.0, 9.0, 30.0],
        [f32::NAN, f32::NAN, f32::NAN, 0.0],
        [-1.5, 0.25, 2.0, 255.0],
        [100.0, -3.0, 0.5, 0.0],
    ];

    #[test]
    fn an_organized_cloud_in_either_byte_order_is_read_through_its_padding_nans_dropped() {
        for (cdr_big, points_big) in [(false, false), (true, true), (false, true)] {
            let cloud =
                decode_pointcloud2(&message(&POINTS, 3, cdr_big, points_big), Limits::default())
                    .unwrap();
            assert_eq!(cloud.dropped, 1);
            let expected: Vec<Point> = POINTS
                .iter()
                .filter(|p| p[0].is_finite())
                .map(|p| Point {
                    x: p[0],
                    y: p[1],
                    z: p[2],
                    intensity: p[3],
                })
                .collect();
            assert_eq!(cloud.points, expected, "{cdr_big} {points_big}");
        }
    }

    #[test]
    fn a_message_cut_short_or_not_cdr_is_refused_saying_what_is_missing() {
        let whole = message(&POINTS, 3, false, false);
        let err = decode_pointcloud2(&whole[..whole.len() - 30], Limits::default()).unwrap_err();
        assert!(err.to_string().contains("before its data"), "{err}");
        let err = decode_pointcloud2(&whole[..40], Limits::default()).unwrap_err();
        assert!(err.to_string().contains("fields["), "{err}");
        let err = decode_pointcloud2(b"ply\nformat", Limits::default()).unwrap_err();
        assert!(
            err.to_string().contains("not a CDR encapsulation header"),
            "{err}"
        );
    }

    #[test]
    fn a_cloud_without_z_is_refused_naming_its_fields_and_a_huge_one_before_reading() {
        let mut w = Writer::new(false);
        w.u32(0);
        w.u32(0);
        w.string("");
        w.u32(1);
        w.u32(1);
        w.u32(2);
        for (name, offset) in [("x", 0), ("y", 4)] {
            w.string(name);
            w.u32(offset);
            w.u8(7);
            w.u32(1);
        }
        w.u8(0);
        w.u32(8);
        w.u32(8);
        w.bytes(&[0; 8]);
        w.u8(1);
        let err = decode_pointcloud2(&w.out, Limits::default()).unwrap_err();
        assert!(
            err.to_string().contains("no field 'z' (fields: x, y)"),
            "{err}"
        );

        let err = decode_pointcloud2(&message(&POINTS, 3, false, false), Limits { max_points: 5 })
            .unwrap_err();
        assert!(
            matches!(err, PointsError::TooManyPoints { count: 6, .. }),
            "{err}"
        );
    }
}
