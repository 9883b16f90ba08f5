//! The chaos suite (issue 14): every fault the service was once found failing under,
//! re-run against the real `itdnet serve` binary on loopback, each with the outcome it
//! must have now. Slow bodies and slowloris beside real queries (open loop, from
//! `itdnet-loadgen`), a descriptor limit of 128, SIGTERM with half-sent requests open, a
//! terabyte `Content-Length`, overload, the key file removed or emptied, a lost store, a
//! damaged page, a row changed in place, a full disk, kill -9 under upload load, and the
//! small ones (the Bearer scheme's case, ids that are not UTF-8, file modes).
//!
//! `cargo test --test chaos` runs the short form (part of `make test`);
//! `ITDNET_CHAOS=long` the long form: 80 slow bodies and 200 slowloris at once at the
//! default limits, 20 kill -9 cycles (benches/chaos.sh, figures in BENCHMARKS.md).
//! Figures are printed as `chaos: {json}` lines.

mod common;

use std::io::{BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::process::Command;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::service::{self, Request, Server, create_key, pose, scan};
use serde_json::json;

const OCTET: &str = "application/octet-stream";
const JSON: &str = "application/json";

/// How hard and how long each scenario pushes.
struct Form {
    slow_bodies: usize,
    slowloris: usize,
    /// The server's --header-timeout-s, --body-grace-s and --grace-s; `None`: its defaults.
    timeouts: Option<[&'static str; 6]>,
    /// Legitimate queries per second, and for how long.
    rate: f64,
    seconds: f64,
    kill_cycles: usize,
}

fn form() -> Form {
    match std::env::var("ITDNET_CHAOS").as_deref() {
        Ok("long") => Form {
            slow_bodies: 80,
            slowloris: 200,
            timeouts: None,
            rate: 20.0,
            seconds: 30.0,
            kill_cycles: 20,
        },
        _ => Form {
            slow_bodies: 20,
            slowloris: 50,
            timeouts: Some([
                "--header-timeout-s",
                "2",
                "--body-grace-s",
                "1",
                "--grace-s",
                "3",
            ]),
            rate: 10.0,
            seconds: 4.0,
            kill_cycles: 3,
        },
    }
}

/// Prints a figure for benches/chaos.sh and the log of the run.
fn figure(what: &str, value: serde_json::Value) {
    println!("chaos: {}", json!({"scenario": what, "figures": value}));
}

fn create_map(server: &Server, key: &str, id: &str) {
    let r = server.call(Request::new("POST", "/v1/maps").key(key).body(
        JSON,
        json!({"id": id, "descriptor": "scancontext"}).to_string(),
    ));
    assert_eq!(r.status, 201, "{}", r.text());
}

fn upload_place(addr: SocketAddr, key: &str, place: u64) -> std::io::Result<service::Response> {
    let path = format!(
        "/v1/maps/m/scans?frame_id=p{place}&pose={}",
        pose(place as f64)
    );
    service::send(
        addr,
        &Request::new("POST", &path)
            .key(key)
            .body(OCTET, scan(place)),
    )
}

fn map_scans(server: &Server, key: &str) -> u64 {
    let r = server.call(Request::new("GET", "/v1/maps/m").key(key));
    assert_eq!(r.status, 200, "{}", r.text());
    r.json()["scans"].as_u64().unwrap()
}

/// Clients that misbehave on their own threads until dropped, each reconnecting when the
/// server closes it, so that `count` of them are at the server all the time.
struct Attack {
    stop: Arc<AtomicBool>,
    /// Connections the server closed.
    closed: Arc<AtomicUsize>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Attack {
    /// `slowloris`: a request's headers, one short line every second, never the end.
    /// Otherwise a slow body: complete headers for a 100 kB query, then 1 kB every 2 s.
    fn start(addr: SocketAddr, key: &str, count: usize, slowloris: bool) -> Attack {
        let stop = Arc::new(AtomicBool::new(false));
        let closed = Arc::new(AtomicUsize::new(0));
        let threads = (0..count)
            .map(|i| {
                let (stop, closed, key) = (stop.clone(), closed.clone(), key.to_owned());
                std::thread::spawn(move || {
                    while !stop.load(Ordering::Relaxed) {
                        let Ok(mut stream) = TcpStream::connect(addr) else {
                            std::thread::sleep(Duration::from_millis(100));
                            continue;
                        };
                        let head = if slowloris {
                            "POST /v1/maps/m/query HTTP/1.1\r\nhost: slow\r\n".to_owned()
                        } else {
                            format!(
                                "POST /v1/maps/m/query HTTP/1.1\r\nhost: slow\r\n\
                                 content-type: {OCTET}\r\nauthorization: Bearer {key}\r\n\
                                 content-length: 100000\r\n\r\n"
                            )
                        };
                        let mut sent = stream.write_all(head.as_bytes());
                        let mut n = 0;
                        while sent.is_ok() && !stop.load(Ordering::Relaxed) {
                            std::thread::sleep(Duration::from_millis(if slowloris {
                                1000
                            } else {
                                2000
                            }));
                            sent = if slowloris {
                                stream.write_all(format!("x-{i}-{n}: a\r\n").as_bytes())
                            } else {
                                stream.write_all(&[0; 1000])
                            };
                            n += 1;
                            // A closed connection shows as EOF or an error on a read.
                            stream.set_nonblocking(true).unwrap();
                            let mut probe = [0; 512];
                            match stream.read(&mut probe) {
                                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                                _ => sent = Err(std::io::Error::other("closed")),
                            }
                            stream.set_nonblocking(false).unwrap();
                        }
                        if sent.is_err() {
                            closed.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                })
            })
            .collect();
        Attack {
            stop,
            closed,
            threads,
        }
    }
}

impl Drop for Attack {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// `/healthz` three times; each answer's time.
fn health_times(server: &Server) -> Vec<Duration> {
    (0..3)
        .map(|_| {
            let started = Instant::now();
            let r = server.call(Request::new("GET", "/healthz"));
            assert_eq!(r.status, 200, "{}", r.text());
            started.elapsed()
        })
        .collect()
}

/// The server's open file descriptors.
fn open_fds(server: &Server) -> usize {
    std::fs::read_dir(format!("/proc/{}/fd", server.pid()))
        .map(|d| d.count())
        .unwrap_or(0)
}

/// The server's peak resident memory so far, kB (VmHWM).
fn peak_rss_kb(server: &Server) -> u64 {
    std::fs::read_to_string(format!("/proc/{}/status", server.pid()))
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or(0)
}

/// `itdnet-loadgen` against map `m` of `server`, sending `scan_file` with these flags; its
/// JSON line.
fn loadgen(server: &Server, key: &str, scan_file: &Path, flags: &[&str]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_itdnet-loadgen"))
        .args([
            "--addr",
            &server.addr.to_string(),
            "--map",
            "m",
            "--key",
            key,
        ])
        .arg("--scan")
        .arg(scan_file)
        .args(["--params", "k=1"])
        .args(flags)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON line from itdnet-loadgen")
}

/// Legitimate queries at `rate` per second for `seconds`, open loop; loadgen's line.
fn open_loop_queries(server: &Server, key: &str, rate: f64, seconds: f64) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let scan_file = dir.path().join("query.bin");
    std::fs::write(&scan_file, scan(1)).unwrap();
    let (rate, seconds) = (rate.to_string(), seconds.to_string());
    loadgen(
        server,
        key,
        &scan_file,
        &["--rate", &rate, "--seconds", &seconds, "--clients", "16"],
    )
}

#[test]
fn slow_bodies_and_slowloris_leave_queries_health_and_shutdown_alone() {
    let form = form();
    let dir = tempfile::tempdir().unwrap();
    let timeouts = form.timeouts.map(|t| t.to_vec()).unwrap_or_default();
    let server = Server::start(&dir.path().join("data"), None, &timeouts);
    let key = create_key(&server.data, "mapper", "write");
    create_map(&server, &key, "m");
    let r = upload_place(server.addr, &key, 1).unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    let fds_before = open_fds(&server);

    let bodies = Attack::start(server.addr, &key, form.slow_bodies, false);
    let loris = Attack::start(server.addr, &key, form.slowloris, true);
    std::thread::sleep(Duration::from_secs(1));
    let fds_attacked = open_fds(&server);
    let health = health_times(&server);
    let load = open_loop_queries(&server, &key, form.rate, form.seconds);
    let health_after = health_times(&server);
    let requests = load["requests"].as_u64().unwrap();
    let ok = load["ok"].as_u64().unwrap();
    figure(
        "slow bodies and slowloris",
        json!({
            "slow_bodies": form.slow_bodies, "slowloris": form.slowloris,
            "queries": load, "healthz_ms": health.iter().chain(&health_after)
                .map(|d| d.as_secs_f64() * 1e3).collect::<Vec<_>>(),
            "fds_before": fds_before, "fds_attacked": fds_attacked,
            "server_peak_rss_kb": peak_rss_kb(&server),
            "closed_by_server": {"slow_bodies": bodies.closed.load(Ordering::Relaxed),
                "slowloris": loris.closed.load(Ordering::Relaxed)},
        }),
    );
    assert!(
        ok as f64 >= 0.99 * requests as f64 && requests > 0,
        "{ok} of {requests} queries answered 200: {load}"
    );
    for t in health.iter().chain(&health_after) {
        assert!(*t < Duration::from_secs(1), "/healthz took {t:?}");
    }
    // The server closes them: slow bodies by the body's rate floor, slowloris by the
    // header timeout.
    assert!(
        bodies.closed.load(Ordering::Relaxed) > 0 && loris.closed.load(Ordering::Relaxed) > 0,
        "no slow client was closed by the server"
    );

    // SIGTERM with all of them still open: out within the grace period, cleanly.
    let grace = if form.timeouts.is_some() { 3.0 } else { 30.0 };
    let started = Instant::now();
    server.signal_term();
    let status = server.wait();
    let took = started.elapsed();
    figure(
        "sigterm under attack",
        json!({"exit_s": took.as_secs_f64(), "grace_s": grace}),
    );
    assert!(status.success(), "{status:?}");
    assert!(
        took < Duration::from_secs_f64(grace + 1.5),
        "exited after {took:?}"
    );
    drop((bodies, loris));
}

#[cfg(target_os = "linux")]
#[test]
fn at_a_descriptor_limit_of_128_slowloris_cannot_lock_out_health() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start_with_fd_limit(&dir.path().join("data"), &[], 128);
    let loris = Attack::start(server.addr, "", 200, true);
    std::thread::sleep(Duration::from_secs(2));
    let health = health_times(&server);
    let fds = open_fds(&server);
    figure(
        "fd limit 128, 200 slowloris",
        json!({"healthz_ms": health.iter().map(|d| d.as_secs_f64() * 1e3).collect::<Vec<_>>(),
               "server_fds": fds}),
    );
    for t in &health {
        assert!(*t < Duration::from_secs(1), "/healthz took {t:?}");
    }
    assert!(fds <= 128, "{fds} descriptors open");
    drop(loris);
    assert!(server.terminate().success());
}

#[test]
fn a_terabyte_content_length_is_refused_at_once_with_413() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), None, &[]);
    let key = create_key(&server.data, "mapper", "write");
    create_map(&server, &key, "m");
    let stream = service::start_query(server.addr, &key, 1_000_000_000_000, &[]);
    let started = Instant::now();
    stream
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let r = service::read_response(&mut BufReader::new(stream)).unwrap();
    r.assert_error(413, None);
    assert_eq!(r.header("connection"), Some("close"));
    assert!(
        started.elapsed() < Duration::from_secs(1),
        "{:?}",
        started.elapsed()
    );
}

#[test]
fn an_unknown_caller_is_refused_before_its_body_is_read_or_budgeted() {
    // A body declared and never sent: refused at once with 401, not waited for, so a
    // stranger can hold none of the body budget that queries need.
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), None, &[]);
    let key = create_key(&server.data, "mapper", "write");
    create_map(&server, &key, "m");
    let stream = service::start_query(server.addr, "itd_not-a-key", 50_000_000, &[]);
    let started = Instant::now();
    stream
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let r = service::read_response(&mut BufReader::new(stream)).unwrap();
    r.assert_error(401, None);
    assert!(
        started.elapsed() < Duration::from_secs(1),
        "{:?}",
        started.elapsed()
    );
}

