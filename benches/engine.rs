//! The engine and the search behind a query, stage by stage; plain timing loops that
//! print Markdown tables (BENCHMARKS.md, "Engine and evaluator").
//!
//!     cargo bench --bench engine -- search        # search over 100k: Flat, SQfp16, SQ8, auto; 128-d
//!     cargo bench --bench engine -- hnsw          # HNSW32 efSearch sweep (ITDNET_BENCH_N, default 1M)
//!     ITDNET_BENCH_MODELS=onnx cargo bench --bench engine -- query   # end to end, per stage
//!     benches/budget.sh                           # the same, failing on a regression (issue 17)
//!
//!     cargo bench --bench engine -- fill DIR N    # a data folder with an N-scan map (open loop)
//!     cargo bench --bench engine -- batch         # LDR and LPR per image at batch 1, 2, 4, 8
//!
//! `query` searches a 100k map's automatic index (what a map of that size searches,
//! `IndexSpec::auto`), and with `ITDNET_BENCH_JSON=FILE` also writes its medians there.
//!
//! Search times are the benchmark thread's CPU time (a search runs on the calling thread
//! alone) and wall time; end-to-end stages are wall time (ONNX Runtime runs its own
//! threads), p50 and p99 over the queries. Queries are revisits, as in `benches/map.rs`.

#[path = "../tests/common/mod.rs"]
mod common;

use std::path::{Path, PathBuf};
use std::time::Instant;

use itdnet::descriptor::Rank;
use itdnet::descriptor::itdnet::Ranking;
use itdnet::lidar::points::{self, Format, Limits};
use itdnet::map::index::{IndexSpec, VectorIndex};
use itdnet::map::{MapSpec, Maps, Scan};
use itdnet::model::engine::Engine;
use itdnet::model::manifest::Manifest;
use itdnet::model::runtime::{Provider, SessionConfig};

const QUERIES: usize = 200;

/// CPU seconds of a clock: the calling thread's or the whole process's (every thread,
/// ONNX Runtime's and OpenVINO's too: what a stage cost, whatever the neighbours did).
fn cpu_seconds(clock: libc::clockid_t) -> f64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec it is given and nothing else.
    unsafe { libc::clock_gettime(clock, &mut t) };
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

fn thread_cpu() -> f64 {
    cpu_seconds(libc::CLOCK_THREAD_CPUTIME_ID)
}

fn process_cpu() -> f64 {
    cpu_seconds(libc::CLOCK_PROCESS_CPUTIME_ID)
}

fn percentile(values: &[f64], p: f64) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// `QUERIES` revisits of `db` (`dim`-long rows): a row plus half a random direction.
fn revisits(db: &[f32], dim: usize) -> Vec<Vec<f32>> {
    let n = db.len() / dim;
    let noise = common::unit_vectors(QUERIES, dim, 7);
    (0..QUERIES)
        .map(|q| {
            let s = (q * 7919) % n;
            let mut v: Vec<f32> = db[s * dim..(s + 1) * dim]
                .iter()
                .zip(&noise[q * dim..(q + 1) * dim])
                .map(|(x, e)| x + 0.5 * e)
                .collect();
            let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            v.iter_mut().for_each(|x| *x /= norm);
            v
        })
        .collect()
}

/// Median CPU and wall ms per search, and recall@1 against `truth` (exact top-1 ids).
fn time_searches(index: &mut VectorIndex, queries: &[Vec<f32>], truth: &[i64]) -> (f64, f64, f64) {
    let (mut cpu, mut wall, mut hits) = (Vec::new(), Vec::new(), 0usize);
    for round in 0..3 {
        for (q, t) in queries.iter().zip(truth) {
            let (c0, w0) = (thread_cpu(), Instant::now());
            let found = index.search(q, 10).unwrap();
            cpu.push(1e3 * (thread_cpu() - c0));
            wall.push(1e3 * w0.elapsed().as_secs_f64());
            if round == 0 {
                hits += usize::from(found.first().map(|f| f.0) == Some(*t));
            }
        }
    }
    (
        percentile(&cpu, 0.5),
        percentile(&wall, 0.5),
        hits as f64 / queries.len() as f64,
    )
}

