//! The service's HTTP load generator; one JSON line per client count or rate, with the
//! requests, the answers by status (0: no answer), and the latency percentiles. A request
//! that a kept-alive connection carried no answer for (the server closed it while idle) is
//! sent once more on a new connection, as HTTP clients do; only what a fresh connection
//! cannot carry counts as 0.
//!
//! - Closed loop (`--clients 1,4,16`): N clients, each on its own keep-alive connection,
//!   send requests back to back. A slow answer delays the next request, so the figures
//!   show what N patient clients see, not what a given arrival rate gets.
//! - Open loop (`--rate 20,50`): requests fall due at a fixed rate whatever the answers do,
//!   and a pool of `--clients` connections sends them; each latency counts from when the
//!   request was due, so time spent queued behind a slow answer is counted (no
//!   coordinated omission).
//!
//! ```text
//! itdnet-loadgen --addr 127.0.0.1:8080 --map kitti-07 --key itd_... \
//!     --scan ../shared/data/kitti/sequences/07/velodyne/000000.bin --clients 1,4,16 --seconds 20
//! itdnet-loadgen ... --rate 20,50,100 --clients 64
//! itdnet-loadgen ... --mode upload
//! ```
//!
//! Uploads send each request with a frame id of its own (`load-<pid>-<n>`), so every one
//! is a new scan that the store must make durable. `--scan` takes one file, a folder
//! (every file in it, by name) or a comma-separated list of either: requests take the
//! scans in turn, so that a load can mix weathers and places as a fleet's does.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Mutex, mpsc};
use std::time::{Duration, Instant};

struct Args {
    addr: SocketAddr,
    map: String,
    /// The bodies requests take in turn.
    scans: Vec<Vec<u8>>,
    key: Option<String>,
    clients: Vec<usize>,
    rates: Vec<f64>,
    seconds: f64,
    mode: String,
    params: String,
    /// Requests made so far, for unique frame ids.
    sent: AtomicU64,
}

fn list<T: std::str::FromStr>(text: &str, flag: &str) -> Result<Vec<T>, String>
where
    T::Err: std::fmt::Display,
{
    text.split(',')
        .map(|c| c.trim().parse().map_err(|e| format!("--{flag}: {e}")))
        .collect()
}

fn parse() -> Result<Args, String> {
    let mut raw: BTreeMap<String, String> = BTreeMap::new();
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let name = flag
            .strip_prefix("--")
            .ok_or_else(|| format!("unexpected '{flag}'"))?;
        let value = it.next().ok_or_else(|| format!("--{name} needs a value"))?;
        raw.insert(name.to_owned(), value);
    }
    let get = |n: &str, default: &str| raw.get(n).cloned().unwrap_or_else(|| default.to_owned());
    let scans = read_scans(raw.get("scan").ok_or("--scan FILE|DIR is required")?)?;
    let rates: Vec<f64> = match raw.get("rate") {
        Some(r) => list(r, "rate")?,
        None => Vec::new(),
    };
    if rates.iter().any(|r| !(r.is_finite() && *r > 0.0)) {
        return Err("--rate: each rate must be a positive number of requests/s".into());
    }
    let mode = get("mode", "query");
    if mode != "query" && mode != "upload" {
        return Err(format!("--mode: 'query' or 'upload', not '{mode}'"));
    }
    Ok(Args {
        addr: get("addr", "127.0.0.1:8080")
            .parse()
            .map_err(|e| format!("--addr: {e}"))?,
        map: get("map", "kitti-07"),
        scans,
        key: raw.get("key").cloned(),
        clients: list(
            &get("clients", if rates.is_empty() { "1,4,16" } else { "64" }),
            "clients",
        )?,
        rates,
        seconds: get("seconds", "10")
            .parse()
            .map_err(|e| format!("--seconds: {e}"))?,
        mode,
        params: get("params", "k=5"),
        sent: AtomicU64::new(0),
    })
}

/// The scans of `--scan`: each file named, and the files of each folder named, by name.
fn read_scans(list: &str) -> Result<Vec<Vec<u8>>, String> {
    let mut files = Vec::new();
    for path in list.split(',').map(std::path::Path::new) {
        match path.is_dir() {
            true => {
                let entries =
                    std::fs::read_dir(path).map_err(|e| format!("{}: {e}", path.display()))?;
                let mut inside: Vec<_> = entries
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| p.is_file())
                    .collect();
                inside.sort();
                files.extend(inside);
            }
            false => files.push(path.to_path_buf()),
        }
    }
    if files.is_empty() {
        return Err(format!("--scan {list}: no files"));
    }
    files
        .iter()
        .map(|f| std::fs::read(f).map_err(|e| format!("{}: {e}", f.display())))
        .collect()
}

