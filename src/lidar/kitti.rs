//! A KITTI-layout sequence: `ROOT/sequences/NN/velodyne/FRAME.bin` with `poses.txt`,
//! `calib.txt` and `times.txt` beside `velodyne/`.
//!
//! The scans present may be any subset of the frames (the shared extract holds two of
//! sequence 00's 4541): a scan's frame index is its file name, and its pose and time are
//! that row of `poses.txt` and `times.txt`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::fsutil::IoError;

use super::points::{self, Format, Limits, PointCloud, PointsError};
use super::pose::{self, Pose, PoseError};

/// Why a sequence or one of its scans could not be read.
#[derive(Debug, Error)]
pub enum KittiError {
    /// The velodyne folder could not be listed.
    #[error(transparent)]
    Io(#[from] IoError),
    /// A scan's file name is not a frame number.
    #[error("{path}: the file name is not a frame number (expected e.g. 000042.bin)")]
    FrameName {
        /// The scan.
        path: PathBuf,
    },
    /// A scan has no row in `poses.txt` or `times.txt`.
    #[error("{path}: frame {frame} has no row in {table} ({rows} rows)")]
    NoRow {
        /// The scan.
        path: PathBuf,
        /// Its frame index.
        frame: u32,
        /// `poses.txt` or `times.txt`.
        table: &'static str,
        /// Rows the table has.
        rows: usize,
    },
    /// Two scan files name the same frame (`1.bin` and `000001.bin`).
    #[error("{first} and {second}: two scans of frame {frame}")]
    SameFrame {
        /// One scan.
        first: PathBuf,
        /// The other.
        second: PathBuf,
        /// The frame both name.
        frame: u32,
    },
    /// The dataset has no such sequence.
    #[error(
        "{path}: no such sequence (a KITTI-layout dataset holds sequences/NN/ with velodyne/, poses.txt, calib.txt and times.txt)"
    )]
    NoSequence {
        /// The sequence folder looked for.
        path: PathBuf,
    },
    /// The folder holds no scan.
    #[error("{path}: no scans (expected velodyne/*.bin)")]
    NoScans {
        /// The velodyne folder.
        path: PathBuf,
    },
    /// `poses.txt`, `calib.txt` or `times.txt` could not be read.
    #[error(transparent)]
    Pose(#[from] PoseError),
    /// A scan could not be decoded.
    #[error(transparent)]
    Points(#[from] PointsError),
}

/// One scan of a sequence with its frame index, time and LiDAR pose.
#[derive(Clone, Debug)]
pub struct Frame {
    /// The frame index (the file name).
    pub index: u32,
    /// The scan file.
    pub path: PathBuf,
    /// Seconds from the start of the sequence.
    pub timestamp: f64,
    /// LiDAR to world (the first camera frame).
    pub pose: Pose,
}

/// The scans of one sequence, in frame order, with their poses and times.
#[derive(Clone, Debug)]
pub struct KittiSequence {
    /// The sequence name (`00`, `07`, ...).
    pub name: String,
    /// The scans present, in frame order.
    pub frames: Vec<Frame>,
}

/// The scans of `root/sequences/seq/velodyne` by frame number, without the poses and
/// times [`KittiSequence::open`] reads as well (a tree of weather scans has none).
pub fn scans(root: &Path, seq: &str) -> Result<BTreeMap<u32, PathBuf>, KittiError> {
    let dir = root.join("sequences").join(seq);
    if !dir.is_dir() {
        return Err(KittiError::NoSequence { path: dir });
    }
    let velodyne = dir.join("velodyne");
    let mut scans = BTreeMap::new();
    for entry in std::fs::read_dir(&velodyne).map_err(IoError::at(&velodyne))? {
        let path = entry.map_err(IoError::at(&velodyne))?.path();
        if path.extension().and_then(|e| e.to_str()) != Some("bin") {
            continue;
        }
        let index: u32 = path
            .file_stem()
            .and_then(|s| s.to_str())
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| KittiError::FrameName { path: path.clone() })?;
        if let Some(first) = scans.insert(index, path.clone()) {
            // Reported in name order, whichever the folder listed first.
            let (first, second) = if first < path {
                (first, path)
            } else {
                (path, first)
            };
            return Err(KittiError::SameFrame {
                first,
                second,
                frame: index,
            });
        }
    }
    if scans.is_empty() {
        return Err(KittiError::NoScans { path: velodyne });
    }
    Ok(scans)
}

