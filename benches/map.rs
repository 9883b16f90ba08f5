//! Map search and open times on random L2-normalised 256-d descriptors. Time is the
//! benchmark thread's CPU time (`measure`): a search runs on the calling thread alone.
//!
//! `cargo bench --bench map`; one part: `cargo bench --bench map -- 100k` (opening and
//! exact search), `-- approx` (IVF or HNSW at 1M) or `-- scancontext` (a Scan Context
//! query: ring-key search, then the column-shift distance over its re-ranked candidates).
//! Figures and the exact commands in BENCHMARKS.md ("Map").
//!
//! Queries are revisits: a database vector plus a random direction of half its length,
//! renormalised (cosine ~0.89 to its source), as a scan of a mapped place is to the map's
//! scan. The approximate index's recall is measured against exact search on the same
//! queries and printed before its timing.

#[path = "../tests/common/mod.rs"]
mod common;
mod measure;

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use itdnet::map::index::{IndexSpec, VectorIndex};
use itdnet::map::{MapSpec, Maps, Scan};
use measure::ThreadCpuTime;

const DIM: usize = 256;
const QUERIES: usize = 200;

/// `QUERIES` revisit queries of the database `db` (see the module docs).
fn revisits(db: &[f32]) -> Vec<Vec<f32>> {
    let n = db.len() / DIM;
    let noise = common::unit_vectors(QUERIES, DIM, 7);
    (0..QUERIES)
        .map(|q| {
            let source = (q * 7919) % n;
            let mut v: Vec<f32> = db[source * DIM..(source + 1) * DIM]
                .iter()
                .zip(&noise[q * DIM..(q + 1) * DIM])
                .map(|(x, e)| x + 0.5 * e)
                .collect();
            let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            v.iter_mut().for_each(|x| *x /= norm);
            v
        })
        .collect()
}

fn ids(n: usize) -> Vec<i64> {
    (1..=n as i64).collect()
}

/// A closed map directory of `n` scans with 256-d keys.
fn map_dir(n: usize, db: &[f32]) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let mut maps = Maps::create_or_open(dir.path()).unwrap();
    maps.ensure_map("m", &MapSpec::exact("bench", DIM)).unwrap();
    let scans: Vec<Scan> = db
        .chunks_exact(DIM)
        .enumerate()
        .map(|(i, key)| common::numbered_scan(i, key.to_vec(), None))
        .collect();
    let start = Instant::now();
    maps.add("m", &scans).unwrap();
    maps.close().unwrap();
    eprintln!("built a {n}-scan map directory in {:.1?}", start.elapsed());
    dir
}

/// Setups are made inside the first benchmark that needs them: criterion calls a
/// benchmark's closure only when its name passes the command line's filter, so
/// `-- 100k` never builds the 1M index.
fn exact_100k(c: &mut Criterion<ThreadCpuTime>) {
    let n = 100_000;
    let mut setup: Option<(tempfile::TempDir, Vec<Vec<f32>>)> = None;
    let mut make = || {
        let db = common::unit_vectors(n, DIM, 1);
        let queries = revisits(&db);
        (map_dir(n, &db), queries)
    };
    let mut group = c.benchmark_group("map_100k");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(5));
    group.bench_function("open", |b| {
        let (dir, _) = setup.get_or_insert_with(&mut make);
        b.iter(|| Maps::open(black_box(dir.path())).unwrap())
    });
    group.sample_size(30);
    group.bench_function("search_exact_k10", |b| {
        let (dir, queries) = setup.get_or_insert_with(&mut make);
        let mut maps = Maps::open(dir.path()).unwrap();
        let mut q = 0;
        b.iter(|| {
            q = (q + 1) % QUERIES;
            maps.search("m", black_box(&queries[q]), 10).unwrap()
        })
    });
    group.finish();
}

/// The share of queries whose top-1 id is the exact top-1, and of the exact top-10 ids
/// found in the top 10.
fn recall(approx: &mut VectorIndex, exact: &[Vec<(i64, f32)>], queries: &[Vec<f32>]) -> (f64, f64) {
    let (mut at1, mut at10) = (0usize, 0usize);
    for (q, truth) in queries.iter().zip(exact) {
        let found = approx.search(q, 10).unwrap();
        at1 += usize::from(found.first().map(|f| f.0) == truth.first().map(|t| t.0));
        at10 += truth
            .iter()
            .filter(|t| found.iter().any(|f| f.0 == t.0))
            .count();
    }
    let nq = queries.len() as f64;
    (at1 as f64 / nq, at10 as f64 / (10.0 * nq))
}

/// The values of nprobe (IVF) or efSearch (HNSW) measured.
const TUNING: [u32; 6] = [8, 16, 32, 48, 64, 128];

