//! PLY (the Stanford polygon format) decoding: ASCII, binary little- and big-endian.
//!
//! The `vertex` element is the cloud: properties `x`, `y`, `z` are required and the
//! intensity is read when present (the first of
//! [`INTENSITY_FIELDS`](super::cloud::INTENSITY_FIELDS) there, any case: CloudCompare
//! writes `scalar_intensity`; 0 otherwise), of any PLY scalar type.
//! Other properties are skipped, and so are the elements before and after the vertices
//! (faces of a mesh, say). The header must agree with the body: a body shorter than the
//! elements it declares is refused.

use super::cloud::{
    Limits, Point, PointCloud, PointsError, Scalar, check_count, header_lines, intensity_field,
    without_non_finite,
};

#[derive(Clone, Copy, Debug, PartialEq)]
enum Encoding {
    Ascii,
    Little,
    Big,
}

#[derive(Debug)]
enum Property {
    Scalar(String, Scalar),
    /// A list: the type of its length, the type of its items.
    List(String, Scalar, Scalar),
}

#[derive(Debug)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
    /// Header line that declared it, for errors about it.
    line: usize,
}

struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    body_start: usize,
}

fn header_error(line: usize, reason: impl Into<String>) -> PointsError {
    PointsError::PlyHeader {
        line,
        reason: reason.into(),
    }
}

fn data_error(reason: impl Into<String>) -> PointsError {
    PointsError::PlyData {
        reason: reason.into(),
    }
}

fn parse_header(bytes: &[u8]) -> Result<Header, PointsError> {
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut line_no = 0;
    for (number, line, offset) in header_lines(bytes) {
        line_no = number;
        let line = line.ok_or_else(|| header_error(line_no, "not valid UTF-8 text"))?;
        let tokens: Vec<&str> = line.split_whitespace().collect();
        match tokens.as_slice() {
            ["ply"] if line_no == 1 => {}
            _ if line_no == 1 => return Err(header_error(1, "the file does not begin with 'ply'")),
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["format", kind, version] => {
                if *version != "1.0" {
                    return Err(header_error(
                        line_no,
                        format!("format version {version}: only 1.0 exists"),
                    ));
                }
                encoding = Some(match *kind {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::Little,
                    "binary_big_endian" => Encoding::Big,
                    other => {
                        return Err(header_error(
                            line_no,
                            format!(
                                "format '{other}' is not ascii, binary_little_endian or binary_big_endian"
                            ),
                        ));
                    }
                });
            }
            ["element", name, count] => {
                let count = count.parse().map_err(|_| {
                    header_error(
                        line_no,
                        format!("element {name}: '{count}' is not a non-negative integer"),
                    )
                })?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    properties: Vec::new(),
                    line: line_no,
                });
            }
            ["property", rest @ ..] => {
                let element = elements
                    .last_mut()
                    .ok_or_else(|| header_error(line_no, "a property before any element"))?;
                let scalar = |name: &str| {
                    Scalar::of_ply_name(name).ok_or_else(|| {
                        header_error(line_no, format!("'{name}' is not a PLY scalar type"))
                    })
                };
                let property = match rest {
                    ["list", length, item, name] => {
                        Property::List(name.to_string(), scalar(length)?, scalar(item)?)
                    }
                    [kind, name] => Property::Scalar(name.to_string(), scalar(kind)?),
                    _ => {
                        return Err(header_error(
                            line_no,
                            "a property is 'property TYPE NAME' or 'property list TYPE TYPE NAME'",
                        ));
                    }
                };
                element.properties.push(property);
            }
            ["end_header"] => {
                let encoding = encoding
                    .ok_or_else(|| header_error(line_no, "no format line before end_header"))?;
                return Ok(Header {
                    encoding,
                    elements,
                    body_start: offset,
                });
            }
            _ => {
                return Err(header_error(
                    line_no,
                    format!(
                        "unknown line '{}'",
                        line.chars().take(60).collect::<String>()
                    ),
                ));
            }
        }
    }
    Err(header_error(
        line_no,
        "no end_header line: the header never ends",
    ))
}

/// The vertex properties' slots: for x, y, z, intensity, the index of the property.
fn slots(vertex: &Element) -> Result<[Option<usize>; 4], PointsError> {
    let mut slots = [None; 4];
    let mut names = Vec::with_capacity(vertex.properties.len());
    for (i, property) in vertex.properties.iter().enumerate() {
        let name = match property {
            Property::Scalar(name, _) => name.to_ascii_lowercase(),
            Property::List(name, ..) => {
                return Err(header_error(
                    vertex.line,
                    format!("vertex property '{name}' is a list: a point's values are scalars"),
                ));
            }
        };
        let slot = match name.as_str() {
            "x" => Some(0),
            "y" => Some(1),
            "z" => Some(2),
            _ => None,
        };
        if let Some(slot) = slot {
            slots[slot].get_or_insert(i);
        }
        names.push(name);
    }
    slots[3] = intensity_field(names.iter().map(String::as_str));
    for (slot, name) in slots.iter().zip(["x", "y", "z"]) {
        if slot.is_none() {
            return Err(header_error(
                vertex.line,
                format!("element vertex has no property '{name}'"),
            ));
        }
    }
    Ok(slots)
}

