//! Scan formats as well-known libraries write them: NumPy's `.npy` (float64, numpy's
//! default, and float32; extra columns), plyfile's PLY (binary either way, ASCII, with a
//! mesh's faces after the vertices), pypcd4's PCD (ascii, binary, binary_compressed) and
//! rosbags' PointCloud2 (CDR, as a ROS 2 bag stores it), read by the library as the KITTI
//! scan they came from, answered so by the CLI and the service, and another format's file
//! given as raw records refused, naming it.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use itdnet::lidar::points::{self, Format, Limits, PointCloud, PointsError};

/// The real scan `00/000000.bin` saved by numpy as `dtype`, with `columns` columns (a
/// fifth is a ring number); its path.
fn numpy_scan(dir: &Path, dtype: &str, columns: usize) -> PathBuf {
    let script = "a = a.astype(sys.argv[3])\n\
        if int(sys.argv[4]) > 4: a = np.hstack([a, np.arange(len(a))[:, None] % 64])\n\
        np.save(sys.argv[2], a.astype(sys.argv[3]))";
    let name = format!("scan-{dtype}-{columns}.npy");
    written_by(dir, &name, script, &[dtype, &columns.to_string()])
}

/// The real scan `00/000000.bin` written by a Python `script` that gets the KITTI path and
/// the output path as `sys.argv[1:3]`, then `args`.
fn written_by(dir: &Path, name: &str, script: &str, args: &[&str]) -> PathBuf {
    let (_, _, bin) = common::real_scans().remove(0);
    let out = dir.join(name);
    let status = Command::new(common::python())
        .arg("-c")
        .arg(format!(
            "import sys, numpy as np\n\
             a = np.fromfile(sys.argv[1], dtype='<f4').reshape(-1, 4)\n{script}"
        ))
        .arg(&bin)
        .arg(&out)
        .args(args)
        .status()
        .expect("run .venv/bin/python (make venv)");
    assert!(status.success(), "{name} could not be written");
    out
}

/// The real scan `00/000000.bin`, as the library reads it.
fn first_real_scan() -> PointCloud {
    let (_, _, bin) = common::real_scans().remove(0);
    points::read(&bin, Format::KittiBin, Limits::default()).unwrap()
}

