//! The synthetic twin end to end: determinism, revisit consistency, ground truth,
//! realism bounds and the command line, on the real KITTI poses and scans in
//! `../shared/data/kitti`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use itdnet::lidar::pose;
use itdnet::sim::dynamic::Actors;
use itdnet::sim::routes::{self, Protocol};
use itdnet::sim::scanner::{Scanner, Sensor};
use itdnet::sim::{self, Options, Selection, WorldKind, realism, writer};

/// Integration tests run in the package root, where the library's default resolves.
fn kitti() -> PathBuf {
    sim::default_kitti_dir()
}

fn tiny(world: WorldKind, out: &Path, seed: u64) -> Options {
    Options {
        world,
        sequences: vec!["07".into()],
        kitti: kitti(),
        out: out.to_owned(),
        selection: Selection::default(),
        seed,
        sensor: Sensor::from(world.default_sensor()),
    }
    .tiny()
}

/// Every file under `dir`, by relative path.
fn files(dir: &Path) -> HashMap<PathBuf, Vec<u8>> {
    let mut out = HashMap::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else {
                let bytes = std::fs::read(&path).unwrap();
                out.insert(path.strip_prefix(dir).unwrap().to_owned(), bytes);
            }
        }
    }
    out
}

#[test]
fn same_seed_writes_byte_identical_datasets_and_another_seed_another_world() {
    let dirs: Vec<_> = (0..3).map(|_| tempfile::tempdir().unwrap()).collect();
    for (dir, seed) in dirs.iter().zip([5, 5, 6]) {
        let summary = sim::simulate(&tiny(WorldKind::Kitti, dir.path(), seed), &|_| {}).unwrap();
        assert_eq!(summary.scans, 5);
    }
    let (a, b, c) = (
        files(dirs[0].path()),
        files(dirs[1].path()),
        files(dirs[2].path()),
    );
    assert_eq!(
        a.len(),
        5 + 3 + 2 + 1,
        "5 scans, poses/calib/times, 2 gt files, the record"
    );
    assert!(a == b, "same seed, same bytes");
    let scan = Path::new("sequences/07/velodyne/000002.bin");
    assert_ne!(a[scan], c[scan], "another seed, another world");
    assert_eq!(
        a[Path::new("sequences/07/poses.txt")],
        c[Path::new("sequences/07/poses.txt")]
    );
}

#[test]
fn static_points_of_two_visits_agree_within_range_noise() {
    let route = routes::kitti(&kitti(), "00").unwrap();
    let world = sim::world(0, &route);
    let scanner = Scanner::new(Sensor {
        columns: 512,
        ..Sensor::hdl64()
    })
    .unwrap();
    let first = &route.runs[0];
    // The same place ten days later: other parked cars, other people, other noise.
    let mut later = first.clone();
    later.start += 10.0 * 86_400.0;
    later.name = "later".into();
    let frame = 1200;
    let visits = [first, &later]
        .map(|run| sim::render(&scanner, &world, &Actors::new(&world, run), run, frame));
    let solid_static = |l: itdnet::sim::scene::Label| {
        use itdnet::sim::scene::Label::*;
        !l.is_dynamic() && !matches!(l, Vegetation | Fence)
    };
    let ranges = |k: usize| -> HashMap<u32, f32> {
        let scan = &visits[k];
        (0..scan.rays.len())
            .filter(|&i| solid_static(scan.labels[i]))
            .map(|i| (scan.rays[i], scan.cloud.points[i].range()))
            .collect()
    };
    let (a, b) = (ranges(0), ranges(1));
    let shared: Vec<(f32, f32)> = a
        .iter()
        .filter_map(|(ray, ra)| b.get(ray).map(|rb| (*ra, *rb)))
        .collect();
    // Other parked cars hide part of the street in one visit or the other.
    assert!(
        shared.len() > a.len() / 2,
        "{} of {} static rays shared",
        shared.len(),
        a.len()
    );
    let sigma = scanner.sensor().range_sigma as f32;
    let close = shared
        .iter()
        .filter(|(ra, rb)| (ra - rb).abs() < 5.0 * sigma)
        .count();
    assert!(
        close as f64 >= 0.995 * shared.len() as f64,
        "{close} of {} within 5 sigma",
        shared.len()
    );
    let dynamic = |k: usize| visits[k].labels.iter().filter(|l| l.is_dynamic()).count();
    assert!(
        dynamic(0) > 0 && dynamic(0) != dynamic(1),
        "the visits meet other cars and people"
    );
}

