//! A closed-loop HTTP load generator for the service: N clients, each on its own
//! keep-alive connection, send requests back to back for a while; prints one JSON line
//! per client count with the rate, the latency percentiles and the statuses.
//!
//! ```text
//! cargo run --release --example loadgen -- --addr 127.0.0.1:8080 --map kitti-07 \
//!     --scan ../shared/data/kitti/sequences/07/velodyne/000000.bin --clients 1,4,16 --seconds 20
//! cargo run --release --example loadgen -- ... --mode upload --key itd_...
//! ```
//!
//! Uploads send each request with a frame id of its own (`load-<client>-<n>`), so
//! every one is a new scan that the store must make durable.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

struct Args {
    addr: SocketAddr,
    map: String,
    scan: Vec<u8>,
    key: Option<String>,
    clients: Vec<usize>,
    seconds: f64,
    mode: String,
    params: String,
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
    let scan_path = raw.get("scan").ok_or("--scan FILE is required")?;
    Ok(Args {
        addr: get("addr", "127.0.0.1:8080")
            .parse()
            .map_err(|e| format!("--addr: {e}"))?,
        map: get("map", "kitti-07"),
        scan: std::fs::read(scan_path).map_err(|e| format!("{scan_path}: {e}"))?,
        key: raw.get("key").cloned(),
        clients: get("clients", "1,4,16")
            .split(',')
            .map(|c| c.trim().parse().map_err(|e| format!("--clients: {e}")))
            .collect::<Result<_, _>>()?,
        seconds: get("seconds", "10")
            .parse()
            .map_err(|e| format!("--seconds: {e}"))?,
        mode: get("mode", "query"),
        params: get("params", "k=5"),
    })
}

/// One request on a keep-alive connection; returns the status, and whether the server
/// closes the connection after it (`Connection: close`).
fn call(
    stream: &mut BufReader<TcpStream>,
    head: &str,
    body: &[u8],
) -> std::io::Result<(u16, bool)> {
    let out = stream.get_mut();
    out.write_all(head.as_bytes())?;
    out.write_all(body)?;
    let mut line = String::new();
    stream.read_line(&mut line)?;
    let status = line
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| std::io::Error::other(format!("status line {line:?}")))?;
    let (mut length, mut close) = (0, false);
    loop {
        line.clear();
        stream.read_line(&mut line)?;
        let l = line.trim_end();
        if l.is_empty() {
            break;
        }
        if let Some((n, v)) = l.split_once(':')
            && n.eq_ignore_ascii_case("content-length")
        {
            length = v.trim().parse().unwrap_or(0);
        }
        if let Some((n, v)) = l.split_once(':')
            && n.eq_ignore_ascii_case("connection")
        {
            close = v.trim().eq_ignore_ascii_case("close");
        }
    }
    let mut sink = vec![0; length];
    stream.read_exact(&mut sink)?;
    Ok((status, close))
}

fn head(args: &Args, path: &str, length: usize) -> String {
    let auth = args
        .key
        .as_ref()
        .map(|k| format!("authorization: Bearer {k}\r\n"))
        .unwrap_or_default();
    format!(
        "POST {path} HTTP/1.1\r\nhost: {}\r\ncontent-type: application/octet-stream\r\n\
         content-length: {length}\r\n{auth}\r\n",
        args.addr
    )
}

struct Outcome {
    latencies: Vec<f64>,
    statuses: BTreeMap<u16, usize>,
}

fn client(args: &Args, id: usize, stop: &AtomicBool) -> Outcome {
    let mut outcome = Outcome {
        latencies: Vec::new(),
        statuses: BTreeMap::new(),
    };
    let connect = || -> std::io::Result<BufReader<TcpStream>> {
        let s = TcpStream::connect(args.addr)?;
        s.set_nodelay(true)?;
        s.set_read_timeout(Some(Duration::from_secs(60)))?;
        Ok(BufReader::new(s))
    };
    let mut stream = match connect() {
        Ok(s) => s,
        Err(_) => return outcome,
    };
    let mut n = 0;
    while !stop.load(Ordering::Relaxed) {
        let path = match args.mode.as_str() {
            "upload" => format!(
                "/v1/maps/{}/scans?frame_id=load-{id}-{n}-{}&pose=1,0,0,{n},0,1,0,0,0,0,1,0",
                args.map,
                std::process::id()
            ),
            _ => format!("/v1/maps/{}/query?{}", args.map, args.params),
        };
        n += 1;
        let started = Instant::now();
        match call(&mut stream, &head(args, &path, args.scan.len()), &args.scan) {
            Ok((status, close)) => {
                outcome
                    .latencies
                    .push(started.elapsed().as_secs_f64() * 1e3);
                *outcome.statuses.entry(status).or_default() += 1;
                if close {
                    match connect() {
                        Ok(s) => stream = s,
                        Err(_) => break,
                    }
                }
            }
            Err(_) => {
                *outcome.statuses.entry(0).or_default() += 1;
                match connect() {
                    Ok(s) => stream = s,
                    Err(_) => break,
                }
            }
        }
    }
    outcome
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let args = match parse() {
        Ok(a) => Arc::new(a),
        Err(e) => {
            eprintln!("loadgen: {e}");
            std::process::exit(2);
        }
    };
    for &clients in &args.clients {
        let stop = Arc::new(AtomicBool::new(false));
        let started = Instant::now();
        let threads: Vec<_> = (0..clients)
            .map(|id| {
                let (args, stop) = (args.clone(), stop.clone());
                std::thread::spawn(move || client(&args, id, &stop))
            })
            .collect();
        std::thread::sleep(Duration::from_secs_f64(args.seconds));
        stop.store(true, Ordering::Relaxed);
        let mut latencies = Vec::new();
        let mut statuses: BTreeMap<u16, usize> = BTreeMap::new();
        for t in threads {
            let o = t.join().expect("a client thread");
            latencies.extend(o.latencies);
            for (s, n) in o.statuses {
                *statuses.entry(s).or_default() += n;
            }
        }
        let elapsed = started.elapsed().as_secs_f64();
        latencies.sort_by(f64::total_cmp);
        let ok = statuses.get(&200).copied().unwrap_or(0);
        let statuses: BTreeMap<String, usize> = statuses
            .into_iter()
            .map(|(s, n)| (s.to_string(), n))
            .collect();
        let line = serde_json::json!({
            "mode": args.mode,
            "clients": clients,
            "seconds": (elapsed * 10.0).round() / 10.0,
            "ok": ok,
            "ok_per_s": (ok as f64 / elapsed * 10.0).round() / 10.0,
            "p50_ms": (percentile(&latencies, 0.5) * 10.0).round() / 10.0,
            "p99_ms": (percentile(&latencies, 0.99) * 10.0).round() / 10.0,
            "max_ms": (latencies.last().copied().unwrap_or(f64::NAN) * 10.0).round() / 10.0,
            "statuses": statuses,
        });
        println!("{line}");
    }
}