#[test]
fn overload_answers_503_with_retry_after_and_closes_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(
        &dir.path().join("data"),
        None,
        &["--concurrency", "2", "--queue", "2"],
    );
    let key = create_key(&server.data, "mapper", "write");
    create_map(&server, &key, "m");
    assert_eq!(upload_place(server.addr, &key, 1).unwrap().status, 200);
    // A real KITTI scan (1.9 MB): far more than a socket buffer, so an answer given before
    // the body is read must close the connection cleanly or the client sees a reset.
    let (_, _, scan_file) = common::real_scans().remove(0);
    let load = loadgen(
        &server,
        &key,
        &scan_file,
        &["--clients", "32", "--seconds", "3"],
    );
    figure("32 clients, concurrency 2, queue 2", load.clone());
    let statuses = load["statuses"].as_object().unwrap();
    assert!(
        statuses.contains_key("200") && statuses.contains_key("503"),
        "{load}"
    );
    assert!(
        statuses.keys().all(|s| s == "200" || s == "503"),
        "answers other than 200 and 503 (0: reset or broken pipe): {load}"
    );
    let text = server.call(Request::new("GET", "/metrics")).text();
    assert!(
        text.contains("itdnet_rejections_total{reason=\"overloaded\"}"),
        "{text}"
    );
}

