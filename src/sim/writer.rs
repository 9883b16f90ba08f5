//! Datasets in the KITTI odometry layout, and the ground truth the evaluation reads.
//!
//! ```text
//! sequences/NN/velodyne/000000.bin ...   scans, float32 x y z reflectance
//! sequences/NN/poses.txt                 Tr * L * Tr^-1 per frame (L: LiDAR pose)
//! sequences/NN/calib.txt, times.txt
//! sequences/NN/gt/positives_<R>m.txt     line i: the positives of frame i
//! sequences/NN/gt/revisits_<R>m.txt      the frames with at least one positive
//! ```
//!
//! Within a run (KITTI), positives are earlier frames of the same sequence; against a
//! database (Apollo, Boreas), frames of sequence 00. Indices count written frames.

use nalgebra::Vector3;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::fsutil::IoError;
use crate::lidar::points::{self, PointCloud};
use crate::lidar::pose::{self, Pose};

use super::SimError;
use super::routes::{Protocol, Run};

/// The folder of sequence `name` under the dataset root.
pub fn sequence_dir(root: &Path, name: &str) -> PathBuf {
    root.join("sequences").join(name)
}

/// Creates the sequence's folders and writes its `poses.txt`, `calib.txt` and `times.txt`
/// for the frames `frames` of `run`.
pub fn write_sequence_files(root: &Path, run: &Run, frames: &[usize]) -> Result<(), SimError> {
    let dir = sequence_dir(root, &run.name);
    let velodyne = dir.join("velodyne");
    std::fs::create_dir_all(&velodyne).map_err(IoError::at(&velodyne))?;
    let calib_path = dir.join("calib.txt");
    std::fs::write(&calib_path, &run.calib).map_err(IoError::at(&calib_path))?;
    let (tr, tr_inv) = calib_tr(run)?;
    let (mut poses, mut times) = (String::new(), String::new());
    for &f in frames {
        let camera = tr * run.poses[f] * tr_inv;
        let row: Vec<String> = (0..3)
            .flat_map(|r| (0..4).map(move |c| (r, c)))
            .map(|(r, c)| format!("{:e}", camera[(r, c)]))
            .collect();
        let _ = writeln!(poses, "{}", row.join(" "));
        let _ = writeln!(times, "{:.6e}", run.times[f]);
    }
    for (name, text) in [("poses.txt", poses), ("times.txt", times)] {
        let path = dir.join(name);
        std::fs::write(&path, text).map_err(IoError::at(&path))?;
    }
    Ok(())
}

/// Writes one scan as `velodyne/NNNNNN.bin` of its sequence.
pub fn write_scan(
    root: &Path,
    run: &Run,
    index: usize,
    cloud: &PointCloud,
) -> Result<(), SimError> {
    let path = sequence_dir(root, &run.name)
        .join("velodyne")
        .join(format!("{index:06}.bin"));
    Ok(points::write_kitti(&path, cloud)?)
}

/// The positives of every written frame of `runs[query]` under `protocol`, computed with
/// [`pose::positives`] on the protocol positions of the poses as written (the camera's, as
/// for the real KITTI poses; `frames[k]` are run k's written frames, taken every `stride`
/// source frames).
pub fn positives(
    protocol: Protocol,
    runs: &[Run],
    frames: &[Vec<usize>],
    query: usize,
    stride: usize,
) -> Result<Vec<Vec<usize>>, SimError> {
    let mut positions = Vec::with_capacity(runs.len());
    for (run, frames) in runs.iter().zip(frames) {
        let (tr, tr_inv) = calib_tr(run)?;
        positions.push(
            frames
                .iter()
                .map(|&f| pose::protocol_position(&run.poses[f], &tr, &tr_inv))
                .collect::<Vec<Vector3<f64>>>(),
        );
    }
    let written = |k: usize| positions[k].clone();
    Ok(match protocol {
        Protocol::Revisits { radius, skip } => {
            pose::positives(&written(query), radius, skip.div_ceil(stride))
        }
        Protocol::AgainstDatabase { radius } => {
            // The database first, then the queries: a query's earlier frames within the
            // radius that belong to the database are its positives.
            let database = written(0);
            let n = database.len();
            let all: Vec<Vector3<f64>> = database.into_iter().chain(written(query)).collect();
            pose::positives(&all, radius, 0)[n..]
                .iter()
                .map(|p| p.iter().copied().filter(|&j| j < n).collect())
                .collect()
        }
    })
}

/// A run's `Tr` and its inverse, from the `calib.txt` text it writes.
fn calib_tr(run: &Run) -> Result<(Pose, Pose), SimError> {
    let path = Path::new("calib.txt");
    let tr = pose::parse_kitti_calib(path, &run.calib)?;
    let tr_inv = tr.try_inverse().ok_or_else(|| SimError::Input {
        path: path.into(),
        reason: "Tr is not invertible".into(),
    })?;
    Ok((tr, tr_inv))
}