fn tuning(factory: &str, value: u32) -> IndexSpec {
    let parameter = if factory.contains("HNSW") {
        "efSearch"
    } else {
        "nprobe"
    };
    IndexSpec::new(factory, &format!("{parameter}={value}")).unwrap()
}

/// The approximate index over `n` vectors, its queries, and its recall at each tuning
/// (printed).
fn approximate_setup(n: usize, factory: &str) -> (VectorIndex, Vec<Vec<f32>>) {
    let db = common::unit_vectors(n, DIM, 1);
    let queries = revisits(&db);
    let start = Instant::now();
    let mut exact = VectorIndex::build(&IndexSpec::exact(), DIM, &ids(n), &db).unwrap();
    let truth: Vec<_> = queries
        .iter()
        .map(|q| exact.search(q, 10).unwrap())
        .collect();
    drop(exact);
    eprintln!(
        "exact ground truth of {QUERIES} queries over {n}: {:.1?}",
        start.elapsed()
    );
    let start = Instant::now();
    let mut index = VectorIndex::build(&tuning(factory, 1), DIM, &ids(n), &db).unwrap();
    eprintln!("built {factory} over {n}: {:.1?}", start.elapsed());
    for value in TUNING {
        index
            .set_search_parameters(&tuning(factory, value))
            .unwrap();
        let (r1, r10) = recall(&mut index, &truth, &queries);
        eprintln!(
            "{factory} {}: recall@1 {r1:.3}, 10-recall@10 {r10:.3}",
            tuning(factory, value).search()
        );
    }
    (index, queries)
}

/// `ITDNET_BENCH_N` vectors (default 1M) in `ITDNET_BENCH_INDEX` (default IVF1024,Flat).
fn approximate(c: &mut Criterion<ThreadCpuTime>) {
    let n: usize = std::env::var("ITDNET_BENCH_N")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1_000_000);
    let factory = std::env::var("ITDNET_BENCH_INDEX").unwrap_or_else(|_| "IVF1024,Flat".into());
    let mut setup = None;
    let mut group = c.benchmark_group(format!("map_approx_{n}"));
    group.sample_size(30);
    group.measurement_time(Duration::from_secs(3));
    for value in TUNING {
        let spec = tuning(&factory, value);
        let name = format!("{}_{}_k10", factory.replace(',', "_"), spec.search());
        group.bench_function(name, |b| {
            let (index, queries) = setup.get_or_insert_with(|| approximate_setup(n, &factory));
            index.set_search_parameters(&spec).unwrap();
            let mut q = 0;
            b.iter(|| {
                q = (q + 1) % QUERIES;
                index.search(black_box(&queries[q]), 10).unwrap()
            })
        });
    }
    group.finish();
}

/// A Scan Context map of `ITDNET_BENCH_SC_N` scans (default 20k) of random 20 x 60
/// matrices: a query costs the ring-key search over the map plus fetching and comparing
/// `RERANK_DEPTH` candidates, so past that size only the (cheap) key search grows.
fn scancontext_query(c: &mut Criterion<ThreadCpuTime>) {
    use itdnet::descriptor::scancontext::{RERANK_DEPTH, ScanContext};
    use itdnet::descriptor::{Describe, Rank};

    let n: usize = std::env::var("ITDNET_BENCH_SC_N")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20_000);
    let sc = ScanContext::default();
    let dim = sc.dim();
    let mut setup: Option<(tempfile::TempDir, Maps, Vec<Vec<f32>>)> = None;
    let mut group = c.benchmark_group(format!("scancontext_{n}"));
    group.sample_size(20);
    group.measurement_time(Duration::from_secs(5));
    group.bench_function(format!("query_rerank_{RERANK_DEPTH}_k5"), |b| {
        let (_, maps, queries) = setup.get_or_insert_with(|| {
            let matrices = common::unit_vectors(n, dim, 3);
            let dir = tempfile::tempdir().unwrap();
            let mut maps = Maps::create_or_open(dir.path()).unwrap();
            maps.ensure_map("m", &MapSpec::exact("scancontext", sc.key_dim()))
                .unwrap();
            let scans: Vec<Scan> = matrices
                .chunks_exact(dim)
                .enumerate()
                .map(|(i, m)| {
                    let matrix: Vec<f32> = m.iter().map(|v| v.abs()).collect();
                    common::numbered_scan(i, sc.key(&matrix), Some(matrix))
                })
                .collect();
            maps.add("m", &scans).unwrap();
            let queries = (0..QUERIES)
                .map(|q| scans[(q * 7919) % n].descriptor.clone().unwrap())
                .collect();
            (dir, maps, queries)
        });
        let mut q = 0;
        b.iter(|| {
            q = (q + 1) % QUERIES;
            itdnet::place::query::answer(maps, "m", &sc, black_box(&queries[q]), 5, None).unwrap()
        })
    });
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().with_measurement(ThreadCpuTime);
    targets = exact_100k, approximate, scancontext_query
}
criterion_main!(benches);
