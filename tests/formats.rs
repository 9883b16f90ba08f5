//! Scan formats as well-known libraries write them: NumPy's `.npy` (float64, numpy's
//! default, and float32; extra columns), read by the library as the KITTI scan they came
//! from, and another format's file given as raw records refused, naming it.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use itdnet::lidar::points::{self, Format, Limits, PointsError};

/// The real scan `00/000000.bin` saved by numpy as `dtype`, with `columns` columns (a
/// fifth is a ring number); its path.
fn numpy_scan(dir: &Path, dtype: &str, columns: usize) -> PathBuf {
    let (_, _, bin) = common::real_scans().remove(0);
    let out = dir.join(format!("scan-{dtype}-{columns}.npy"));
    let status = Command::new(common::python())
        .args([
            "-c",
            "import sys, numpy as np\n\
             a = np.fromfile(sys.argv[1], dtype='<f4').reshape(-1, 4).astype(sys.argv[3])\n\
             if int(sys.argv[4]) > 4: a = np.hstack([a, np.arange(len(a))[:, None] % 64])\n\
             np.save(sys.argv[2], a.astype(sys.argv[3]))",
        ])
        .arg(&bin)
        .arg(&out)
        .args([dtype, &columns.to_string()])
        .status()
        .expect("run .venv/bin/python (make venv)");
    assert!(status.success(), "numpy could not write {}", out.display());
    out
}

#[test]
fn numpy_arrays_of_float64_and_float32_read_as_the_scan_they_hold() {
    let dir = tempfile::tempdir().unwrap();
    let (_, _, bin) = common::real_scans().remove(0);
    let kitti = points::read(&bin, Format::KittiBin, Limits::default()).unwrap();
    for (dtype, columns) in [("float64", 4), ("float32", 4), ("float32", 5)] {
        let path = numpy_scan(dir.path(), dtype, columns);
        assert_eq!(Format::from_path(&path), Format::Npy);
        let cloud = points::read(&path, Format::from_path(&path), Limits::default()).unwrap();
        assert_eq!(cloud, kitti, "{dtype} x {columns}");
    }
}

#[test]
fn a_numpy_file_named_as_raw_records_is_refused_naming_numpy() {
    let dir = tempfile::tempdir().unwrap();
    let path = numpy_scan(dir.path(), "float32", 4);
    let err = points::read(&path, Format::KittiBin, Limits::default()).unwrap_err();
    let PointsError::InFile { cause, .. } = &err else {
        panic!("{err}");
    };
    assert!(
        matches!(**cause, PointsError::Mislabelled { detected, .. } if detected.contains("NumPy")),
        "{err}"
    );
}

#[test]
fn a_numpy_array_that_is_not_n_by_4_is_refused_saying_its_shape() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("flat.npy");
    itdnet::npy::write(&path, &[12], &[0.5; 12]).unwrap();
    let err = points::read(&path, Format::Npy, Limits::default()).unwrap_err();
    assert!(err.to_string().contains("shape [12]"), "{err}");
    itdnet::npy::write(&path, &[4, 3], &[0.5; 12]).unwrap();
    let err = points::read(&path, Format::Npy, Limits::default()).unwrap_err();
    assert!(err.to_string().contains("3 columns"), "{err}");
}
