//! Helpers shared by the integration tests: where the shared data and the Python
//! environment are; [`service`] for the tests of the HTTP service.

#![allow(dead_code)] // each test binary uses a different subset

pub mod service;

use std::path::PathBuf;

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `../shared` beside the repository, or `ITDNET_SHARED`.
pub fn shared() -> PathBuf {
    std::env::var_os("ITDNET_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("../shared"))
}

/// The real KITTI scans shipped in `../shared/data/kitti`: (sequence, frame, path).
pub fn real_scans() -> Vec<(String, String, PathBuf)> {
    let mut scans = Vec::new();
    let sequences = shared().join("data/kitti/sequences");
    for seq in std::fs::read_dir(&sequences).expect("../shared/data/kitti/sequences") {
        let seq = seq.unwrap().path();
        let Ok(frames) = std::fs::read_dir(seq.join("velodyne")) else {
            continue;
        };
        for frame in frames {
            let path = frame.unwrap().path();
            let name = |p: &std::path::Path| p.file_stem().unwrap().to_string_lossy().into_owned();
            scans.push((name(&seq), name(&path), path));
        }
    }
    scans.sort();
    scans
}

/// The project's Python interpreter.
pub fn python() -> PathBuf {
    root().join(".venv/bin/python")
}

/// `n` pseudo-random L2-normalised vectors of `dim` values, row-major, the same for the
/// same seed (splitmix64, no dependency).
pub fn unit_vectors(n: usize, dim: usize, seed: u64) -> Vec<f32> {
    let mut state = seed;
    let mut next = || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32 - 0.5
    };
    let mut out: Vec<f32> = (0..n * dim).map(|_| next()).collect();
    for v in out.chunks_exact_mut(dim) {
        let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.iter_mut().for_each(|x| *x /= norm);
    }
    out
}

/// The `itdnet` binary of this build.
pub fn itdnet() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_itdnet"))
}

