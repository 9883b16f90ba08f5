//! PCD (Point Cloud Data) decoding: ASCII and binary bodies.
//!
//! Fields `x`, `y`, `z` are required and the intensity is read when present (the first of
//! [`INTENSITY_FIELDS`](super::cloud::INTENSITY_FIELDS) there; 0 otherwise), in any order
//! and of any numeric type; other fields are skipped. The header must
//! agree with the body: `WIDTH x HEIGHT = POINTS` and a body of exactly that many records.

use super::cloud::{
    Limits, Point, PointCloud, PointsError, check_count, header_lines, intensity_field,
    without_non_finite,
};

#[derive(Clone, Copy, Debug)]
enum Kind {
    Float,
    Unsigned,
    Signed,
}

#[derive(Debug)]
struct Field {
    name: String,
    size: usize,
    kind: Kind,
    count: usize,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Body {
    Ascii,
    Binary,
    /// LZF-compressed, field-major: every point's first field, then every point's second.
    BinaryCompressed,
}

struct Header {
    fields: Vec<Field>,
    /// Line of the FIELDS keyword, for errors about the fields.
    fields_line: usize,
    points: usize,
    body: Body,
    /// Byte offset of the body in the file.
    body_start: usize,
}

fn header_error(line: usize, reason: impl Into<String>) -> PointsError {
    PointsError::PcdHeader {
        line,
        reason: reason.into(),
    }
}

fn parse_usize(line: usize, key: &str, token: &str) -> Result<usize, PointsError> {
    token.parse().map_err(|_| {
        header_error(
            line,
            format!("{key}: '{token}' is not a non-negative integer"),
        )
    })
}

fn parse_header(bytes: &[u8]) -> Result<Header, PointsError> {
    let mut names: Option<Vec<String>> = None;
    let mut sizes: Option<Vec<usize>> = None;
    let mut kinds: Option<Vec<Kind>> = None;
    let mut counts: Option<Vec<usize>> = None;
    let (mut width, mut height, mut points) = (None, None, None::<(usize, usize)>);
    let mut fields_line = 0;
    let mut line_no = 0;
    for (number, line, offset) in header_lines(bytes) {
        line_no = number;
        let line = line.ok_or_else(|| header_error(line_no, "not valid UTF-8 text"))?;
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut tokens = line.split_whitespace();
        let key = tokens.next().unwrap_or_default().to_ascii_uppercase();
        let values: Vec<&str> = tokens.collect();
        let numbers = |key: &str| -> Result<Vec<usize>, PointsError> {
            values
                .iter()
                .map(|t| parse_usize(line_no, key, t))
                .collect()
        };
        match key.as_str() {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" => {
                names = Some(values.iter().map(|s| s.to_string()).collect());
                fields_line = line_no;
            }
            "SIZE" => sizes = Some(numbers("SIZE")?),
            "COUNT" => counts = Some(numbers("COUNT")?),
            "TYPE" => {
                let parsed = values
                    .iter()
                    .map(|t| match *t {
                        "F" => Ok(Kind::Float),
                        "U" => Ok(Kind::Unsigned),
                        "I" => Ok(Kind::Signed),
                        other => Err(header_error(
                            line_no,
                            format!("TYPE '{other}' is not F, U or I"),
                        )),
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                kinds = Some(parsed);
            }
            "WIDTH" | "HEIGHT" | "POINTS" => {
                let [token] = values.as_slice() else {
                    return Err(header_error(line_no, format!("{key} takes one number")));
                };
                let n = parse_usize(line_no, &key, token)?;
                match key.as_str() {
                    "WIDTH" => width = Some(n),
                    "HEIGHT" => height = Some(n),
                    _ => points = Some((n, line_no)),
                }
            }
            "DATA" => {
                let body = match values.first().copied() {
                    Some("ascii") => Body::Ascii,
                    Some("binary") => Body::Binary,
                    Some("binary_compressed") => Body::BinaryCompressed,
                    other => {
                        return Err(header_error(
                            line_no,
                            format!(
                                "DATA '{}' is not ascii, binary or binary_compressed",
                                other.unwrap_or("")
                            ),
                        ));
                    }
                };
                let names =
                    names.ok_or_else(|| header_error(line_no, "FIELDS missing before DATA"))?;
                let sizes =
                    sizes.ok_or_else(|| header_error(line_no, "SIZE missing before DATA"))?;
                let kinds =
                    kinds.ok_or_else(|| header_error(line_no, "TYPE missing before DATA"))?;
                let counts = counts.unwrap_or_else(|| vec![1; names.len()]);
                if sizes.len() != names.len()
                    || kinds.len() != names.len()
                    || counts.len() != names.len()
                {
                    return Err(header_error(
                        line_no,
                        format!(
                            "{} FIELDS but {} SIZE, {} TYPE and {} COUNT entries",
                            names.len(),
                            sizes.len(),
                            kinds.len(),
                            counts.len()
                        ),
                    ));
                }
                let mut fields = Vec::with_capacity(names.len());
                for (((name, size), kind), count) in
                    names.into_iter().zip(sizes).zip(kinds).zip(counts)
                {
                    let valid = match kind {
                        Kind::Float => matches!(size, 4 | 8),
                        Kind::Unsigned | Kind::Signed => matches!(size, 1 | 2 | 4 | 8),
                    };
                    if !valid || count == 0 {
                        return Err(header_error(
                            line_no,
                            format!(
                                "field '{name}': SIZE {size} TYPE {kind:?} COUNT {count} is not a valid layout"
                            ),
                        ));
                    }
                    fields.push(Field {
                        name,
                        size,
                        kind,
                        count,
                    });
                }
                let width =
                    width.ok_or_else(|| header_error(line_no, "WIDTH missing before DATA"))?;
                let height = height.unwrap_or(1);
                let declared = width
                    .checked_mul(height)
                    .ok_or_else(|| header_error(line_no, "WIDTH x HEIGHT overflows"))?;
                let (points, points_line) = points.unwrap_or((declared, line_no));
                if points != declared {
                    return Err(header_error(
                        points_line,
                        format!(
                            "POINTS {points} differs from WIDTH x HEIGHT = {width} x {height} = {declared}"
                        ),
                    ));
                }
                return Ok(Header {
                    fields,
                    fields_line,
                    points,
                    body,
                    body_start: offset,
                });
            }
            other => return Err(header_error(line_no, format!("unknown keyword '{other}'"))),
        }
    }
    Err(header_error(line_no, "no DATA line: the header never ends"))
}

/// Where x, y, z and intensity sit in a record: (field index, byte offset, value offset).
struct Layout {
    record_size: usize,
    values_per_record: usize,
    /// For x, y, z, intensity: the field index, its byte offset and its value offset.
    slots: [Option<(usize, usize, usize)>; 4],
}

/// The widest point record read. LiDAR drivers' and PCL's point types are under 100 bytes;
/// without a bound, a `binary_compressed` body of a few points with a huge padding field
/// would inflate to gigabytes (its points are counted, not their bytes).
const MAX_RECORD_BYTES: usize = 256;

fn layout(fields: &[Field], line: usize) -> Result<Layout, PointsError> {
    let mut slots = [None; 4];
    let (mut bytes, mut values) = (0usize, 0usize);
    let intensity = intensity_field(fields.iter().map(|f| f.name.as_str()));
    for (i, field) in fields.iter().enumerate() {
        let slot = match field.name.as_str() {
            "x" => Some(0),
            "y" => Some(1),
            "z" => Some(2),
            _ => (Some(i) == intensity).then_some(3),
        };
        if let Some(s) = slot {
            slots[s] = Some((i, bytes, values));
        }
        bytes = field
            .size
            .checked_mul(field.count)
            .and_then(|n| n.checked_add(bytes))
            .ok_or_else(|| header_error(line, "record size overflows"))?;
        values = values
            .checked_add(field.count)
            .ok_or_else(|| header_error(line, "value count overflows"))?;
    }
    for (slot, name) in slots.iter().zip(["x", "y", "z"]) {
        if slot.is_none() {
            return Err(header_error(line, format!("FIELDS has no '{name}'")));
        }
    }
    if bytes > MAX_RECORD_BYTES {
        return Err(header_error(
            line,
            format!(
                "a point record of {bytes} bytes: a LiDAR point has at most {MAX_RECORD_BYTES}"
            ),
        ));
    }
    Ok(Layout {
        record_size: bytes,
        values_per_record: values,
        slots,
    })
}

fn read_binary(bytes: &[u8], field: &Field) -> f32 {
    let mut b = [0u8; 8];
    b[..field.size].copy_from_slice(&bytes[..field.size]);
    match (field.kind, field.size) {
        (Kind::Float, 4) => f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
        (Kind::Float, _) => f64::from_le_bytes(b) as f32,
        (Kind::Unsigned, _) => u64::from_le_bytes(b) as f32,
        (Kind::Signed, size) => {
            // Sign-extend from `size` bytes.
            let shift = 64 - 8 * size as u32;
            ((i64::from_le_bytes(b) << shift) >> shift) as f32
        }
    }
}

/// LZF's largest expansion: a 3-byte back reference stands for at most 264 bytes.
const LZF_MAX_RATIO: usize = 88;

/// Decompresses liblzf's format: a control byte below 32 starts a run of that many plus
/// one literal bytes; above, its top 3 bits (7: plus the next byte) plus 2 are the length
/// of a copy from earlier output, at the distance its low 5 bits and the next byte give.
fn lzf_decompress(input: &[u8], size: usize) -> Result<Vec<u8>, String> {
    let mut out = Vec::with_capacity(size);
    let mut i = 0;
    while i < input.len() {
        let ctrl = input[i] as usize;
        i += 1;
        if ctrl < 32 {
            let run = input
                .get(i..i + ctrl + 1)
                .ok_or("a literal run past the end of the data")?;
            out.extend_from_slice(run);
            i += ctrl + 1;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                len += *input.get(i).ok_or("a back reference past the end")? as usize;
                i += 1;
            }
            let low = *input.get(i).ok_or("a back reference past the end")? as usize;
            i += 1;
            let distance = ((ctrl & 0x1f) << 8) + low + 1;
            let start = out
                .len()
                .checked_sub(distance)
                .ok_or("a back reference before the start")?;
            for k in 0..len + 2 {
                out.push(out[start + k]);
            }
        }
        if out.len() > size {
            return Err(format!("more than the {size} bytes declared"));
        }
    }
    if out.len() != size {
        return Err(format!("{} bytes where {size} are declared", out.len()));
    }
    Ok(out)
}

/// The point records of a `binary_compressed` body (its compressed and uncompressed
/// sizes, then the LZF data of the field-major values), rearranged point by point.
fn records_of_compressed(
    body: &[u8],
    fields: &[Field],
    points: usize,
    layout: &Layout,
) -> Result<Vec<u8>, PointsError> {
    let bad = |reason: String| PointsError::PcdData {
        reason: format!("binary_compressed: {reason}"),
    };
    let word = |at: usize| {
        body.get(at..at + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
            .ok_or_else(|| bad("the body is shorter than its two sizes".into()))
    };
    let (compressed, size) = (word(0)?, word(4)?);
    let data = body.get(8..8 + compressed).ok_or_else(|| {
        bad(format!(
            "{compressed} compressed bytes declared, {} there",
            body.len().saturating_sub(8)
        ))
    })?;
    let expected = points.checked_mul(layout.record_size);
    if expected != Some(size) {
        return Err(bad(format!(
            "{size} bytes uncompressed, where {points} points of {} bytes are {}",
            layout.record_size,
            expected.map_or("too many".into(), |n| n.to_string())
        )));
    }
    if size > compressed.saturating_mul(LZF_MAX_RATIO).saturating_add(8) {
        return Err(bad(format!(
            "{size} bytes cannot come out of {compressed} compressed ones"
        )));
    }
    let columns = lzf_decompress(data, size).map_err(bad)?;
    // Field-major to point-major: field f's values for every point lie together.
    let mut records = vec![0u8; size];
    let mut column_start = 0;
    let mut record_offset = 0;
    for field in fields {
        let width = field.size * field.count;
        for point in 0..points {
            let from = column_start + point * width;
            let to = point * layout.record_size + record_offset;
            records[to..to + width].copy_from_slice(&columns[from..from + width]);
        }
        column_start += points * width;
        record_offset += width;
    }
    Ok(records)
}

/// Decodes a PCD file's bytes.
pub fn decode_pcd(bytes: &[u8], limits: Limits) -> Result<PointCloud, PointsError> {
    let header = parse_header(bytes)?;
    let layout = layout(&header.fields, header.fields_line)?;
    check_count(header.points, limits)?;
    let body = &bytes[header.body_start..];
    let mut points = Vec::with_capacity(header.points);
    let uncompressed;
    let body = match header.body {
        Body::BinaryCompressed => {
            uncompressed = records_of_compressed(body, &header.fields, header.points, &layout)?;
            &uncompressed[..]
        }
        _ => body,
    };
    match header.body {
        Body::Binary | Body::BinaryCompressed => {
            let expected = header
                .points
                .checked_mul(layout.record_size)
                .ok_or_else(|| PointsError::PcdData {
                    reason: "POINTS x record size overflows".into(),
                })?;
            if body.len() != expected {
                return Err(PointsError::PcdData {
                    reason: format!(
                        "header declares {} points of {} bytes = {expected} bytes, the body has {}",
                        header.points,
                        layout.record_size,
                        body.len()
                    ),
                });
            }
            for record in body.chunks_exact(layout.record_size) {
                let mut v = [0f32; 4];
                for (out, slot) in v.iter_mut().zip(layout.slots) {
                    if let Some((f, byte_offset, _)) = slot {
                        *out = read_binary(&record[byte_offset..], &header.fields[f]);
                    }
                }
                let p = Point {
                    x: v[0],
                    y: v[1],
                    z: v[2],
                    intensity: v[3],
                };
                points.push(p);
            }
        }
        Body::Ascii => {
            let text = std::str::from_utf8(body).map_err(|e| PointsError::PcdData {
                reason: format!(
                    "ASCII body is not valid UTF-8 at byte {}",
                    header.body_start + e.valid_up_to()
                ),
            })?;
            for (index, line) in text.lines().filter(|l| !l.trim().is_empty()).enumerate() {
                if index >= header.points {
                    return Err(PointsError::PcdData {
                        reason: format!(
                            "header declares {} points, the body has more lines",
                            header.points
                        ),
                    });
                }
                let tokens: Vec<&str> = line.split_whitespace().collect();
                if tokens.len() != layout.values_per_record {
                    return Err(PointsError::PcdData {
                        reason: format!(
                            "point {index}: {} values where the header declares {}",
                            tokens.len(),
                            layout.values_per_record
                        ),
                    });
                }
                let mut v = [0f32; 4];
                for ((out, slot), name) in
                    v.iter_mut()
                        .zip(layout.slots)
                        .zip(["x", "y", "z", "intensity"])
                {
                    if let Some((_, _, value_offset)) = slot {
                        let token = tokens[value_offset];
                        *out = token.parse().map_err(|_| PointsError::PcdData {
                            reason: format!("point {index}: {name} '{token}' is not a number"),
                        })?;
                    }
                }
                let p = Point {
                    x: v[0],
                    y: v[1],
                    z: v[2],
                    intensity: v[3],
                };
                points.push(p);
            }
            if points.len() != header.points {
                return Err(PointsError::PcdData {
                    reason: format!(
                        "header declares {} points, the body has {}",
                        header.points,
                        points.len()
                    ),
                });
            }
        }
    }
    without_non_finite(points)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(fields: &str, size: &str, kind: &str, points: usize, data: &str) -> String {
        format!(
            "# .PCD v0.7\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {kind}\nCOUNT {}\nWIDTH {points}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {points}\nDATA {data}\n",
            vec!["1"; fields.split_whitespace().count()].join(" ")
        )
    }

    #[test]
    fn ascii_fields_in_any_order_with_extra_fields() {
        let text = header("intensity ring x y z", "4 2 4 4 4", "F U F F F", 2, "ascii")
            + "0.5 7 1 2 3\n0.25 8 -1 -2 -3\n";
        let cloud = decode_pcd(text.as_bytes(), Limits::default()).unwrap();
        assert_eq!(
            cloud.points,
            vec![
                Point {
                    x: 1.0,
                    y: 2.0,
                    z: 3.0,
                    intensity: 0.5
                },
                Point {
                    x: -1.0,
                    y: -2.0,
                    z: -3.0,
                    intensity: 0.25
                }
            ]
        );
    }

    #[test]
    fn an_ouster_cloud_reads_intensity_over_reflectivity_and_reflectivity_alone() {
        let both = header(
            "x y z reflectivity intensity",
            "4 4 4 4 4",
            "F F F F F",
            1,
            "ascii",
        ) + "1 2 3 40 700\n";
        let cloud = decode_pcd(both.as_bytes(), Limits::default()).unwrap();
        assert_eq!(cloud.points[0].intensity, 700.0);
        let alone = header("x y z reflectivity", "4 4 4 4", "F F F F", 1, "ascii") + "1 2 3 40\n";
        let cloud = decode_pcd(alone.as_bytes(), Limits::default()).unwrap();
        assert_eq!(cloud.points[0].intensity, 40.0);
    }

    #[test]
    fn binary_with_mixed_types() {
        let mut bytes =
            header("x y z t intensity", "4 4 4 8 1", "F F F F U", 1, "binary").into_bytes();
        for v in [1.5f32, -2.5, 0.25] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        bytes.extend_from_slice(&9.0f64.to_le_bytes());
        bytes.push(200);
        let cloud = decode_pcd(&bytes, Limits::default()).unwrap();
        assert_eq!(
            cloud.points,
            vec![Point {
                x: 1.5,
                y: -2.5,
                z: 0.25,
                intensity: 200.0
            }]
        );
    }

    #[test]
    fn signed_integer_fields_are_sign_extended() {
        let mut bytes = header("x y z", "2 1 4", "I I I", 1, "binary").into_bytes();
        bytes.extend_from_slice(&(-3i16).to_le_bytes());
        bytes.push((-1i8) as u8);
        bytes.extend_from_slice(&7i32.to_le_bytes());
        let cloud = decode_pcd(&bytes, Limits::default()).unwrap();
        assert_eq!(
            cloud.points,
            vec![Point {
                x: -3.0,
                y: -1.0,
                z: 7.0,
                intensity: 0.0
            }]
        );
    }

    #[test]
    fn binary_body_shorter_than_declared_is_refused() {
        let mut bytes = header("x y z", "4 4 4", "F F F", 2, "binary").into_bytes();
        bytes.extend_from_slice(&[0u8; 12]);
        let err = decode_pcd(&bytes, Limits::default()).unwrap_err();
        assert!(
            err.to_string().contains("24 bytes, the body has 12"),
            "{err}"
        );
    }

    #[test]
    fn points_disagreeing_with_width_and_height_is_refused() {
        let text = header("x y z", "4 4 4", "F F F", 2, "ascii").replace("POINTS 2", "POINTS 3")
            + "1 2 3\n4 5 6\n";
        let err = decode_pcd(text.as_bytes(), Limits::default()).unwrap_err();
        assert!(
            matches!(err, PointsError::PcdHeader { line: 10, .. }),
            "{err}"
        );
    }

    #[test]
    fn ascii_line_count_must_match_points() {
        let text = header("x y z", "4 4 4", "F F F", 3, "ascii") + "1 2 3\n4 5 6\n";
        let err = decode_pcd(text.as_bytes(), Limits::default()).unwrap_err();
        assert!(
            err.to_string()
                .contains("declares 3 points, the body has 2"),
            "{err}"
        );
    }

    #[test]
    fn missing_coordinate_field_is_refused() {
        let text = header("x y intensity", "4 4 4", "F F F", 1, "ascii") + "1 2 3\n";
        let err = decode_pcd(text.as_bytes(), Limits::default()).unwrap_err();
        assert!(err.to_string().contains("no 'z'"), "{err}");
    }

    /// A `binary_compressed` file of `points`' x y z as f32: LZF of the field-major values,
    /// as literal runs of at most 32 bytes (valid LZF, if not small).
    fn compressed(points: &[[f32; 3]]) -> Vec<u8> {
        let mut columns = Vec::new();
        for axis in 0..3 {
            for p in points {
                columns.extend_from_slice(&p[axis].to_le_bytes());
            }
        }
        let mut lzf = Vec::new();
        for run in columns.chunks(32) {
            lzf.push(run.len() as u8 - 1);
            lzf.extend_from_slice(run);
        }
        let mut bytes =
            header("x y z", "4 4 4", "F F F", points.len(), "binary_compressed").into_bytes();
        bytes.extend_from_slice(&(lzf.len() as u32).to_le_bytes());
        bytes.extend_from_slice(&(columns.len() as u32).to_le_bytes());
        bytes.extend_from_slice(&lzf);
        bytes
    }

    #[test]
    fn a_compressed_body_is_decompressed_and_read_point_by_point() {
        let points = [[1.0, 2.0, 3.0], [-4.0, 5.5, -6.0], [7.0, 8.0, 9.25]];
        let cloud = decode_pcd(&compressed(&points), Limits::default()).unwrap();
        let got: Vec<[f32; 3]> = cloud.points.iter().map(|p| [p.x, p.y, p.z]).collect();
        assert_eq!(got, points);
    }

    #[test]
    fn lzf_back_references_repeat_earlier_output_even_overlapping() {
        // "abc", then a copy of 5 from distance 3: "abcabcab"; then a long copy (len 7 + 3
        // = 10, + 2) of distance 1: twelve more "b".
        let input = [2, b'a', b'b', b'c', (3 << 5), 2, (7 << 5), 3, 0];
        let out = lzf_decompress(&input, 8 + 12).unwrap();
        assert_eq!(out, b"abcabcabbbbbbbbbbbbb");
        assert!(
            lzf_decompress(&[(1 << 5), 9], 3).is_err(),
            "a reference before the start"
        );
        assert!(lzf_decompress(&[5, b'a'], 6).is_err(), "a run past the end");
    }

    #[test]
    fn a_compressed_body_that_lies_about_its_sizes_is_refused() {
        let mut bytes = compressed(&[[1.0, 2.0, 3.0]]);
        let at = bytes.len() - 1 - 12 - 8 + 4; // the uncompressed size
        bytes[at..at + 4].copy_from_slice(&4000u32.to_le_bytes());
        let err = decode_pcd(&bytes, Limits::default()).unwrap_err();
        assert!(err.to_string().contains("binary_compressed"), "{err}");
    }

    #[test]
    fn ascii_nan_points_are_dropped_and_counted() {
        let text = header("x y z", "4 4 4", "F F F", 2, "ascii") + "nan 2 3\n1 2 3\n";
        let cloud = decode_pcd(text.as_bytes(), Limits::default()).unwrap();
        assert_eq!((cloud.points.len(), cloud.dropped), (1, 1));
    }

    #[test]
    fn declared_count_above_limit_is_refused_before_reading() {
        let text = header("x y z", "4 4 4", "F F F", 10, "binary");
        let err = decode_pcd(text.as_bytes(), Limits { max_points: 5 }).unwrap_err();
        assert!(matches!(
            err,
            PointsError::TooManyPoints {
                count: 10,
                limit: 5
            }
        ));
    }

    #[test]
    fn a_record_wider_than_a_lidar_point_is_refused_before_decompressing() {
        // A few points with a huge padding field: the point count passes, the bytes would not.
        let text = header("x y z pad", "4 4 4 8", "F F F U", 1000, "binary_compressed")
            .replace("COUNT 1 1 1 1", "COUNT 1 1 1 368000");
        let err = decode_pcd(text.as_bytes(), Limits::default()).unwrap_err();
        assert!(
            err.to_string().contains("a point record of 2944012 bytes"),
            "{err}"
        );
    }
}