fn search() {
    let n = 100_000;
    println!(
        "| index over {n} (k = 10) | dim | CPU ms (median) | wall ms (median) | recall@1 vs exact |"
    );
    println!("|---|---|---|---|---|");
    for dim in [256, 128] {
        let db = common::unit_vectors(n, dim, 1);
        let queries = revisits(&db, dim);
        let ids: Vec<i64> = (1..=n as i64).collect();
        let mut exact = VectorIndex::build(&IndexSpec::exact(), dim, &ids, &db).unwrap();
        let truth: Vec<i64> = queries
            .iter()
            .map(|q| exact.search(q, 1).unwrap()[0].0)
            .collect();
        for factory in ["Flat", "SQfp16", "SQ8", "auto"] {
            let spec = IndexSpec::new(factory, "").unwrap();
            let mut index = VectorIndex::build(&spec, dim, &ids, &db).unwrap();
            let (cpu, wall, r1) = time_searches(&mut index, &queries, &truth);
            println!(
                "| {} | {dim} | {cpu:.2} | {wall:.2} | {r1:.3} |",
                index.spec()
            );
        }
    }
}

/// The graphs' folder: `ITDNET_BENCH_MODELS`, or the shipped `onnx`.
fn models() -> PathBuf {
    PathBuf::from(std::env::var("ITDNET_BENCH_MODELS").unwrap_or_else(|_| "onnx".into()))
}

/// The process's resident memory (VmRSS), KiB.
fn resident_kib() -> i64 {
    std::fs::read_to_string("/proc/self/status")
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or(0)
}

fn hnsw() {
    let n: usize = std::env::var("ITDNET_BENCH_N")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1_000_000);
    let factory = std::env::var("ITDNET_BENCH_INDEX").unwrap_or_else(|_| "HNSW32".into());
    let dim = 256;
    let db = common::unit_vectors(n, dim, 1);
    let queries = revisits(&db, dim);
    let ids: Vec<i64> = (1..=n as i64).collect();
    let start = Instant::now();
    let mut exact = VectorIndex::build(&IndexSpec::exact(), dim, &ids, &db).unwrap();
    let truth: Vec<i64> = queries
        .iter()
        .map(|q| exact.search(q, 1).unwrap()[0].0)
        .collect();
    drop(exact);
    eprintln!("exact ground truth over {n}: {:.1?}", start.elapsed());
    let (start, rss) = (Instant::now(), resident_kib());
    let mut index =
        VectorIndex::build(&IndexSpec::new(&factory, "").unwrap(), dim, &ids, &db).unwrap();
    eprintln!(
        "built {factory} over {n}: {:.1?}, resident memory +{} MiB",
        start.elapsed(),
        (resident_kib() - rss) / 1024
    );
    println!(
        "| {factory} over {n} (k = 10) | CPU ms (median) | wall ms (median) | recall@1 vs exact |"
    );
    println!("|---|---|---|---|");
    let parameter = if factory.contains("HNSW") {
        "efSearch"
    } else {
        "nprobe"
    };
    for value in [16, 32, 64, 128] {
        let spec = IndexSpec::new(&factory, &format!("{parameter}={value}")).unwrap();
        index.set_search_parameters(&spec).unwrap();
        let (cpu, wall, r1) = time_searches(&mut index, &queries, &truth);
        println!("| {parameter}={value} | {cpu:.2} | {wall:.2} | {r1:.3} |");
    }
}

