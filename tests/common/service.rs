//! Helpers of the service tests: the real `itdnet serve` binary on loopback, a small
//! HTTP/1.1 client over a plain TCP socket (it can also send what no polite client
//! would: a body that never ends, a wrong length), the test graphs, and small
//! synthetic scans.

use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use itdnet::lidar::points::{Point, PointCloud, encode_kitti};

use super::{itdnet, python, root};

/// An answer.
#[derive(Debug)]
pub struct Response {
    /// The status code.
    pub status: u16,
    /// Header names lower-cased.
    pub headers: Vec<(String, String)>,
    /// The body.
    pub body: Vec<u8>,
}

impl Response {
    /// The body as JSON (panics with the body when it is not).
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| {
            panic!(
                "status {}: body is not JSON ({e}): {}",
                self.status,
                String::from_utf8_lossy(&self.body)
            )
        })
    }

    /// A header's value.
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }

    /// The body as text.
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }

    /// Asserts an error answer: this status, the JSON error shape, and `field` if given.
    pub fn assert_error(&self, status: u16, field: Option<&str>) -> serde_json::Value {
        assert_eq!(self.status, status, "{}", self.text());
        let body = self.json();
        assert!(
            body["code"].is_string() && body["message"].is_string(),
            "not the error shape: {body}"
        );
        if let Some(field) = field {
            assert_eq!(body["field"], field, "{body}");
        }
        body
    }
}

/// A request to send.
pub struct Request<'a> {
    /// GET, POST, ...
    pub method: &'a str,
    /// Path and query.
    pub path: &'a str,
    /// Extra headers.
    pub headers: Vec<(&'a str, String)>,
    /// The body (Content-Length is set from it).
    pub body: Vec<u8>,
}

impl<'a> Request<'a> {
    /// A request without headers or body.
    pub fn new(method: &'a str, path: &'a str) -> Self {
        Self {
            method,
            path,
            headers: Vec::new(),
            body: Vec::new(),
        }
    }

    /// With a header.
    pub fn header(mut self, name: &'a str, value: impl Into<String>) -> Self {
        self.headers.push((name, value.into()));
        self
    }

    /// With `Authorization: Bearer key`.
    pub fn key(self, key: &str) -> Self {
        self.header("authorization", format!("Bearer {key}"))
    }

    /// With a body of this content type.
    pub fn body(mut self, content_type: &str, body: impl Into<Vec<u8>>) -> Self {
        self.headers.push(("content-type", content_type.to_owned()));
        self.body = body.into();
        self
    }

    /// The bytes on the wire, `Connection: keep-alive` or `close`.
    pub fn encode(&self, keep_alive: bool) -> Vec<u8> {
        let mut head = format!(
            "{} {} HTTP/1.1\r\nhost: localhost\r\ncontent-length: {}\r\nconnection: {}\r\n",
            self.method,
            self.path,
            self.body.len(),
            if keep_alive { "keep-alive" } else { "close" }
        );
        for (name, value) in &self.headers {
            head.push_str(&format!("{name}: {value}\r\n"));
        }
        head.push_str("\r\n");
        let mut bytes = head.into_bytes();
        bytes.extend_from_slice(&self.body);
        bytes
    }
}

/// Reads one response from a connection (Content-Length framed, or to EOF).
pub fn read_response(reader: &mut impl BufRead) -> std::io::Result<Response> {
    let mut line = String::new();
    reader.read_line(&mut line)?;
    let status: u16 = line
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| std::io::Error::other(format!("bad status line {line:?}")))?;
    let mut headers = Vec::new();
    loop {
        line.clear();
        reader.read_line(&mut line)?;
        let l = line.trim_end();
        if l.is_empty() {
            break;
        }
        if let Some((n, v)) = l.split_once(':') {
            headers.push((n.trim().to_ascii_lowercase(), v.trim().to_owned()));
        }
    }
    let length = headers
        .iter()
        .find(|(n, _)| n == "content-length")
        .and_then(|(_, v)| v.parse::<usize>().ok());
    let mut body = Vec::new();
    match length {
        Some(n) => {
            body.resize(n, 0);
            reader.read_exact(&mut body)?;
        }
        None => {
            reader.read_to_end(&mut body)?;
        }
    }
    Ok(Response {
        status,
        headers,
        body,
    })
}

/// Sends one request on a new connection.
pub fn send(addr: SocketAddr, request: &Request) -> std::io::Result<Response> {
    let mut stream = TcpStream::connect(addr)?;
    stream.set_read_timeout(Some(Duration::from_secs(120)))?;
    stream.write_all(&request.encode(false))?;
    read_response(&mut BufReader::new(stream))
}

/// A running `itdnet serve`, killed when dropped.
pub struct Server {
    child: Option<Child>,
    /// Where it listens.
    pub addr: SocketAddr,
    /// Its data folder.
    pub data: PathBuf,
    /// Its log (stderr), appended to across restarts.
    pub log: PathBuf,
}