#[test]
fn a_revisit_of_kitti_00_meets_the_same_static_objects() {
    let route = routes::kitti(&kitti(), "00").unwrap();
    let world = sim::world(0, &route);
    let poses = &route.runs[0].poses;
    let positions: Vec<_> = poses.iter().map(pose::translation).collect();
    let positives = pose::positives(&positions, 5.0, 50);
    let query = positives.iter().position(|p| !p.is_empty()).unwrap();
    let (a, b) = (
        pose::translation(&poses[query]),
        pose::translation(&poses[positives[query][0]]),
    );
    assert!(
        query > positives[query][0] + 1000,
        "a revisit minutes later"
    );
    let mid = (a + b) / 2.0;
    let near = |centre| {
        let mut objects = Vec::new();
        world.static_objects(&centre, 80.0, &mut objects);
        objects.retain(|o| (o.shape.bounds().min.xy() - mid.xy()).norm() < 30.0);
        objects
    };
    let (seen_then, seen_now) = (near(b), near(a));
    assert!(seen_then.len() > 20, "{} objects", seen_then.len());
    assert_eq!(seen_then, seen_now);
}

/// The protocol measures between the camera positions of `poses.txt`, as the published
/// counts do: 805 revisits of 00 and 121 of 07 at 5 m, skip 50.
#[test]
fn kitti_ground_truth_equals_the_one_of_the_real_poses() {
    for (seq, expected) in [("00", 805), ("07", 121)] {
        let route = routes::kitti(&kitti(), seq).unwrap();
        let run = &route.runs[0];
        let frames: Vec<usize> = (0..run.poses.len()).collect();
        let dir = tempfile::tempdir().unwrap();
        writer::write_sequence_files(dir.path(), run, &frames).unwrap();
        let written =
            pose::read_kitti_protocol_positions(&writer::sequence_dir(dir.path(), seq)).unwrap();
        let real =
            pose::read_kitti_protocol_positions(&kitti().join("sequences").join(seq)).unwrap();
        assert_eq!(
            pose::revisits(&written, 5.0, 50),
            pose::revisits(&real, 5.0, 50)
        );
        assert_eq!(pose::revisits(&written, 5.0, 50).len(), expected);
        let positives = writer::positives(route.protocol, &route.runs, &[frames], 0, 1).unwrap();
        assert_eq!(positives, pose::positives(&real, 5.0, 50));
        let sequence = writer::sequence_dir(dir.path(), seq);
        pose::write_ground_truth(&sequence, 5.0, &positives).unwrap();
        let gt = sequence.join("gt");
        assert_eq!(
            pose::read_positives(&gt.join("positives_5m.txt")).unwrap(),
            positives
        );
        let revisits = std::fs::read_to_string(gt.join("revisits_5m.txt")).unwrap();
        assert_eq!(revisits.lines().count(), expected);
    }
}

