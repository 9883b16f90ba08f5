//! Poses: KITTI `poses.txt` + `calib.txt`, Boreas-style CSV, and the revisit ground
//! truth the evaluation uses (translation distance between LiDAR poses).

use std::path::{Path, PathBuf};

use nalgebra::{Matrix4, Rotation3, Vector3};
use thiserror::Error;

use crate::fsutil::IoError;

/// A rigid transform from the LiDAR frame to the world frame (4 x 4, homogeneous).
pub type Pose = Matrix4<f64>;

/// Why a pose file was refused.
#[derive(Debug, Error)]
pub enum PoseError {
    /// The file could not be read.
    #[error(transparent)]
    Io(#[from] IoError),
    /// A line does not parse.
    #[error("{path}, line {line}: {reason}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
}

fn read_text(path: &Path) -> Result<String, PoseError> {
    Ok(std::fs::read_to_string(path).map_err(IoError::at(path))?)
}

/// A 3 x 4 row-major [R | t] as a 4 x 4 homogeneous matrix.
fn from_3x4(values: &[f64]) -> Pose {
    let mut m = Matrix4::identity();
    for r in 0..3 {
        for c in 0..4 {
            m[(r, c)] = values[4 * r + c];
        }
    }
    m
}

fn parse_numbers(
    path: &Path,
    line: usize,
    tokens: &[&str],
    expected: usize,
) -> Result<Vec<f64>, PoseError> {
    let err = |reason: String| PoseError::Parse {
        path: path.to_owned(),
        line,
        reason,
    };
    if tokens.len() != expected {
        return Err(err(format!(
            "{} numbers where {expected} are expected",
            tokens.len()
        )));
    }
    tokens
        .iter()
        .map(|t| match t.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(err(format!("'{t}' is not a finite number"))),
        })
        .collect()
}

/// Reads `Tr` (velodyne to left camera) from a KITTI `calib.txt`.
pub fn read_kitti_calib(path: &Path) -> Result<Pose, PoseError> {
    parse_kitti_calib(path, &read_text(path)?)
}

/// Parses `Tr` from the text of a `calib.txt`; `path` names it in errors.
pub fn parse_kitti_calib(path: &Path, text: &str) -> Result<Pose, PoseError> {
    for (i, line) in text.lines().enumerate() {
        if let Some(rest) = line.strip_prefix("Tr:") {
            let tokens: Vec<&str> = rest.split_whitespace().collect();
            return Ok(from_3x4(&parse_numbers(path, i + 1, &tokens, 12)?));
        }
    }
    Err(PoseError::Parse {
        path: path.to_owned(),
        line: text.lines().count(),
        reason: "no 'Tr:' line".into(),
    })
}

/// The position the protocol measures for a LiDAR pose: the left camera's, `Tr * L * Tr^-1`
/// (see [`read_kitti_protocol_positions`]).
pub fn protocol_position(lidar: &Pose, tr: &Pose, tr_inv: &Pose) -> Vector3<f64> {
    translation(&(tr * lidar * tr_inv))
}

/// The lines of a file of one line a frame, numbered from 0, blank lines at its end left
/// out. A blank line before the last frame stays, and is refused for its missing numbers:
/// skipping it would give every later frame the next one's row.
fn frame_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.trim_end().lines().enumerate()
}

/// Reads KITTI camera poses and turns them into LiDAR poses: `Tr^-1 * P * Tr`.
pub fn read_kitti_poses(poses: &Path, calib: &Path) -> Result<Vec<Pose>, PoseError> {
    let tr = read_kitti_calib(calib)?;
    let tr_inv = tr.try_inverse().ok_or_else(|| PoseError::Parse {
        path: calib.to_owned(),
        line: 0,
        reason: "Tr is not invertible".into(),
    })?;
    let text = read_text(poses)?;
    frame_lines(&text)
        .map(|(i, line)| {
            let tokens: Vec<&str> = line.split_whitespace().collect();
            let camera = from_3x4(&parse_numbers(poses, i + 1, &tokens, 12)?);
            Ok(tr_inv * camera * tr)
        })
        .collect()
}

/// Reads the LiDAR poses of a KITTI-layout sequence folder (`poses.txt`, `calib.txt`).
pub fn read_kitti_sequence(dir: &Path) -> Result<Vec<Pose>, PoseError> {
    read_kitti_poses(&dir.join("poses.txt"), &dir.join("calib.txt"))
}

/// Reads a KITTI `times.txt`: one timestamp (seconds) a line, one line a frame.
pub fn read_kitti_times(path: &Path) -> Result<Vec<f64>, PoseError> {
    let text = read_text(path)?;
    frame_lines(&text)
        .map(|(i, line)| Ok(parse_numbers(path, i + 1, &[line.trim()], 1)?[0]))
        .collect()
}