impl Server {
    /// Starts the binary on a free port with `data`, the graphs in `models` (or none),
    /// and `extra` flags; waits until it is ready.
    pub fn start(data: &Path, models: Option<&Path>, extra: &[&str]) -> Server {
        let server = Self::spawn(data, models, extra);
        server.wait_ready(Duration::from_secs(120));
        server
    }

    /// Starts it without waiting for readiness.
    pub fn spawn(data: &Path, models: Option<&Path>, extra: &[&str]) -> Server {
        Self::launch(data, models, extra, None)
    }

    /// Starts it (Scan Context only) with its limit on open files at `fd_limit`, soft and
    /// hard, as `ulimit -n` would set it; waits until it is ready.
    #[cfg(unix)]
    pub fn start_with_fd_limit(data: &Path, extra: &[&str], fd_limit: u64) -> Server {
        let server = Self::launch(data, None, extra, Some(fd_limit));
        server.wait_ready(Duration::from_secs(120));
        server
    }

    fn launch(data: &Path, models: Option<&Path>, extra: &[&str], fd_limit: Option<u64>) -> Server {
        let log = data.with_extension("log");
        let stderr = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)
            .unwrap();
        let mut command = itdnet();
        command
            .args(["serve", "--addr", "127.0.0.1:0", "--data"])
            .arg(data)
            .args(["--workers", "2"]);
        match models {
            // The CPU provider: with OpenVINO the service tests take half as long again
            // (BENCHMARKS.md), and tests/engine.rs checks that it agrees with this one.
            Some(dir) => command.arg("--models").arg(dir).args(["--provider", "cpu"]),
            None => command.arg("--no-models"),
        };
        #[cfg(unix)]
        if let Some(limit) = fd_limit {
            use std::os::unix::process::CommandExt;
            // SAFETY: only setrlimit(2) runs between fork and exec.
            unsafe {
                command.pre_exec(move || {
                    let limit = libc::rlimit {
                        rlim_cur: limit,
                        rlim_max: limit,
                    };
                    if libc::setrlimit(libc::RLIMIT_NOFILE, &limit) == 0 {
                        Ok(())
                    } else {
                        Err(std::io::Error::last_os_error())
                    }
                });
            }
        }
        let mut child = command
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .expect("start itdnet serve");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        let addr = line
            .trim()
            .strip_prefix("listening on http://")
            .unwrap_or_else(|| {
                panic!(
                    "no address on stdout ({line:?}); log: {}",
                    std::fs::read_to_string(&log).unwrap_or_default()
                )
            })
            .parse()
            .unwrap();
        Server {
            child: Some(child),
            addr,
            data: data.to_owned(),
            log,
        }
    }

    /// Waits for `/readyz` to answer 200.
    pub fn wait_ready(&self, limit: Duration) {
        let started = Instant::now();
        loop {
            if let Ok(r) = self.send(&Request::new("GET", "/readyz"))
                && r.status == 200
            {
                return;
            }
            assert!(
                started.elapsed() < limit,
                "not ready after {limit:?}; log: {}",
                std::fs::read_to_string(&self.log).unwrap_or_default()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Sends a request.
    pub fn send(&self, request: &Request) -> std::io::Result<Response> {
        send(self.addr, request)
    }

    /// Sends a request that must get an answer.
    pub fn call(&self, request: Request) -> Response {
        self.send(&request)
            .unwrap_or_else(|e| panic!("{} {}: {e}", request.method, request.path))
    }

    /// The process id.
    pub fn pid(&self) -> i32 {
        self.child.as_ref().map(|c| c.id() as i32).unwrap_or(0)
    }

    /// kill -9, and waits for the process to be gone.
    pub fn kill9(mut self) {
        if let Some(mut child) = self.child.take() {
            child.kill().unwrap();
            child.wait().unwrap();
        }
    }

    /// SIGTERM; returns the exit status once it has drained and exited.
    pub fn terminate(mut self) -> std::process::ExitStatus {
        let mut child = self.child.take().unwrap();
        // SAFETY: kill(2) on our own child's pid.
        unsafe {
            libc::kill(child.id() as i32, libc::SIGTERM);
        }
        child.wait().unwrap()
    }

    /// Sends SIGTERM without waiting.
    pub fn signal_term(&self) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe {
            libc::kill(self.pid(), libc::SIGTERM);
        }
    }

    /// Waits for the process to exit.
    pub fn wait(mut self) -> std::process::ExitStatus {
        self.child.take().unwrap().wait().unwrap()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Opens a query to map `m` declaring a body of `length` bytes and sends only `first` of
/// them: what a slow or stalled client does.
pub fn start_query(addr: SocketAddr, key: &str, length: u64, first: &[u8]) -> TcpStream {
    let mut stream = TcpStream::connect(addr).unwrap();
    write!(
        stream,
        "POST /v1/maps/m/query HTTP/1.1\r\nhost: x\r\ncontent-type: application/octet-stream\r\n\
         authorization: Bearer {key}\r\ncontent-length: {length}\r\n\r\n"
    )
    .unwrap();
    stream.write_all(first).unwrap();
    stream
}

/// Makes a key with `itdnet keys create`; returns it.
pub fn create_key(data: &Path, name: &str, scope: &str) -> String {
    let out = itdnet()
        .args(["keys", "create", "--data"])
        .arg(data)
        .args(["--name", name, "--scope", scope])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let key = String::from_utf8(out.stdout).unwrap().trim().to_owned();
    assert!(key.starts_with("itd_") && key.len() == 68, "{key}");
    key
}

/// The graphs of the `tiny` preset, exported once per training-code version into
/// `target/test-models/` (the export takes tens of seconds; its result is reused).
pub fn tiny_model() -> PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let training = root().join("training");
        let mut files = Vec::new();
        collect_py(&training.join("itdnet_training"), &mut files);
        files.sort();
        let mut hasher = <sha2::Sha256 as sha2::Digest>::new();
        for f in &files {
            sha2::Digest::update(&mut hasher, std::fs::read(f).unwrap());
        }
        let digest = sha2::Digest::finalize(hasher);
        let tag: String = digest[..6].iter().map(|b| format!("{b:02x}")).collect();
        let dir = root()
            .join("target/test-models")
            .join(format!("tiny-{tag}"));
        if dir.join("manifest.json").is_file() {
            return dir;
        }
        let tmp = dir.with_extension(format!("tmp{}", std::process::id()));
        let status = Command::new(python())
            .args(["-m", "itdnet_training.export", "--preset", "tiny"])
            .args(["--threshold", "0.5", "--runs", "1", "--out"])
            .arg(&tmp)
            .current_dir(&training)
            .stdout(Stdio::null())
            .status()
            .expect("run .venv/bin/python (make venv)");
        assert!(status.success(), "the tiny export failed");
        // Another test binary may have finished first: either copy will do.
        if std::fs::rename(&tmp, &dir).is_err() {
            let _ = std::fs::remove_dir_all(&tmp);
        }
        dir
    })
    .clone()
}