#[test]
fn strided_ground_truth_skips_the_same_time_span() {
    let route = routes::kitti(&kitti(), "07").unwrap();
    let frames: Vec<usize> = (0..route.runs[0].poses.len()).step_by(5).collect();
    let positives = writer::positives(
        route.protocol,
        &route.runs,
        std::slice::from_ref(&frames),
        0,
        5,
    )
    .unwrap();
    for (i, p) in positives.iter().enumerate() {
        assert!(
            p.iter().all(|&j| frames[i] - frames[j] > 50),
            "frame {i}: {p:?}"
        );
    }
    assert!(positives.iter().filter(|p| !p.is_empty()).count() > 15);
    assert_eq!(
        route.protocol,
        Protocol::Revisits {
            radius: 5.0,
            skip: 50
        }
    );
}

#[test]
fn twin_scans_keep_the_realism_bounds() {
    let pairs = realism::compare(&realism::read_real(&kitti()).unwrap(), 0).unwrap();
    assert_eq!(pairs.len(), 4);
    for p in &pairs {
        assert!(
            p.within_bounds(),
            "{}: points {:+.1} %, valid pixels {:+.1} points",
            p.name,
            100.0 * p.points_error(),
            100.0 * p.valid_error()
        );
    }
}

#[test]
fn the_record_keeps_every_simulation_into_a_folder_and_ends_complete() {
    let dir = tempfile::tempdir().unwrap();
    for sequence in ["07", "00"] {
        let options = Options {
            sequences: vec![sequence.into()],
            ..tiny(WorldKind::Kitti, dir.path(), 0)
        };
        sim::simulate(&options, &|_| {}).unwrap();
    }
    let record = std::fs::read_to_string(dir.path().join(sim::SIMULATION_RECORD)).unwrap();
    assert!(record.contains("sequence 07 = 5 of"), "{record}");
    assert!(record.contains("sequence 00 = 5 of"), "{record}");
    assert_eq!(record.matches("complete = 5 scans").count(), 2, "{record}");
    assert_eq!(record.lines().last(), Some("complete = 5 scans"));
}

fn itdnet(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_itdnet"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn tiny_cli_runs_write_every_world_in_kitti_layout() {
    let dir = tempfile::tempdir().unwrap();
    let kitti = kitti();
    for (world, sequences) in [
        ("kitti", vec!["07"]),
        ("apollo", vec!["00", "01"]),
        ("boreas", vec!["00", "01", "02"]),
    ] {
        let out = dir.path().join(world);
        let mut args = vec![
            "simulate",
            "--world",
            world,
            "--tiny",
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend(["--kitti", kitti.to_str().unwrap()]);
        if world == "kitti" {
            args.extend(["--seq", "07"]);
        }
        let output = itdnet(&args);
        assert!(
            output.status.success(),
            "{world}: {}",
            String::from_utf8_lossy(&output.stderr)
        );
        for seq in sequences {
            let dir = writer::sequence_dir(&out, seq);
            assert_eq!(
                std::fs::read_dir(dir.join("velodyne")).unwrap().count(),
                5,
                "{world} {seq}"
            );
            let poses = pose::read_kitti_sequence(&dir).unwrap();
            assert_eq!(poses.len(), 5);
            let times = std::fs::read_to_string(dir.join("times.txt")).unwrap();
            assert_eq!(times.lines().count(), 5);
        }
    }
    assert!(
        dir.path()
            .join("boreas/sequences/02/gt/positives_15m.txt")
            .exists()
    );
    assert!(
        dir.path()
            .join("apollo/sequences/01/gt/revisits_5m.txt")
            .exists()
    );
}

#[test]
fn ouster_preset_writes_its_intensity_scale() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    let output = itdnet(&[
        "simulate", "--seq", "07", "--tiny", "--sensor", "os1-64", "--out", out,
    ]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let scan = writer::sequence_dir(dir.path(), "07").join("velodyne/000000.bin");
    let cloud = itdnet::lidar::points::read(
        &scan,
        itdnet::lidar::points::Format::KittiBin,
        Default::default(),
    )
    .unwrap();
    let brightest = cloud.points.iter().map(|p| p.intensity).fold(0.0, f32::max);
    assert!((2.0..=255.0).contains(&brightest), "{brightest}");
    // 64 beams over +-16.6 deg: returns well above the HDL-64E's +2 deg.
    assert!(
        cloud
            .points
            .iter()
            .any(|p| p.z > 0.2 * (p.x * p.x + p.y * p.y).sqrt())
    );
}

#[test]
fn simulate_refuses_to_render_over_a_real_dataset_and_leaves_it_as_it_was() {
    // The real material of 00, copied: --out the same folder the twin is built from.
    let dir = tempfile::tempdir().unwrap();
    let (from, to) = (
        kitti().join("sequences/00"),
        dir.path().join("sequences/00"),
    );
    std::fs::create_dir_all(to.join("velodyne")).unwrap();
    for file in ["poses.txt", "calib.txt", "times.txt", "velodyne/000000.bin"] {
        std::fs::copy(from.join(file), to.join(file)).unwrap();
    }
    let folder = dir.path().to_str().unwrap();
    let output = itdnet(&[
        "simulate", "--seq", "00", "--tiny", "--kitti", folder, "--out", folder,
    ]);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("holds scans that no simulation wrote"),
        "{stderr}"
    );
    for file in ["poses.txt", "velodyne/000000.bin"] {
        assert_eq!(
            std::fs::read(to.join(file)).unwrap(),
            std::fs::read(from.join(file)).unwrap()
        );
    }
    assert!(!dir.path().join("simulation.txt").exists());
    // Nor beside it: the record of another sequence's simulation would seem to vouch for 00.
    let real = kitti();
    let output = itdnet(&[
        "simulate",
        "--seq",
        "07",
        "--tiny",
        "--kitti",
        real.to_str().unwrap(),
        "--out",
        folder,
    ]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        !output.status.success() && stderr.contains("does not name sequence 00"),
        "{stderr}"
    );
    assert!(!dir.path().join("simulation.txt").exists());
}