/// The point of one row of values (one per vertex property).
fn point(values: &[f64], slots: &[Option<usize>; 4]) -> Point {
    let value = |slot: Option<usize>| slot.map_or(0.0, |i| values[i] as f32);
    Point {
        x: value(slots[0]),
        y: value(slots[1]),
        z: value(slots[2]),
        intensity: value(slots[3]),
    }
}

/// Bytes of the binary rows of an element that precedes the vertices, from `at`.
fn skip_binary(
    body: &[u8],
    at: usize,
    element: &Element,
    encoding: Encoding,
) -> Result<usize, PointsError> {
    let short = || data_error(format!("the body ends inside element '{}'", element.name));
    if element.properties.is_empty() {
        return Ok(at); // rows of no bytes, however many are declared
    }
    let mut at = at;
    for _ in 0..element.count {
        for property in &element.properties {
            at = match property {
                Property::Scalar(_, kind) => at + kind.size(),
                Property::List(_, length, item) => {
                    let bytes = body.get(at..at + length.size()).ok_or_else(short)?;
                    let n = length.read(bytes, encoding == Encoding::Big);
                    if !(0.0..=1e9).contains(&n) {
                        return Err(data_error(format!(
                            "element '{}': a list of {n} items",
                            element.name
                        )));
                    }
                    at + length.size() + n as usize * item.size()
                }
            };
            if at > body.len() {
                return Err(short());
            }
        }
    }
    Ok(at)
}