/// One row of a Boreas-style pose CSV.
#[derive(Clone, Debug, PartialEq)]
pub struct TimedPose {
    /// Timestamp (the CSV's GPS time), seconds or microseconds as the file stores it.
    pub time: f64,
    /// The pose: translation (easting, northing, altitude), rotation
    /// Rz(heading) * Ry(pitch) * Rx(roll), angles in radians.
    pub pose: Pose,
}

/// Reads a Boreas-style CSV with a header naming at least `GPSTime`, `easting`,
/// `northing`, `altitude`, `roll`, `pitch` and `heading`, in any order.
pub fn read_boreas_csv(path: &Path) -> Result<Vec<TimedPose>, PoseError> {
    let text = read_text(path)?;
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines.next().ok_or_else(|| PoseError::Parse {
        path: path.to_owned(),
        line: 1,
        reason: "empty file: a header line is expected".into(),
    })?;
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let wanted = [
        "GPSTime", "easting", "northing", "altitude", "roll", "pitch", "heading",
    ];
    let columns = wanted
        .iter()
        .map(|w| {
            names
                .iter()
                .position(|n| n == w)
                .ok_or_else(|| PoseError::Parse {
                    path: path.to_owned(),
                    line: 1,
                    reason: format!("header has no column '{w}'"),
                })
        })
        .collect::<Result<Vec<_>, _>>()?;
    lines
        .map(|(i, line)| {
            let tokens: Vec<&str> = line.split(',').map(str::trim).collect();
            let values = parse_numbers(path, i + 1, &tokens, names.len())?;
            let v = |k: usize| values[columns[k]];
            let rotation = Rotation3::from_euler_angles(v(4), v(5), v(6));
            let mut pose = Matrix4::identity();
            pose.fixed_view_mut::<3, 3>(0, 0)
                .copy_from(rotation.matrix());
            pose.fixed_view_mut::<3, 1>(0, 3)
                .copy_from(&Vector3::new(v(1), v(2), v(3)));
            Ok(TimedPose { time: v(0), pose })
        })
        .collect()
}

/// The translation of a pose.
pub fn translation(pose: &Pose) -> Vector3<f64> {
    pose.fixed_view::<3, 1>(0, 3).into_owned()
}

/// Euclidean distance between the translations of two poses, metres.
pub fn distance(a: &Pose, b: &Pose) -> f64 {
    (translation(a) - translation(b)).norm()
}

/// The positions the evaluation protocol measures distances between for a KITTI-layout
/// sequence: the left camera's, as `poses.txt` stores them. The published revisit counts
/// (805 frames of 00 and 121 of 07 at 5 m, skip 50) come from these; the LiDAR origin sits
/// 0.27 m from the camera, which moves a few pairs across the 5 m line (804 and 122).
pub fn read_kitti_protocol_positions(dir: &Path) -> Result<Vec<Vector3<f64>>, PoseError> {
    let path = dir.join("poses.txt");
    let text = read_text(&path)?;
    let positions = frame_lines(&text)
        .map(|(i, line)| {
            let tokens: Vec<&str> = line.split_whitespace().collect();
            Ok(translation(&from_3x4(&parse_numbers(
                &path,
                i + 1,
                &tokens,
                12,
            )?)))
        })
        .collect::<Result<Vec<_>, PoseError>>()?;
    if positions.is_empty() {
        return Err(PoseError::Parse {
            path,
            line: 1,
            reason: "no poses (one line of 12 numbers a frame)".into(),
        });
    }
    Ok(positions)
}

/// For each query frame i, the earlier frames j < i - exclude_recent within `radius`
/// metres: the protocol's true matches. A frame is a revisit when its list is not empty.
pub fn positives(
    positions: &[Vector3<f64>],
    radius: f64,
    exclude_recent: usize,
) -> Vec<Vec<usize>> {
    (0..positions.len())
        .map(|i| {
            let end = i.saturating_sub(exclude_recent);
            (0..end)
                .filter(|&j| (positions[i] - positions[j]).norm() <= radius)
                .collect()
        })
        .collect()
}

/// Writes the ground truth of the sequence folder `dir`: `gt/positives_<R>m.txt`, line i the
/// true matches of frame i (space-separated, empty for none), and `gt/revisits_<R>m.txt`,
/// the frames with at least one, a line each.
pub fn write_ground_truth(
    dir: &Path,
    radius: f64,
    positives: &[Vec<usize>],
) -> Result<(), IoError> {
    let dir = dir.join("gt");
    std::fs::create_dir_all(&dir).map_err(IoError::at(&dir))?;
    let (mut lines, mut revisits) = (String::new(), String::new());
    for (i, p) in positives.iter().enumerate() {
        let row: Vec<String> = p.iter().map(usize::to_string).collect();
        lines.push_str(&row.join(" "));
        lines.push('\n');
        if !p.is_empty() {
            revisits.push_str(&format!("{i}\n"));
        }
    }
    for (file, text) in [("positives", lines), ("revisits", revisits)] {
        let path = dir.join(format!("{file}_{radius}m.txt"));
        std::fs::write(&path, text).map_err(IoError::at(&path))?;
    }
    Ok(())
}