fn collect_py(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap().flatten() {
        let path = entry.path();
        if path.is_dir() {
            collect_py(&path, out);
        } else if path.extension().is_some_and(|e| e == "py") {
            out.push(path);
        }
    }
}

/// A small synthetic scan of place `place`: walls around the sensor at a distance
/// that varies with azimuth in a way particular to the place, and a ground ring, as
/// KITTI `.bin` bytes. Different places give clearly different Scan Contexts.
pub fn scan(place: u64) -> Vec<u8> {
    encode_kitti(&cloud(place))
}

/// The cloud of [`scan`].
pub fn cloud(place: u64) -> PointCloud {
    let mut points = Vec::new();
    let (a, b) = ((place % 7) as f32 + 1.0, (place / 7 % 5) as f32);
    for i in 0..720 {
        let yaw = i as f32 / 720.0 * std::f32::consts::TAU;
        let r = 12.0
            + 6.0 * (a * yaw + b).sin()
            + (place % 3) as f32 * 4.0
            + (place % 97) as f32 * 0.05;
        let top = 1.0 + 3.0 * ((a + 1.0) * yaw).cos().abs() + (place % 5) as f32;
        for k in 0..4 {
            let z = -1.7 + top * k as f32 / 3.0;
            points.push(Point {
                x: r * yaw.cos(),
                y: r * yaw.sin(),
                z,
                intensity: 0.5,
            });
        }
        points.push(Point {
            x: 6.0 * yaw.cos(),
            y: 6.0 * yaw.sin(),
            z: -1.73,
            intensity: 0.2,
        });
    }
    PointCloud::new(points)
}

/// A KITTI pose: the identity moved to (x, 0, 0), as the 12 numbers of the query form.
pub fn pose(x: f64) -> String {
    format!("1,0,0,{x},0,1,0,0,0,0,1,0")
}

/// A multipart batch upload body and its content type: the manifest, then the scans.
pub fn multipart(manifest: &serde_json::Value, scans: &[Vec<u8>]) -> (String, Vec<u8>) {
    let boundary = "itdnet-test-boundary-7d3f";
    let mut body = Vec::new();
    body.extend_from_slice(
        format!(
            "--{boundary}\r\ncontent-disposition: form-data; name=\"manifest\"\r\n\
             content-type: application/json\r\n\r\n{manifest}\r\n"
        )
        .as_bytes(),
    );
    for (i, scan) in scans.iter().enumerate() {
        body.extend_from_slice(
            format!(
                "--{boundary}\r\ncontent-disposition: form-data; name=\"scan\"; \
                 filename=\"{i}.bin\"\r\ncontent-type: application/octet-stream\r\n\r\n"
            )
            .as_bytes(),
        );
        body.extend_from_slice(scan);
        body.extend_from_slice(b"\r\n");
    }
    body.extend_from_slice(format!("--{boundary}--\r\n").as_bytes());
    (format!("multipart/form-data; boundary={boundary}"), body)
}