#[test]
fn a_removed_or_emptied_key_file_keeps_the_keys_it_had() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), None, &[]);
    let reader = create_key(&server.data, "fleet", "read");
    let writer = create_key(&server.data, "mapper", "write");
    create_map(&server, &writer, "m");
    let keys = server.data.join("keys.json");
    for change in ["remove", "", "[]"] {
        match change {
            "remove" => std::fs::remove_file(&keys).unwrap(),
            text => std::fs::write(&keys, text).unwrap(),
        }
        server
            .call(Request::new("GET", "/v1/maps"))
            .assert_error(401, Some("authorization"));
        let read = server.call(Request::new("GET", "/v1/maps").key(&reader));
        assert_eq!(read.status, 200, "{change:?}: {}", read.text());
        let write = upload_place(server.addr, &writer, 7).unwrap();
        assert_eq!(write.status, 200, "{change:?}: {}", write.text());
    }
}

/// A data folder with map `m` of `n` scans, written and shut down cleanly; the key.
fn data_with_scans(data: &Path, n: u64) -> String {
    let server = Server::start(data, None, &[]);
    let key = create_key(data, "mapper", "write");
    create_map(&server, &key, "m");
    for place in 0..n {
        assert_eq!(upload_place(server.addr, &key, place).unwrap().status, 200);
    }
    assert!(server.terminate().success());
    key
}