impl KittiSequence {
    /// Opens `root/sequences/seq`: lists its scans and reads every pose and time.
    pub fn open(root: &Path, seq: &str) -> Result<Self, KittiError> {
        let dir = root.join("sequences").join(seq);
        let scans = scans(root, seq)?;
        let poses = pose::read_kitti_sequence(&dir)?;
        let times = pose::read_kitti_times(&dir.join("times.txt"))?;
        let frames = (scans.into_iter())
            .map(|(index, path)| {
                let row = |table: &'static str, rows: usize| KittiError::NoRow {
                    path: path.clone(),
                    frame: index,
                    table,
                    rows,
                };
                let pose = *poses
                    .get(index as usize)
                    .ok_or_else(|| row("poses.txt", poses.len()))?;
                let timestamp = *times
                    .get(index as usize)
                    .ok_or_else(|| row("times.txt", times.len()))?;
                Ok(Frame {
                    index,
                    path,
                    timestamp,
                    pose,
                })
            })
            .collect::<Result<_, KittiError>>()?;
        Ok(Self {
            name: seq.to_owned(),
            frames,
        })
    }

    /// Decodes the scan of a frame.
    pub fn read(&self, frame: &Frame, limits: Limits) -> Result<PointCloud, KittiError> {
        Ok(points::read(&frame.path, Format::KittiBin, limits)?)
    }

    /// Whether a frame's file can be a scan by its size alone (a whole number of records
    /// within `limits`), without reading it: a file cut short, by a copy or a download
    /// that stopped, is found before a long job has described the scans before it.
    pub fn check_size(&self, frame: &Frame, limits: Limits) -> Result<(), KittiError> {
        let path = &frame.path;
        let len = std::fs::metadata(path).map_err(IoError::at(path))?.len();
        points::check_kitti_size(len, limits).map_err(|cause| {
            KittiError::from(PointsError::InFile {
                path: path.clone(),
                cause: Box::new(cause),
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sequence folder with `frames` scans of one point each and three poses and times.
    fn sequence(frames: &[&str]) -> tempfile::TempDir {
        let root = tempfile::tempdir().unwrap();
        let dir = root.path().join("sequences/00");
        std::fs::create_dir_all(dir.join("velodyne")).unwrap();
        std::fs::write(dir.join("calib.txt"), "Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
        let pose = |x: f64| format!("1 0 0 {x} 0 1 0 0 0 0 1 0\n");
        std::fs::write(dir.join("poses.txt"), pose(0.0) + &pose(1.0) + &pose(2.0)).unwrap();
        std::fs::write(dir.join("times.txt"), "0.0\n0.1\n0.2\n").unwrap();
        for name in frames {
            std::fs::write(dir.join("velodyne").join(name), [0u8; 16]).unwrap();
        }
        root
    }

    #[test]
    fn frames_take_pose_and_time_of_their_file_name_in_order() {
        let root = sequence(&["000002.bin", "000000.bin"]);
        let seq = KittiSequence::open(root.path(), "00").unwrap();
        let indices: Vec<u32> = seq.frames.iter().map(|f| f.index).collect();
        assert_eq!(indices, vec![0, 2]);
        assert_eq!(seq.frames[1].timestamp, 0.2);
        assert_eq!(pose::translation(&seq.frames[1].pose).x, 2.0);
        let cloud = seq.read(&seq.frames[0], Limits::default()).unwrap();
        assert_eq!(cloud.points.len(), 1);
    }

    #[test]
    fn a_missing_sequence_is_named_as_such() {
        let root = sequence(&["000000.bin"]);
        let err = KittiSequence::open(root.path(), "07").unwrap_err();
        assert!(
            err.to_string().contains("sequences/07: no such sequence"),
            "{err}"
        );
    }

    #[test]
    fn scan_past_the_poses_is_refused_with_its_name() {
        let root = sequence(&["000007.bin"]);
        let err = KittiSequence::open(root.path(), "00").unwrap_err();
        assert!(
            err.to_string()
                .contains("000007.bin: frame 7 has no row in poses.txt (3 rows)"),
            "{err}"
        );
    }

    #[test]
    fn file_name_that_is_not_a_frame_number_is_refused() {
        let root = sequence(&["scan.bin"]);
        let err = KittiSequence::open(root.path(), "00").unwrap_err();
        assert!(matches!(err, KittiError::FrameName { .. }), "{err}");
    }

    #[test]
    fn two_files_of_one_frame_are_refused_naming_both() {
        let root = sequence(&["1.bin", "000001.bin"]);
        let err = KittiSequence::open(root.path(), "00").unwrap_err();
        let text = err.to_string();
        assert!(
            matches!(err, KittiError::SameFrame { frame: 1, .. }),
            "{text}"
        );
        assert!(
            text.contains("/1.bin") && text.contains("000001.bin"),
            "{text}"
        );
    }
}