fn query() {
    let models = models();
    let runs: usize = std::env::var("ITDNET_BENCH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200);
    let scans: Vec<Vec<u8>> = common::real_scans()
        .iter()
        .map(|(_, _, p)| std::fs::read(p).unwrap())
        .collect();
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "{runs} queries per provider, graphs {}, load average at the start {}",
        models.display(),
        load.split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" ")
    );
    println!();
    println!("| provider | stage | wall p50 ms | wall p99 ms | CPU ms, all threads (median) |");
    println!("|---|---|---|---|---|");
    let mut medians = serde_json::Map::new();
    for provider in [Provider::OpenVino, Provider::Cpu] {
        let mut engine = Engine::load(&models, &SessionConfig::with_provider(provider)).unwrap();
        let ranking = Ranking::of(engine.manifest());
        let (dim, n) = (engine.manifest().key_size(), 100_000);
        let db = common::unit_vectors(n, dim, 1);
        let ids: Vec<i64> = (1..=n as i64).collect();
        let mut index = VectorIndex::build(&IndexSpec::auto(), dim, &ids, &db).unwrap();
        // The rows a re-ranking compares (where the graphs have a grid): a pool of random
        // ones stands for the map's, which the service reads from its store.
        let row_size = engine.manifest().descriptor_size;
        let rows: Vec<Vec<f32>> = common::unit_vectors(1000, row_size, 5)
            .chunks_exact(row_size)
            .map(<[f32]>::to_vec)
            .collect();
        let search = match ranking.rerank_depth() {
            0 => format!("search ({}, 100k)", index.spec()),
            depth => format!("search ({}, 100k) + re-rank of {depth}", index.spec()),
        };
        let mut stages: [Vec<f64>; 6] = Default::default();
        let mut cpu: [Vec<f64>; 6] = Default::default();
        for i in 0..runs {
            let mut wall = vec![Instant::now()];
            let mut clock = vec![process_cpu()];
            let mark = |w: &mut Vec<Instant>, c: &mut Vec<f64>| {
                w.push(Instant::now());
                c.push(process_cpu());
            };
            let cloud =
                points::decode(&scans[i % scans.len()], Format::KittiBin, Limits::default())
                    .unwrap();
            mark(&mut wall, &mut clock);
            let image = engine.projection().project(&cloud);
            mark(&mut wall, &mut clock);
            let restored = engine.restore(std::slice::from_ref(&image)).unwrap();
            mark(&mut wall, &mut clock);
            let descriptor = engine.describe(&restored).unwrap();
            mark(&mut wall, &mut clock);
            let found = index
                .search(&ranking.key(&descriptor[0]), ranking.rerank_depth().max(10))
                .unwrap();
            let mut reranked: Vec<f32> = found
                .iter()
                .filter_map(|(id, _)| {
                    let row = &rows[*id as usize % rows.len()];
                    ranking.compare(&descriptor[0], row).map(|c| c.distance)
                })
                .collect();
            reranked.sort_by(f32::total_cmp);
            mark(&mut wall, &mut clock);
            assert!(found.len() >= 10);
            for k in 0..5 {
                stages[k].push(1e3 * (wall[k + 1] - wall[k]).as_secs_f64());
                cpu[k].push(1e3 * (clock[k + 1] - clock[k]));
            }
            stages[5].push(1e3 * (wall[5] - wall[0]).as_secs_f64());
            cpu[5].push(1e3 * (clock[5] - clock[0]));
        }
        let (ldr, lpr) = engine.providers();
        let names = ["decode", "project", "LDR", "LPR", search.as_str(), "total"];
        for (((name, key), values), cpu) in names
            .iter()
            .zip(["decode", "project", "ldr", "lpr", "search", "total"])
            .zip(&stages)
            .zip(&cpu)
        {
            let (p50, p99, cpu) = (
                percentile(values, 0.5),
                percentile(values, 0.99),
                percentile(cpu, 0.5),
            );
            println!(
                "| {} ({}/{}) | {name} | {p50:.2} | {p99:.2} | {cpu:.2} |",
                provider.name(),
                ldr.map_or("none", |p| p.name()),
                lpr.name(),
            );
            medians.insert(
                format!("{}/{key}", provider.name()),
                serde_json::json!({"wall_p50_ms": p50, "wall_p99_ms": p99, "cpu_ms": cpu}),
            );
        }
    }
    if let Ok(path) = std::env::var("ITDNET_BENCH_JSON") {
        std::fs::write(&path, serde_json::to_string_pretty(&medians).unwrap()).unwrap();
    }
}