/// Starts the binary on `data`, which must refuse to start; its stderr.
fn refused_start(data: &Path) -> String {
    let out = common::itdnet()
        .args(["serve", "--addr", "127.0.0.1:0", "--no-models", "--data"])
        .arg(data)
        .output()
        .unwrap();
    assert!(!out.status.success(), "started on {}", data.display());
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn files(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    names.sort();
    names
}

#[test]
fn a_lost_store_beside_snapshots_refuses_to_start_and_deletes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    data_with_scans(&data, 3);
    let maps = data.join("maps");
    for name in files(&maps) {
        if name.starts_with("store.sqlite") {
            std::fs::remove_file(maps.join(name)).unwrap();
        }
    }
    let snapshots = files(&maps.join("snapshots"));
    assert!(!snapshots.is_empty());
    let log = refused_start(&data);
    assert!(
        log.contains("store.sqlite") && log.contains("snapshots"),
        "{log}"
    );
    assert_eq!(
        files(&maps.join("snapshots")),
        snapshots,
        "a snapshot was deleted"
    );
}

#[test]
fn a_damaged_store_page_refuses_to_start_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    data_with_scans(&data, 40);
    let store = data.join("maps/store.sqlite");
    let mut bytes = std::fs::read(&store).unwrap();
    let pages = bytes.len() / 4096;
    assert!(pages > 4, "{pages} pages");
    // A page in the middle, garbled as a bad sector would garble it.
    let page = pages / 2;
    for (i, b) in bytes[page * 4096..(page + 1) * 4096].iter_mut().enumerate() {
        *b = (i as u8).wrapping_mul(151).wrapping_add(7);
    }
    std::fs::write(&store, bytes).unwrap();
    let log = refused_start(&data);
    assert!(log.contains("store.sqlite"), "{log}");
}