/// Decodes a PLY file's vertices.
pub fn decode_ply(bytes: &[u8], limits: Limits) -> Result<PointCloud, PointsError> {
    let header = parse_header(bytes)?;
    let position = header
        .elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| header_error(1, "no 'element vertex': the file holds no points"))?;
    let vertex = &header.elements[position];
    let slots = slots(vertex)?;
    check_count(vertex.count, limits)?;
    let body = &bytes[header.body_start..];
    let points =
        if header.encoding == Encoding::Ascii {
            let mut lines = std::str::from_utf8(body)
                .map_err(|_| data_error("an ascii body that is not UTF-8 text"))?
                .lines()
                .filter(|l| !l.trim().is_empty());
            // The rows of the elements before the vertices, skipped; counts the body cannot
            // hold are refused before any row is read.
            let before = header.elements[..position]
                .iter()
                .try_fold(0usize, |sum, e| sum.checked_add(e.count))
                .ok_or_else(|| {
                    data_error(
                        "the elements before the vertices declare more rows than a file can hold",
                    )
                })?;
            if before > 0 && lines.nth(before - 1).is_none() {
                return Err(data_error(format!(
                    "the body ends inside the {before} rows of the elements before the vertices"
                )));
            }
            let mut values = Vec::with_capacity(vertex.properties.len());
            let mut points = Vec::with_capacity(vertex.count);
            for row in 0..vertex.count {
                let line = lines.next().ok_or_else(|| {
                    data_error(format!(
                        "{} vertex rows where {} are declared",
                        row, vertex.count
                    ))
                })?;
                values.clear();
                for token in line.split_whitespace() {
                    values.push(token.parse::<f64>().map_err(|_| {
                        data_error(format!("vertex {row}: '{token}' is not a number"))
                    })?);
                }
                if values.len() != vertex.properties.len() {
                    return Err(data_error(format!(
                        "vertex {row}: {} values where {} properties are declared",
                        values.len(),
                        vertex.properties.len()
                    )));
                }
                points.push(point(&values, &slots));
            }
            points
        } else {
            let mut at = 0;
            for element in &header.elements[..position] {
                at = skip_binary(body, at, element, header.encoding)?;
            }
            let kinds: Vec<Scalar> = vertex
                .properties
                .iter()
                .map(|p| match p {
                    Property::Scalar(_, kind) => *kind,
                    Property::List(..) => unreachable!("refused by `slots`"),
                })
                .collect();
            let row: usize = kinds.iter().map(|k| k.size()).sum();
            let needed = row * vertex.count;
            let rows = body.get(at..at + needed).ok_or_else(|| {
                data_error(format!(
                    "{} bytes of vertices where {} x {row} = {needed} are declared",
                    body.len().saturating_sub(at),
                    vertex.count
                ))
            })?;
            let mut values = vec![0.0; kinds.len()];
            rows.chunks_exact(row)
                .map(|r| {
                    let mut offset = 0;
                    for (value, kind) in values.iter_mut().zip(&kinds) {
                        *value = kind.read(&r[offset..], header.encoding == Encoding::Big);
                        offset += kind.size();
                    }
                    point(&values, &slots)
                })
                .collect()
        };
    without_non_finite(points)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(format: &str, rest: &str) -> Vec<u8> {
        format!("ply\nformat {format} 1.0\ncomment made by hand\n{rest}end_header\n").into_bytes()
    }

    #[test]
    fn ascii_vertices_are_read_by_name_with_a_mesh_around_them() {
        let mut bytes = header(
            "ascii",
            "element camera 1\nproperty float fov\nelement vertex 2\nproperty float y\n\
             property double x\nproperty uchar scalar_Intensity\nproperty float z\n\
             element face 1\nproperty list uchar int vertex_indices\n",
        );
        bytes.extend_from_slice(b"60\n2.5 1.0 200 -1.5\n-3 4 7 0.25\n3 0 1 1\n");
        let cloud = decode_ply(&bytes, Limits::default()).unwrap();
        assert_eq!(
            cloud.points,
            vec![
                Point {
                    x: 1.0,
                    y: 2.5,
                    z: -1.5,
                    intensity: 200.0
                },
                Point {
                    x: 4.0,
                    y: -3.0,
                    z: 0.25,
                    intensity: 7.0
                },
            ]
        );
    }

    #[test]
    fn binary_of_either_byte_order_is_read_after_a_list_element() {
        for (format, big) in [("binary_little_endian", false), ("binary_big_endian", true)] {
            let mut bytes = header(
                format,
                "element path 2\nproperty list uchar short ids\nelement vertex 2\n\
                 property float x\nproperty float y\nproperty float z\nproperty ushort intensity\n",
            );
            let f = |v: f32| {
                if big {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                }
            };
            let u = |v: u16| {
                if big {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                }
            };
            bytes.extend_from_slice(&[1, 0, 0]); // a list of one short
            bytes.extend_from_slice(&[2, 0, 0, 0, 0]); // a list of two
            for (x, i) in [(1.5f32, 3u16), (-2.0, 65535)] {
                bytes.extend(f(x).iter().chain(&f(x * 2.0)).chain(&f(0.5)).chain(&u(i)));
            }
            let cloud = decode_ply(&bytes, Limits::default()).unwrap();
            assert_eq!(
                cloud.points[1],
                Point {
                    x: -2.0,
                    y: -4.0,
                    z: 0.5,
                    intensity: 65535.0
                }
            );
            assert_eq!(cloud.points[0].intensity, 3.0);
        }
    }

    #[test]
    fn a_short_body_or_a_missing_coordinate_is_refused_saying_where() {
        let mut bytes = header(
            "binary_little_endian",
            "element vertex 3\nproperty float x\nproperty float y\nproperty float z\n",
        );
        bytes.extend_from_slice(&[0u8; 24]);
        let err = decode_ply(&bytes, Limits::default()).unwrap_err();
        assert!(
            err.to_string()
                .contains("24 bytes of vertices where 3 x 12 = 36"),
            "{err}"
        );

        let bytes = header(
            "ascii",
            "element vertex 1\nproperty float x\nproperty float y\n",
        );
        let err = decode_ply(&bytes, Limits::default()).unwrap_err();
        assert!(
            matches!(&err, PointsError::PlyHeader { line: 4, .. })
                && err.to_string().contains("'z'"),
            "{err}"
        );
        let err =
            decode_ply(b"ply\nformat binary 1.0\nend_header\n", Limits::default()).unwrap_err();
        assert!(err.to_string().contains("line 2"), "{err}");
    }

    #[test]
    fn non_finite_vertices_are_dropped_and_counted() {
        let mut bytes = header(
            "ascii",
            "element vertex 2\nproperty float x\nproperty float y\nproperty float z\n",
        );
        bytes.extend_from_slice(b"1 2 3\nnan 0 0\n");
        let cloud = decode_ply(&bytes, Limits::default()).unwrap();
        assert_eq!((cloud.points.len(), cloud.dropped), (1, 1));
    }

    #[test]
    fn huge_element_counts_before_the_vertices_are_refused_or_skipped_at_once() {
        // Rows that the body cannot hold end the decode at the body's end, not after
        // 2^64 skipped lines; counts that overflow are refused.
        let vertex = "element vertex 1\nproperty float x\nproperty float y\nproperty float z\n";
        let mut bytes = header("ascii", &format!("element junk {}\n{vertex}", usize::MAX));
        bytes.extend_from_slice(b"1 2 3\n");
        let err = decode_ply(&bytes, Limits::default()).unwrap_err();
        assert!(err.to_string().contains("ends inside"), "{err}");
        let mut bytes = header(
            "ascii",
            &format!("element a {}\nelement b 2\n{vertex}", usize::MAX),
        );
        bytes.extend_from_slice(b"1 2 3\n");
        let err = decode_ply(&bytes, Limits::default()).unwrap_err();
        assert!(err.to_string().contains("more rows"), "{err}");
        // An element of no properties has rows of no bytes, however many.
        let mut bytes = header(
            "binary_little_endian",
            &format!("element empty {}\n{vertex}", usize::MAX),
        );
        bytes.extend([1.0f32, 2.0, 3.0].iter().flat_map(|v| v.to_le_bytes()));
        let cloud = decode_ply(&bytes, Limits::default()).unwrap();
        assert_eq!(cloud.points[0].z, 3.0);
    }
}
