//! `itdnet project` end to end: a picture for a real scan, a clear error and a non-zero
//! exit for a broken one or an output it cannot write.

mod common;

#[test]
fn project_writes_a_png_of_a_real_scan() {
    let dir = tempfile::tempdir().unwrap();
    let (_, _, scan) = &common::real_scans()[0];
    let out = dir.path().join("range.png");
    let status = common::itdnet()
        .arg("project")
        .arg(scan)
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&out).unwrap()));
    let info = decoder.read_info().unwrap().info().clone();
    assert_eq!((info.width, info.height), (1024, 512));
}

#[test]
fn project_writes_the_tensor_as_npy() {
    let dir = tempfile::tempdir().unwrap();
    let (_, _, scan) = &common::real_scans()[0];
    let out = dir.path().join("range.npy");
    let status = common::itdnet()
        .arg("project")
        .arg(scan)
        .arg("--out")
        .arg(&out)
        .args(["--sensor", "vls128"])
        .status()
        .unwrap();
    assert!(status.success());
    assert_eq!(itdnet::npy::read(&out).unwrap().shape, vec![2, 128, 2048]);
}

#[test]
fn project_refuses_to_write_over_its_own_scan() {
    let dir = tempfile::tempdir().unwrap();
    let (_, _, scan) = &common::real_scans()[0];
    let npy = dir.path().join("scan.npy");
    let cloud = itdnet::lidar::points::read(
        scan,
        itdnet::lidar::points::Format::KittiBin,
        itdnet::lidar::points::Limits::default(),
    )
    .unwrap();
    let rows: Vec<f32> = (cloud.points.iter())
        .flat_map(|p| [p.x, p.y, p.z, p.intensity])
        .collect();
    itdnet::npy::write(&npy, &[cloud.points.len(), 4], &rows).unwrap();
    let before = std::fs::read(&npy).unwrap();
    let output = common::itdnet()
        .arg("project")
        .arg(&npy)
        .arg("--out")
        .arg(&npy)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("is the scan itself"), "{stderr}");
    assert_eq!(std::fs::read(&npy).unwrap(), before);
}

#[test]
fn ground_truth_of_the_real_kitti_poses_has_the_published_revisit_counts_and_is_kept() {
    let dir = tempfile::tempdir().unwrap();
    let shared = common::shared().join("data/kitti/sequences");
    for seq in ["00", "07"] {
        std::fs::create_dir_all(dir.path().join("sequences").join(seq)).unwrap();
        let poses = dir.path().join("sequences").join(seq).join("poses.txt");
        std::fs::copy(shared.join(seq).join("poses.txt"), poses).unwrap();
    }
    let ground_truth = |sequences: &str| {
        let output = common::itdnet()
            .arg("ground-truth")
            .arg(dir.path())
            .arg("--seq")
            .args(sequences.split(' '))
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
        (output.status.success(), stderr)
    };
    let (written, stderr) = ground_truth("00,07");
    assert!(written, "{stderr}");
    // 805 revisits of 00 and 121 of 07 within 5 m, 50 frames excluded (the protocol's).
    for (seq, frames, revisits) in [("00", 4541, 805), ("07", 1101, 121)] {
        let gt = dir.path().join("sequences").join(seq).join("gt");
        let read = |name: &str| std::fs::read_to_string(gt.join(name)).unwrap();
        assert_eq!(read("positives_5m.txt").lines().count(), frames, "{seq}");
        let listed: Vec<usize> = (read("revisits_5m.txt").lines())
            .map(|l| l.parse().unwrap())
            .collect();
        assert_eq!(listed.len(), revisits, "{seq}");
        let positives = read("positives_5m.txt");
        let first: Vec<usize> = (positives.lines().nth(listed[0]).unwrap())
            .split_whitespace()
            .map(|v| v.parse().unwrap())
            .collect();
        assert!(
            !first.is_empty() && first.iter().all(|&j| j + 50 < listed[0]),
            "{first:?}"
        );
    }
    let (written, stderr) = ground_truth("07");
    assert!(
        !written && stderr.contains("already has its ground truth"),
        "a sequence's ground truth is kept: {stderr}"
    );
    let (written, stderr) = ground_truth("07 --force");
    assert!(written, "--force replaces it: {stderr}");
    let (written, stderr) = ground_truth("05");
    assert!(!written && stderr.contains("sequence 05"), "{stderr}");
    // One sequence refused: none is written.
    let gt_00 = dir.path().join("sequences/00/gt");
    std::fs::remove_dir_all(&gt_00).unwrap();
    let (written, stderr) = ground_truth("00,05");
    assert!(
        !written && stderr.contains("nothing was written"),
        "{stderr}"
    );
    assert!(!gt_00.exists(), "00 was not written");
    // A blank line amid the poses would shift every later frame's row: refused, naming it.
    let poses = dir.path().join("sequences/00/poses.txt");
    let text = std::fs::read_to_string(&poses).unwrap();
    let (first, rest) = text.split_once('\n').unwrap();
    std::fs::write(&poses, format!("{first}\n\n{rest}")).unwrap();
    let (written, stderr) = ground_truth("00");
    assert!(!written && stderr.contains("line 2"), "{stderr}");
}