#[test]
fn a_row_changed_in_place_is_an_error_naming_map_and_frame_never_a_wrong_pose() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let key = data_with_scans(&data, 3);
    {
        let db = rusqlite::Connection::open(data.join("maps/store.sqlite")).unwrap();
        let pose: Vec<u8> = db
            .query_row("SELECT pose FROM scans WHERE frame_id = 'p2'", [], |r| {
                r.get(0)
            })
            .unwrap();
        let mut moved = pose.clone();
        // The x translation, 100 m off: a plausible pose, only the checksum can tell.
        let x = f64::from_le_bytes(moved[24..32].try_into().unwrap()) + 100.0;
        moved[24..32].copy_from_slice(&x.to_le_bytes());
        db.execute("UPDATE scans SET pose = ?1 WHERE frame_id = 'p2'", [moved])
            .unwrap();
    }
    let server = Server::start(&data, None, &[]);
    let r = server.call(
        Request::new("POST", "/v1/maps/m/query?k=1")
            .key(&key)
            .body(OCTET, scan(2)),
    );
    r.assert_error(500, None);
    let log = std::fs::read_to_string(&server.log).unwrap();
    assert!(
        log.contains("map 'm'") && log.contains("frame id 'p2'") && log.contains("checksum"),
        "{log}"
    );
}

/// A tmpfs mounted for one test, unmounted when dropped.
struct Tmpfs(std::path::PathBuf);