/// Why a request got no answer.
enum Failure {
    /// Nothing of an answer came: the request may be sent again, as on a kept-alive
    /// connection that the server closed while it was idle.
    Unanswered,
    /// The answer broke off or did not parse.
    Broken,
}

/// One request on a keep-alive connection; returns the status, and whether the server
/// closes the connection after it (`Connection: close`).
fn call(
    stream: &mut BufReader<TcpStream>,
    head: &str,
    body: &[u8],
) -> Result<(u16, bool), Failure> {
    let mut line = String::new();
    let out = stream.get_mut();
    let sent = out
        .write_all(head.as_bytes())
        .and_then(|()| out.write_all(body));
    match sent.and_then(|()| stream.read_line(&mut line)) {
        Ok(0) | Err(_) => return Err(Failure::Unanswered),
        Ok(_) => {}
    }
    answer(stream, &line).map_err(|_| Failure::Broken)
}

/// The rest of an answer whose status line is `line`.
fn answer(stream: &mut BufReader<TcpStream>, line: &str) -> std::io::Result<(u16, bool)> {
    let status = line
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| std::io::Error::other(format!("status line {line:?}")))?;
    let (mut length, mut close) = (0, false);
    let mut line = String::new();
    loop {
        line.clear();
        stream.read_line(&mut line)?;
        let l = line.trim_end();
        if l.is_empty() {
            break;
        }
        if let Some((n, v)) = l.split_once(':') {
            if n.eq_ignore_ascii_case("content-length") {
                length = v.trim().parse().unwrap_or(0);
            } else if n.eq_ignore_ascii_case("connection") {
                close = v.trim().eq_ignore_ascii_case("close");
            }
        }
    }
    let mut sink = vec![0; length];
    stream.read_exact(&mut sink)?;
    Ok((status, close))
}

/// The next request: its head and its body.
fn next_request(args: &Args) -> (String, &[u8]) {
    let n = args.sent.fetch_add(1, Ordering::Relaxed);
    let scan = &args.scans[n as usize % args.scans.len()];
    let path = match args.mode.as_str() {
        "upload" => format!(
            "/v1/maps/{}/scans?frame_id=load-{}-{n}&pose=1,0,0,{n},0,1,0,0,0,0,1,0",
            args.map,
            std::process::id()
        ),
        _ => format!("/v1/maps/{}/query?{}", args.map, args.params),
    };
    let auth = args
        .key
        .as_ref()
        .map(|k| format!("authorization: Bearer {k}\r\n"))
        .unwrap_or_default();
    let head = format!(
        "POST {path} HTTP/1.1\r\nhost: {}\r\ncontent-type: application/octet-stream\r\n\
         content-length: {}\r\n{auth}\r\n",
        args.addr,
        scan.len()
    );
    (head, scan)
}

/// A keep-alive connection, opened again after an error or a `Connection: close`.
struct Connection<'a> {
    args: &'a Args,
    stream: Option<BufReader<TcpStream>>,
}

impl Connection<'_> {
    /// Sends the next request; its status, or 0 when no answer came.
    fn send(&mut self) -> u16 {
        match self.exchange() {
            Ok((status, close)) => {
                if close {
                    self.stream = None;
                }
                status
            }
            Err(_) => {
                self.stream = None;
                // Do not spin when the server is down.
                std::thread::sleep(Duration::from_millis(10));
                0
            }
        }
    }

    /// One request and its answer. A kept-alive connection that gave no answer at all is
    /// one the server closed while idle: the request goes once more on a new connection,
    /// so that only requests a fresh connection cannot carry count as unanswered.
    fn exchange(&mut self) -> Result<(u16, bool), Failure> {
        let (head, body) = next_request(self.args);
        let reused = self.stream.is_some();
        match call(self.open()?, &head, body) {
            Err(Failure::Unanswered) if reused => {
                self.stream = None;
                call(self.open()?, &head, body)
            }
            answer => answer,
        }
    }

    /// The open connection, or a new one.
    fn open(&mut self) -> Result<&mut BufReader<TcpStream>, Failure> {
        let connect = || {
            let s = TcpStream::connect(self.args.addr)?;
            s.set_nodelay(true)?;
            s.set_read_timeout(Some(Duration::from_secs(60)))?;
            std::io::Result::Ok(BufReader::new(s))
        };
        let stream = match self.stream.take() {
            Some(stream) => stream,
            None => connect().map_err(|_| Failure::Unanswered)?,
        };
        Ok(self.stream.insert(stream))
    }
}

#[derive(Default)]
struct Outcome {
    latencies: Vec<f64>,
    statuses: BTreeMap<u16, usize>,
}