#[test]
fn an_io_failure_names_the_file_and_says_its_cause_once() {
    let dir = tempfile::tempdir().unwrap();
    let (_, _, scan) = &common::real_scans()[0];
    let out = dir.path().join("no/such/folder/range.npy");
    let output = common::itdnet()
        .arg("project")
        .arg(scan)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    let cause = "No such file or directory";
    assert!(
        stderr.contains(&format!("itdnet project: {}: ", out.display())),
        "{stderr}"
    );
    assert_eq!(stderr.matches(cause).count(), 1, "{stderr}");
}

fn refused(bytes: &[u8], expected: &str) {
    let dir = tempfile::tempdir().unwrap();
    let scan = dir.path().join("broken.bin");
    std::fs::write(&scan, bytes).unwrap();
    let output = common::itdnet()
        .arg("project")
        .arg(&scan)
        .arg("--out")
        .arg(dir.path().join("x.png"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains(expected) && stderr.contains("broken.bin"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(!dir.path().join("x.png").exists());
}

#[test]
fn truncated_scan_is_refused_clearly() {
    let (_, _, scan) = &common::real_scans()[0];
    let bytes = std::fs::read(scan).unwrap();
    refused(
        &bytes[..1001],
        "1001 bytes is not a whole number of 16-byte records",
    );
}

#[test]
fn nan_filled_scan_is_refused_clearly() {
    let bytes: Vec<u8> = std::iter::repeat_n(f32::NAN.to_le_bytes(), 400)
        .flatten()
        .collect();
    refused(
        &bytes,
        "every one of its 100 points has a NaN or infinite value",
    );
}

#[test]
fn unknown_sensor_is_refused_clearly() {
    let (_, _, scan) = &common::real_scans()[0];
    let output = common::itdnet()
        .arg("project")
        .arg(scan)
        .args(["--out", "x.png", "--sensor", "vlp32"])
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&output.stderr).contains("unknown sensor 'vlp32'"));
}

/// `itdnet serve --help`'s options that read an environment variable: (flag, variable, default).
fn serve_options() -> Vec<(String, String, String)> {
    let out = common::itdnet().args(["serve", "--help"]).output().unwrap();
    let help = String::from_utf8(out.stdout).unwrap();
    let mut options = Vec::new();
    let mut flag = None;
    for line in help.lines().map(str::trim) {
        if let Some(rest) = line.strip_prefix("--") {
            flag = rest.split_whitespace().next().map(|f| format!("--{f}"));
        } else if let (Some(f), Some((_, env))) = (&flag, line.split_once("[env: ")) {
            let variable = env.split('=').next().unwrap().to_owned();
            let default = line
                .split_once("[default: ")
                .map_or("", |(_, d)| d.trim_end_matches(']'));
            options.push((f.clone(), variable, default.to_owned()));
        }
    }
    options
}

#[test]
fn every_serve_option_is_in_the_configuration_table_with_its_variable_and_default() {
    let docs = std::fs::read_to_string(common::root().join("docs/service.md")).unwrap();
    let options = serve_options();
    assert!(options.len() > 20, "{options:?}");
    for (flag, variable, default) in options {
        let row = format!("| `{flag}` | `{variable}` | {default} |");
        assert!(docs.contains(&row), "docs/service.md has no row '{row}'");
    }
}

#[test]
fn serve_reads_its_options_from_the_environment() {
    let dir = tempfile::tempdir().unwrap();
    let refused = common::itdnet()
        .args(["serve", "--no-models"])
        .env("ITDNET_DATA", dir.path())
        .env("ITDNET_MAX_BATCH", "eight")
        .output()
        .unwrap();
    assert!(!refused.status.success());
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(
        stderr.contains("'eight'") && stderr.contains("--max-batch"),
        "{stderr}"
    );

    let mut server = common::itdnet()
        .arg("serve")
        .env("ITDNET_ADDR", "127.0.0.1:0")
        .env("ITDNET_DATA", dir.path().join("data"))
        // A switch reads 1 / yes / on as true, and wins over a --models the environment
        // sets (as the image's does).
        .env("ITDNET_NO_MODELS", "1")
        .env("ITDNET_MODELS", dir.path().join("no-such-graphs"))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(server.stdout.take().unwrap()),
        &mut line,
    )
    .unwrap();
    // The data folder is made by the loading that follows the listening line.
    let data = dir.path().join("data");
    for _ in 0..100 {
        if data.join("maps").is_dir() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    server.kill().unwrap();
    server.wait().unwrap();
    assert!(
        line.starts_with("listening on http://127.0.0.1:"),
        "{line:?}"
    );
    assert!(data.join("maps").is_dir());
}