/// Reads a `gt/positives_<R>m.txt` back (see [`write_ground_truth`]).
pub fn read_positives(path: &Path) -> Result<Vec<Vec<usize>>, PoseError> {
    let text = read_text(path)?;
    text.lines()
        .enumerate()
        .map(|(i, line)| {
            line.split_whitespace()
                .map(|t| {
                    t.parse().map_err(|_| PoseError::Parse {
                        path: path.to_owned(),
                        line: i + 1,
                        reason: format!("'{t}' is not a frame index"),
                    })
                })
                .collect()
        })
        .collect()
}

/// The query frames that have at least one true match (see [`positives`]).
pub fn revisits(positions: &[Vector3<f64>], radius: f64, exclude_recent: usize) -> Vec<usize> {
    positives(positions, radius, exclude_recent)
        .iter()
        .enumerate()
        .filter(|(_, p)| !p.is_empty())
        .map(|(i, _)| i)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    #[test]
    fn kitti_pose_becomes_lidar_pose_through_tr() {
        let dir = tempfile::tempdir().unwrap();
        let calib = dir.path().join("calib.txt");
        // Tr: a pure translation of (1, 2, 3).
        std::fs::write(
            &calib,
            "P0: 1 0 0 0 0 1 0 0 0 0 1 0\nTr: 1 0 0 1 0 1 0 2 0 0 1 3\n",
        )
        .unwrap();
        let poses = dir.path().join("poses.txt");
        std::fs::write(&poses, "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 5 0 1 0 0 0 0 1 0\n").unwrap();
        let lidar = read_kitti_poses(&poses, &calib).unwrap();
        assert_eq!(lidar.len(), 2);
        assert_eq!(translation(&lidar[0]), Vector3::zeros());
        assert_eq!(translation(&lidar[1]), Vector3::new(5.0, 0.0, 0.0));
    }

    #[test]
    fn malformed_pose_line_names_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let calib = dir.path().join("calib.txt");
        std::fs::write(&calib, "Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
        let poses = dir.path().join("poses.txt");
        std::fs::write(&poses, "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 x 0 1 0 0 0 0 1 0\n").unwrap();
        let err = read_kitti_poses(&poses, &calib).unwrap_err();
        assert!(
            err.to_string()
                .contains("line 2: 'x' is not a finite number"),
            "{err}"
        );
    }

    #[test]
    fn kitti_times_one_per_line_and_bad_line_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("times.txt");
        std::fs::write(&path, "0.000000e+00\n1.037359e-01\n").unwrap();
        assert_eq!(read_kitti_times(&path).unwrap(), vec![0.0, 0.1037359]);
        std::fs::write(&path, "0.0\nsoon\n").unwrap();
        let err = read_kitti_times(&path).unwrap_err();
        assert!(err.to_string().contains("line 2: 'soon'"), "{err}");
    }

    #[test]
    fn a_blank_line_between_frames_is_refused_and_blank_lines_at_the_end_are_not() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("times.txt");
        std::fs::write(&path, "0.0\n0.1\n\n\n").unwrap();
        assert_eq!(read_kitti_times(&path).unwrap(), vec![0.0, 0.1]);
        std::fs::write(&path, "0.0\n\n0.1\n").unwrap();
        let err = read_kitti_times(&path).unwrap_err();
        assert!(err.to_string().contains("line 2"), "{err}");
    }

    #[test]
    fn boreas_csv_columns_in_any_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("lidar_poses.csv");
        let mut f = std::fs::File::create(&path).unwrap();
        writeln!(
            f,
            "heading,GPSTime,easting,northing,altitude,vel_east,roll,pitch"
        )
        .unwrap();
        writeln!(f, "1.5707963267948966,100.5,10,20,3,0.1,0,0").unwrap();
        drop(f);
        let rows = read_boreas_csv(&path).unwrap();
        assert_eq!(rows[0].time, 100.5);
        assert_eq!(translation(&rows[0].pose), Vector3::new(10.0, 20.0, 3.0));
        // A heading of 90 deg turns the x axis onto y.
        let x_axis = rows[0].pose.fixed_view::<3, 1>(0, 0).into_owned();
        assert!((x_axis - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn positives_exclude_recent_frames() {
        // Frames 0..4 drive away; frame 5 returns to 0.5 m from frame 0.
        let poses: Vec<Vector3<f64>> = [0.0, 10.0, 20.0, 30.0, 40.0, 0.5]
            .into_iter()
            .map(|x| Vector3::new(x, 0.0, 0.0))
            .collect();
        assert_eq!(positives(&poses, 1.0, 3)[5], vec![0]);
        assert!(positives(&poses, 1.0, 5)[5].is_empty());
        assert_eq!(revisits(&poses, 1.0, 3), vec![5]);
    }
}