impl Outcome {
    fn record(&mut self, since: Instant, status: u16) {
        self.latencies.push(since.elapsed().as_secs_f64() * 1e3);
        *self.statuses.entry(status).or_default() += 1;
    }

    fn merge(&mut self, other: Outcome) {
        self.latencies.extend(other.latencies);
        for (s, n) in other.statuses {
            *self.statuses.entry(s).or_default() += n;
        }
    }
}

/// N clients back to back for `args.seconds`.
fn closed_loop(args: &Args, clients: usize) -> Outcome {
    let stop = AtomicBool::new(false);
    std::thread::scope(|scope| {
        let threads: Vec<_> = (0..clients)
            .map(|_| {
                scope.spawn(|| {
                    let mut outcome = Outcome::default();
                    let mut connection = Connection { args, stream: None };
                    while !stop.load(Ordering::Relaxed) {
                        let started = Instant::now();
                        let status = connection.send();
                        outcome.record(started, status);
                    }
                    outcome
                })
            })
            .collect();
        std::thread::sleep(Duration::from_secs_f64(args.seconds));
        stop.store(true, Ordering::Relaxed);
        let mut all = Outcome::default();
        for t in threads {
            all.merge(t.join().expect("a client thread"));
        }
        all
    })
}

/// Requests due at `rate` per second for `args.seconds`, sent by `pool` connections;
/// every request that fell due is sent and counted.
fn open_loop(args: &Args, rate: f64, pool: usize) -> Outcome {
    let (due, jobs) = mpsc::channel::<Instant>();
    let jobs = Mutex::new(jobs);
    std::thread::scope(|scope| {
        let workers: Vec<_> = (0..pool.max(1))
            .map(|_| {
                scope.spawn(|| {
                    let mut outcome = Outcome::default();
                    let mut connection = Connection { args, stream: None };
                    loop {
                        let job = jobs.lock().unwrap_or_else(|e| e.into_inner()).recv();
                        let Ok(when) = job else { break };
                        let status = connection.send();
                        outcome.record(when, status);
                    }
                    outcome
                })
            })
            .collect();
        let started = Instant::now();
        let count = (args.seconds * rate).round() as u64;
        for n in 0..count {
            let when = started + Duration::from_secs_f64(n as f64 / rate);
            std::thread::sleep(when.saturating_duration_since(Instant::now()));
            if due.send(when).is_err() {
                break;
            }
        }
        drop(due);
        let mut all = Outcome::default();
        for w in workers {
            all.merge(w.join().expect("a worker thread"));
        }
        all
    })
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn tenths(x: f64) -> f64 {
    (x * 10.0).round() / 10.0
}

/// The JSON line of one run.
fn report(args: &Args, load: serde_json::Value, mut outcome: Outcome, elapsed: f64) {
    outcome.latencies.sort_by(f64::total_cmp);
    let ok = outcome.statuses.get(&200).copied().unwrap_or(0);
    let statuses: BTreeMap<String, usize> = outcome
        .statuses
        .into_iter()
        .map(|(s, n)| (s.to_string(), n))
        .collect();
    let mut line = serde_json::json!({
        "mode": args.mode,
        "seconds": tenths(elapsed),
        "requests": outcome.latencies.len(),
        "ok": ok,
        "ok_per_s": tenths(ok as f64 / elapsed),
        "p50_ms": tenths(percentile(&outcome.latencies, 0.5)),
        "p99_ms": tenths(percentile(&outcome.latencies, 0.99)),
        "max_ms": tenths(outcome.latencies.last().copied().unwrap_or(f64::NAN)),
        "statuses": statuses,
    });
    if let (Some(line), Some(load)) = (line.as_object_mut(), load.as_object()) {
        line.extend(load.clone());
    }
    // A reader gone away (`| head`) has had what it wanted: no panic over it.
    let _ = writeln!(std::io::stdout(), "{line}");
}

fn main() {
    let args = match parse() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("itdnet-loadgen: {e}");
            std::process::exit(2);
        }
    };
    if args.rates.is_empty() {
        for &clients in &args.clients {
            let started = Instant::now();
            let outcome = closed_loop(&args, clients);
            let load = serde_json::json!({"loop": "closed", "clients": clients});
            report(&args, load, outcome, started.elapsed().as_secs_f64());
        }
    } else {
        let pool = args.clients.iter().copied().max().unwrap_or(64);
        for &rate in &args.rates {
            let started = Instant::now();
            let outcome = open_loop(&args, rate, pool);
            let load = serde_json::json!({"loop": "open", "rate": rate, "clients": pool});
            report(&args, load, outcome, started.elapsed().as_secs_f64());
        }
    }
}