/// Wall and CPU ms per image of the LDR and the LPR at batch sizes 1, 2, 4 and 8 (the
/// service's inference thread batches across concurrent queries: does it pay?).
fn batch() {
    let models = models();
    let scans = common::real_scans();
    println!(
        "| provider | graph | batch | wall ms per image (median) | CPU ms per image (median) |"
    );
    println!("|---|---|---|---|---|");
    for provider in [Provider::OpenVino, Provider::Cpu] {
        let mut engine = Engine::load(&models, &SessionConfig::with_provider(provider)).unwrap();
        let images: Vec<_> = (0..8)
            .map(|i| {
                let bytes = std::fs::read(&scans[i % scans.len()].2).unwrap();
                let cloud = points::decode(&bytes, Format::KittiBin, Limits::default()).unwrap();
                engine.projection().project(&cloud)
            })
            .collect();
        for graph in ["LDR", "LPR"] {
            for size in [1usize, 2, 4, 8] {
                let (mut wall, mut cpu) = (Vec::new(), Vec::new());
                for _ in 0..40 {
                    let (w0, c0) = (Instant::now(), process_cpu());
                    match graph {
                        "LDR" => drop(engine.restore(&images[..size]).unwrap()),
                        _ => drop(engine.describe(&images[..size]).unwrap()),
                    }
                    wall.push(1e3 * w0.elapsed().as_secs_f64() / size as f64);
                    cpu.push(1e3 * (process_cpu() - c0) / size as f64);
                }
                println!(
                    "| {} | {graph} | {size} | {:.2} | {:.2} |",
                    provider.name(),
                    percentile(&wall, 0.5),
                    percentile(&cpu, 0.5)
                );
            }
        }
    }
}

/// A service data folder (`itdnet serve --data DIR`) whose map `synthetic` holds `n` scans of
/// random keys of the shipped graphs' descriptor size under the automatic index: the
/// service's open-loop figures at that size (benches/open_loop.sh). Its answers are no
/// places; its search is that of an `n`-scan map.
fn fill(dir: &Path, n: usize) {
    let models = models();
    let manifest = Manifest::read(&models.join("manifest.json")).unwrap();
    let ranking = Ranking::of(&manifest);
    let (dim, row_size) = (manifest.key_size(), manifest.descriptor_size);
    let start = Instant::now();
    let mut maps = Maps::create_or_open(&dir.join("maps")).unwrap();
    maps.ensure_map(
        "synthetic",
        &MapSpec {
            index: IndexSpec::auto(),
            ..MapSpec::exact("itdnet", dim)
        },
    )
    .unwrap();
    // Whole rows where the graphs have a grid, so that a query re-ranks as on a real map.
    let scans: Vec<Scan> = common::unit_vectors(n, row_size, 3)
        .chunks_exact(row_size)
        .enumerate()
        .map(|(i, row)| {
            let key = ranking.key(row);
            let whole = (key.len() < row.len()).then(|| row.to_vec());
            common::numbered_scan(i, key, whole)
        })
        .collect();
    maps.add("synthetic", &scans).unwrap();
    let index = maps.index_in_use("synthetic").unwrap();
    maps.close().unwrap();
    eprintln!(
        "map 'synthetic' of {n} scans ({index}) in {}: {:.1?}",
        dir.display(),
        start.elapsed()
    );
}

fn main() {
    let which: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    if which.first().is_some_and(|w| w == "fill") {
        let [_, dir, n] = which.as_slice() else {
            panic!("fill DIR N");
        };
        fill(
            Path::new(dir),
            n.parse().expect("fill DIR N: N is a number of scans"),
        );
        return;
    }
    let wants = |name: &str| which.is_empty() || which.iter().any(|w| w == name);
    if wants("search") {
        search();
    }
    if wants("query") {
        query();
    }
    if which.iter().any(|w| w == "batch") {
        batch();
    }
    if which.iter().any(|w| w == "hnsw") {
        hnsw();
    }
}