/// The scan at `path`, read by the format its name implies.
fn read_by_name(path: &Path) -> PointCloud {
    points::read(path, Format::from_path(path), Limits::default()).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn plyfile_writes_ply_that_reads_as_the_scan_it_holds_in_every_encoding() {
    let dir = tempfile::tempdir().unwrap();
    let kitti = first_real_scan();
    // A vertex element as drivers write it (float coordinates, a float intensity, a ring
    // number), then a face element, which a cloud does not use.
    let script = "from plyfile import PlyData, PlyElement\n\
        v = np.empty(len(a), dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4'), ('ring', 'u1'), ('intensity', '<f4')])\n\
        v['x'], v['y'], v['z'], v['intensity'], v['ring'] = a[:, 0], a[:, 1], a[:, 2], a[:, 3], 7\n\
        f = np.array([([0, 1, 2],)], dtype=[('vertex_indices', 'i4', (3,))])\n\
        text, order = sys.argv[3] == 'ascii', {'ascii': '=', 'big': '>', 'little': '<'}[sys.argv[3]]\n\
        PlyData([PlyElement.describe(v, 'vertex'), PlyElement.describe(f, 'face')], text=text, byte_order=order).write(sys.argv[2])";
    for encoding in ["little", "big", "ascii"] {
        let path = written_by(dir.path(), &format!("{encoding}.ply"), script, &[encoding]);
        // plyfile's ascii prints each float32's exact decimal value: the same points.
        assert_eq!(read_by_name(&path), kitti, "{encoding}");
    }
    let err = points::read(
        &dir.path().join("big.ply"),
        Format::KittiBin,
        Limits::default(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("PLY"), "{err}");
}

#[test]
fn pypcd4_writes_pcd_that_reads_as_the_scan_it_holds_in_every_encoding() {
    let dir = tempfile::tempdir().unwrap();
    let kitti = first_real_scan();
    let script = "from pypcd4 import PointCloud, Encoding\n\
        PointCloud.from_xyzi_points(a).save(sys.argv[2], encoding=Encoding(sys.argv[3]))";
    for encoding in ["ascii", "binary", "binary_compressed"] {
        let path = written_by(dir.path(), &format!("{encoding}.pcd"), script, &[encoding]);
        let cloud = read_by_name(&path);
        if encoding == "ascii" {
            // pypcd4 writes ascii floats with 10 decimals, not bit for bit.
            assert_eq!(cloud.points.len(), kitti.points.len());
            let worst = cloud
                .points
                .iter()
                .zip(&kitti.points)
                .map(|(a, b)| (a.x - b.x).abs().max((a.intensity - b.intensity).abs()))
                .fold(0.0f32, f32::max);
            assert!(worst < 1e-4, "{worst}");
        } else {
            assert_eq!(cloud, kitti, "{encoding}");
        }
    }
}

#[test]
fn numpy_arrays_of_float64_and_float32_read_as_the_scan_they_hold() {
    let dir = tempfile::tempdir().unwrap();
    let kitti = first_real_scan();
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

/// The real scan `00/000000.bin` as rosbags serializes a PointCloud2 of it; its path.
fn rosbags_scan(dir: &Path) -> PathBuf {
    let path = dir.join("scan.cdr");
    std::fs::write(&path, common::pointcloud2_by_rosbags(&first_real_scan(), 1)).unwrap();
    path
}

#[test]
fn rosbags_writes_a_pointcloud2_that_reads_as_the_scan_it_holds_and_not_as_raw_records() {
    let dir = tempfile::tempdir().unwrap();
    let path = rosbags_scan(dir.path());
    assert_eq!(read_by_name(&path), first_real_scan());
    let err = points::read(&path, Format::KittiBin, Limits::default()).unwrap_err();
    assert!(err.to_string().contains("PointCloud2"), "{err}");
}

#[test]
fn files_the_libraries_wrote_are_answered_by_the_cli_and_the_service_and_refused_as_raw_records() {
    use common::service::{Request, Server, create_key};
    let dir = tempfile::tempdir().unwrap();
    let pcd = "from pypcd4 import PointCloud, Encoding\n\
        PointCloud.from_xyzi_points(a).save(sys.argv[2], encoding=Encoding.BINARY_COMPRESSED)";
    let ply = "from plyfile import PlyData, PlyElement\n\
        v = np.empty(len(a), dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4'), ('intensity', '<f4')])\n\
        v['x'], v['y'], v['z'], v['intensity'] = a[:, 0], a[:, 1], a[:, 2], a[:, 3]\n\
        PlyData([PlyElement.describe(v, 'vertex')]).write(sys.argv[2])";
    // (file, content type, the format a raw-records refusal names)
    let files = [
        (
            written_by(dir.path(), "scan.pcd", pcd, &[]),
            "application/x-pcd",
            "PCD",
        ),
        (
            written_by(dir.path(), "scan.ply", ply, &[]),
            "application/x-ply",
            "PLY",
        ),
        (
            numpy_scan(dir.path(), "float64", 4),
            "application/x-npy",
            "NumPy",
        ),
        (
            rosbags_scan(dir.path()),
            "application/x-ros2-pointcloud2",
            "PointCloud2",
        ),
    ];

    // The CLI: a map of the tiny KITTI folder, queried with each file.
    common::tiny_kitti(dir.path());
    let maps = dir.path().join("maps");
    common::map_build(dir.path(), &maps, &["--descriptor", "scancontext"]);
    for (file, _, _) in &files {
        let answer = common::query(&maps, file, &["--k", "1"]);
        assert_eq!(
            (
                answer["places"][0]["frame_id"].clone(),
                answer["match"].clone()
            ),
            (serde_json::json!("00/000000"), serde_json::json!(true)),
            "{}: {answer}",
            file.display()
        );
    }

    // The service: a map holding the KITTI scan, queried with each file by its content type,
    // and each file sent as raw records refused, naming what it is.
    let server = Server::start(&dir.path().join("data"), None, &[]);
    let key = create_key(&server.data, "formats", "write");
    let create = Request::new("POST", "/v1/maps").key(&key).body(
        "application/json",
        r#"{"id":"m","descriptor":"scancontext"}"#,
    );
    assert_eq!(server.call(create).status, 201);
    let (_, _, bin) = common::real_scans().remove(0);
    let upload = Request::new(
        "POST",
        "/v1/maps/m/scans?frame_id=k0&pose=1,0,0,0,0,1,0,0,0,0,1,0",
    )
    .key(&key)
    .body("application/octet-stream", std::fs::read(bin).unwrap());
    assert_eq!(server.call(upload).status, 200);
    for (file, content_type, named) in &files {
        let bytes = std::fs::read(file).unwrap();
        let query = |content_type: &str| {
            server.call(
                Request::new("POST", "/v1/maps/m/query?k=1")
                    .key(&key)
                    .body(content_type, bytes.clone()),
            )
        };
        let answer = query(content_type).json();
        assert_eq!(
            answer["places"][0]["frame_id"], "k0",
            "{content_type}: {answer}"
        );
        let refused = query("application/octet-stream");
        assert_eq!(refused.status, 400, "{}", refused.text());
        assert!(
            refused.text().contains(named),
            "{named}: {}",
            refused.text()
        );
    }
}
