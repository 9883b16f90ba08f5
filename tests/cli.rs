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
        .args(["--out", "x.png", "--sensor", "hdl32"])
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&output.stderr).contains("unknown sensor 'hdl32'"));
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
        .env("ITDNET_NO_MODELS", "true")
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