/// The largest absolute difference over the common prefix of the two slices.
pub fn max_abs_difference(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// Map scan `i` of sequence "00" (frame id, frame and timestamp `i`, an identity-free
/// zero pose) with its index key and, for an exact comparison, its descriptor.
pub fn numbered_scan(i: usize, key: Vec<f32>, descriptor: Option<Vec<f32>>) -> itdnet::map::Scan {
    itdnet::map::Scan {
        place: itdnet::map::Place {
            frame_id: format!("{i}"),
            sequence: "00".into(),
            frame: i as u32,
            timestamp: i as f64,
            pose: [0.0; 16],
        },
        key,
        descriptor,
        cloud: None,
    }
}

/// A copy of the export in `models` whose manifest carries a fused threshold
/// (`fusion_threshold`, as scripts/calibrate_fusion.py writes it) at precision 0.95.
pub fn with_fusion_threshold(models: &std::path::Path, threshold: f64) -> tempfile::TempDir {
    let copy = tempfile::tempdir().unwrap();
    for entry in std::fs::read_dir(models).unwrap() {
        let path = entry.unwrap().path();
        std::fs::copy(&path, copy.path().join(path.file_name().unwrap())).unwrap();
    }
    let path = copy.path().join("manifest.json");
    let mut manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    manifest["fusion_threshold"] = threshold.into();
    manifest["fusion_precision"] = 0.95.into();
    std::fs::write(&path, manifest.to_string()).unwrap();
    copy
}

/// A cloud's values, x y z intensity a point.
pub fn xyzi(cloud: &itdnet::lidar::points::PointCloud) -> Vec<f32> {
    cloud
        .points
        .iter()
        .flat_map(|p| [p.x, p.y, p.z, p.intensity])
        .collect()
}

/// A cloud as a Boreas lidar .bin: x y z intensity, then the laser and the time of each
/// return (made up: the reader drops them).
pub fn boreas(cloud: &itdnet::lidar::points::PointCloud) -> Vec<u8> {
    (cloud.points.iter().enumerate())
        .flat_map(|(i, p)| {
            let (laser, time) = ((i % 128) as f32, 1e-5 * i as f32);
            [p.x, p.y, p.z, p.intensity, laser, time]
        })
        .flat_map(f32::to_le_bytes)
        .collect()
}

/// A command's standard output; its standard error when it fails.
pub fn run_ok(command: &mut std::process::Command) -> String {
    let output = command.output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    String::from_utf8(output.stdout).unwrap()
}

/// `itdnet map build --seq 00` of the KITTI folder `dataset` into the map directory `maps`,
/// with `args` besides: its JSON report.
pub fn map_build(
    dataset: &std::path::Path,
    maps: &std::path::Path,
    args: &[&str],
) -> serde_json::Value {
    let out = run_ok(
        itdnet()
            .args(["map", "build", "--seq", "00"])
            .args(args)
            .arg("--dataset")
            .arg(dataset)
            .arg("--out")
            .arg(maps),
    );
    serde_json::from_str(&out).unwrap()
}

/// `itdnet query --map MAPS SCAN` with `args` besides: its JSON answer.
pub fn query(maps: &std::path::Path, scan: &std::path::Path, args: &[&str]) -> serde_json::Value {
    let out = run_ok(
        itdnet()
            .arg("query")
            .arg("--map")
            .arg(maps)
            .arg(scan)
            .args(args),
    );
    serde_json::from_str(&out).unwrap()
}

/// `cloud` as rosbags serializes a `sensor_msgs/msg/PointCloud2` of it, in CDR as a ROS 2
/// bag stores it: 20-byte points of x, y, z float32, a ring uint16 and the intensity
/// float32 at byte 16, in `rows` rows.
pub fn pointcloud2_by_rosbags(cloud: &itdnet::lidar::points::PointCloud, rows: usize) -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let (input, output) = (dir.path().join("points.bin"), dir.path().join("cloud.cdr"));
    std::fs::write(&input, itdnet::lidar::points::encode_kitti(cloud)).unwrap();
    let script = "import sys, numpy as np\n\
        from rosbags.typesys import Stores, get_typestore\n\
        t = get_typestore(Stores.ROS2_HUMBLE)\n\
        a = np.fromfile(sys.argv[1], dtype='<f4').reshape(-1, 4)\n\
        rows = int(sys.argv[3])\n\
        r = np.zeros((len(a), 20), dtype=np.uint8)\n\
        r[:, 0:12] = a[:, :3].view(np.uint8).reshape(-1, 12)\n\
        r[:, 12:14] = (np.arange(len(a)) % 64).astype('<u2').view(np.uint8).reshape(-1, 2)\n\
        r[:, 16:20] = a[:, 3:4].view(np.uint8).reshape(-1, 4)\n\
        f = t.types['sensor_msgs/msg/PointField']\n\
        fields = [f('x', 0, 7, 1), f('y', 4, 7, 1), f('z', 8, 7, 1), f('ring', 12, 4, 1), f('intensity', 16, 7, 1)]\n\
        header = t.types['std_msgs/msg/Header'](stamp=t.types['builtin_interfaces/msg/Time'](sec=1, nanosec=2), frame_id='velodyne')\n\
        width = len(a) // rows\n\
        m = t.types['sensor_msgs/msg/PointCloud2'](header=header, height=rows, width=width, fields=fields, is_bigendian=False, point_step=20, row_step=20 * width, data=r.ravel(), is_dense=False)\n\
        open(sys.argv[2], 'wb').write(t.serialize_cdr(m, m.__msgtype__))";
    let status = std::process::Command::new(python())
        .arg("-c")
        .arg(script)
        .arg(&input)
        .arg(&output)
        .arg(rows.to_string())
        .status()
        .expect("run .venv/bin/python (make venv, make client for rosbags)");
    assert!(
        status.success(),
        "rosbags could not serialize the PointCloud2"
    );
    std::fs::read(output).unwrap()
}

/// `root/sequences/00` with the two real scans of sequence 00 (frames 0 and 5) and its real
/// poses: the smallest KITTI-layout dataset.
pub fn tiny_kitti(root: &std::path::Path) {
    let from = shared().join("data/kitti/sequences/00");
    let to = root.join("sequences/00");
    std::fs::create_dir_all(to.join("velodyne")).unwrap();
    for file in ["poses.txt", "calib.txt", "times.txt"] {
        std::fs::copy(from.join(file), to.join(file)).unwrap();
    }
    for scan in ["000000.bin", "000005.bin"] {
        std::fs::copy(
            from.join("velodyne").join(scan),
            to.join("velodyne").join(scan),
        )
        .unwrap();
    }
}