impl Tmpfs {
    /// Mounts one of `size` (mount's syntax, e.g. "4m"); `None` where this process may not.
    fn mount(at: &Path, size: &str) -> Option<Tmpfs> {
        std::fs::create_dir_all(at).unwrap();
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(at)
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        ok.then(|| Tmpfs(at.to_owned()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_full_disk_answers_507_says_degraded_exits_0_and_keeps_what_it_acknowledged() {
    let dir = tempfile::tempdir().unwrap();
    // The data folder and the server's log (stderr) on the one small file system.
    let Some(disk) = Tmpfs::mount(&dir.path().join("disk"), "8m") else {
        // Mounting needs root (CI runs as root); say so rather than pass quietly.
        eprintln!("chaos: cannot mount a tmpfs here; the full-disk scenario did not run");
        assert_ne!(
            std::env::var("CI").as_deref(),
            Ok("true"),
            "CI must run the full-disk scenario"
        );
        return;
    };
    let data = disk.0.join("data");
    let server = Server::start(&data, None, &[]);
    let key = create_key(&data, "mapper", "write");
    create_map(&server, &key, "m");
    // Leave about 300 kB: a few dozen scans' rows and their journal.
    let filler = data.join("filler");
    let free = free_bytes(&disk.0);
    std::fs::write(&filler, vec![1u8; free.saturating_sub(300 << 10) as usize]).unwrap();

    let mut acked = Vec::new();
    let mut full = None;
    for place in 0..2000 {
        let r = upload_place(server.addr, &key, place).unwrap();
        match r.status {
            200 => acked.push(place),
            _ => {
                full = Some(r);
                break;
            }
        }
    }
    let full = full.expect("the disk never filled");
    full.assert_error(507, None);
    assert!(full.header("retry-after").is_some(), "{:?}", full.headers);
    // Queries still work on a full disk.
    let query = server.call(
        Request::new("POST", "/v1/maps/m/query?k=1")
            .key(&key)
            .body(OCTET, scan(acked[0])),
    );
    assert_eq!(query.status, 200, "{}", query.text());
    let ready = server.call(Request::new("GET", "/readyz"));
    assert_eq!(ready.json()["status"], "degraded", "{}", ready.text());
    assert!(
        ready.json()["storage"]
            .as_str()
            .unwrap()
            .starts_with("full")
    );
    figure(
        "disk full",
        json!({"acknowledged": acked.len(), "answer": full.status, "readyz": ready.json()}),
    );
    assert!(
        server.terminate().success(),
        "a clean shutdown on a full disk exits 0"
    );

    std::fs::remove_file(&filler).unwrap();
    let server = Server::start(&data, None, &[]);
    assert_eq!(map_scans(&server, &key), acked.len() as u64);
    for place in &acked {
        let r = upload_place(server.addr, &key, *place).unwrap();
        assert_eq!(r.json(), json!({"added": 0, "unchanged": 1}), "p{place}");
    }
}

/// Free bytes on the file system of `path` (statvfs).
fn free_bytes(path: &Path) -> u64 {
    let c = std::ffi::CString::new(path.as_os_str().as_encoded_bytes()).unwrap();
    let mut stat: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: statvfs(3) fills the struct we own from a NUL-terminated path.
    assert_eq!(unsafe { libc::statvfs(c.as_ptr(), &mut stat) }, 0);
    stat.f_bavail as u64 * stat.f_frsize as u64
}

#[test]
fn kill_9_under_upload_load_loses_nothing_acknowledged_and_half_writes_nothing() {
    let cycles = form().kill_cycles;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let server = Server::start(&data, None, &[]);
    let key = create_key(&data, "mapper", "write");
    create_map(&server, &key, "m");
    drop(server);
    let mut all_acked: Vec<u64> = Vec::new();
    let mut all_attempted: Vec<u64> = Vec::new();
    for cycle in 0..cycles as u64 {
        let server = Server::start(&data, None, &[]);
        let acked = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let uploaders: Vec<_> = (0..4u64)
            .map(|client| {
                let (acked, stop, key, addr) =
                    (acked.clone(), stop.clone(), key.clone(), server.addr);
                std::thread::spawn(move || {
                    let mut attempted = Vec::new();
                    for i in 0.. {
                        if stop.load(Ordering::Relaxed) {
                            break;
                        }
                        let place = cycle * 1_000_000 + client * 10_000 + i;
                        attempted.push(place);
                        match upload_place(addr, &key, place) {
                            Ok(r) if r.status == 200 => acked.lock().unwrap().push(place),
                            Ok(r) => panic!("upload refused: {} {}", r.status, r.text()),
                            Err(_) => break, // the server is gone
                        }
                    }
                    attempted
                })
            })
            .collect();
        while acked.lock().unwrap().len() < 40 {
            std::thread::sleep(Duration::from_millis(20));
        }
        server.kill9();
        stop.store(true, Ordering::Relaxed);
        all_attempted.extend(uploaders.into_iter().flat_map(|t| t.join().unwrap()));
        all_acked.extend(acked.lock().unwrap().iter());
    }

    // The store opens (its quick check passes) and holds every acknowledged scan, whole.
    let server = Server::start(&data, None, &[]);
    let held = map_scans(&server, &key) as usize;
    figure(
        "kill -9 cycles",
        json!({"cycles": cycles, "acknowledged": all_acked.len(),
               "server_peak_rss_kb": peak_rss_kb(&server),
               "attempted": all_attempted.len(), "held": held}),
    );
    assert!(
        (all_acked.len()..=all_attempted.len()).contains(&held),
        "{} acknowledged, {} attempted, {held} held",
        all_acked.len(),
        all_attempted.len()
    );
    for place in &all_acked {
        let r = upload_place(server.addr, &key, *place).unwrap();
        assert_eq!(
            r.json(),
            json!({"added": 0, "unchanged": 1}),
            "p{place} was acknowledged"
        );
    }
    let probe = all_acked[all_acked.len() / 2];
    let r = server.call(
        Request::new("POST", "/v1/maps/m/query?k=1")
            .key(&key)
            .body(OCTET, scan(probe)),
    );
    let top = &r.json()["places"][0];
    assert_eq!(top["frame_id"], format!("p{probe}"), "{top}");
    assert!(top["distance"].as_f64().unwrap() < 1e-6, "{top}");
    // What was not acknowledged is there whole or not at all: never a conflict.
    for place in all_attempted.iter().filter(|p| !all_acked.contains(p)) {
        let r = upload_place(server.addr, &key, *place).unwrap();
        assert_eq!(r.status, 200, "p{place}: {}", r.text());
    }
}

#[cfg(unix)]
#[test]
fn the_small_ones_bearer_case_non_utf8_ids_and_file_modes() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("data"), None, &[]);
    let key = create_key(&server.data, "mapper", "write");
    create_map(&server, &key, "m");
    for scheme in ["bearer", "BEARER"] {
        let r = server.call(
            Request::new("GET", "/v1/maps").header("authorization", format!("{scheme} {key}")),
        );
        assert_eq!(r.status, 200, "{scheme}: {}", r.text());
    }
    // Two ids that differ only in bytes that are not UTF-8 would collide if decoded lossily.
    for id in ["%FF%FE", "%C3%28"] {
        let path = format!("/v1/maps/m/scans?frame_id={id}&pose={}", pose(0.0));
        let r = server.call(Request::new("POST", &path).key(&key).body(OCTET, scan(3)));
        r.assert_error(400, Some("frame_id"));
    }
    let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode(&server.data), 0o700);
    assert_eq!(mode(&server.data.join("keys.json")), 0o600);
    assert_eq!(mode(&server.data.join("maps/store.sqlite")), 0o600);
}