#[test]
fn a_twin_of_an_older_itdnet_is_rendered_again() {
    // Its record named only the last simulation's sequences and had no `complete` line.
    let dir = tempfile::tempdir().unwrap();
    let velodyne = dir.path().join("sequences/07/velodyne");
    std::fs::create_dir_all(&velodyne).unwrap();
    std::fs::write(velodyne.join("000000.bin"), [0u8; 16]).unwrap();
    std::fs::write(
        dir.path().join("simulation.txt"),
        "world = kitti\nsequence 03 = 5 of 801 frames, protocol Revisits\n",
    )
    .unwrap();
    let folder = dir.path().to_str().unwrap();
    let output = itdnet(&["simulate", "--seq", "07", "--tiny", "--out", folder]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
}

#[test]
fn bad_arguments_are_refused_with_a_message() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    let cases = [
        (
            vec!["simulate", "--seq", "07", "--stride", "0", "--out", out],
            "stride",
        ),
        (
            vec![
                "simulate", "--seq", "07", "--frames", "5000..", "--out", out,
            ],
            "select nothing",
        ),
        (
            vec!["simulate", "--seq", "07", "--sensor", "vlp32", "--out", out],
            "unknown sensor",
        ),
        (
            vec![
                "simulate",
                "--seq",
                "99",
                "--out",
                out,
                "--kitti",
                "/nonexistent",
            ],
            "nonexistent",
        ),
        (
            vec!["simulate", "--world", "apollo", "--seq", "07", "--out", out],
            "kitti only",
        ),
        (
            vec![
                "simulate", "--seq", "07", "--tiny", "--stride", "2", "--out", out,
            ],
            "cannot be used with",
        ),
        (
            vec![
                "simulate",
                "--seq",
                "07",
                "--columns",
                "100000000",
                "--out",
                out,
            ],
            "8 to 8192 columns",
        ),
    ];
    for (args, message) in cases {
        let output = itdnet(&args);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(
            !output.status.success() && stderr.contains(message),
            "{args:?}: {stderr}"
        );
    }
}
