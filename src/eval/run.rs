//! Running an evaluation: describing the database and the queries of a [`Plan`], then
//! the metrics. Scans go in chunks: decoded and projected in parallel (rayon), the graphs
//! on batches; the wall time of each stage is kept, per scan.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use super::EvalError;
use super::metrics::{self, PlaceMetrics, Protocol, Ranking};
use super::plan::{self, BoreasSplit, Plan, PlanOptions, ProtocolKind, QueryWeather};
use super::ssim::{self, SsimSum};
use crate::descriptor::fused::{self, Fusion};
use crate::descriptor::itdnet::{self, Itdnet};
use crate::descriptor::scancontext::{self, ScanContext};
use crate::descriptor::{Describe, DescribeError, DescriptorOptions, Rank};
use crate::lidar::points::{self, Format, Limits, PointCloud};
use crate::lidar::projection::RangeImage;
use crate::lidar::source::{ScanSource, Stated, within_scale};
use crate::place::query::answers_restored;
use crate::progress::{Progress, Report};

/// Scans decoded together.
const CHUNK: usize = 64;

/// How the queries are described (the paper's three rows).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// The LPR alone on the weather scans: no restoration.
    Direct,
    /// The LDR, then the LPR, trained apart (ITDNet-D + ITDNet-P): the graphs given were
    /// exported from separately trained halves.
    Separate,
    /// The LDR, then the LPR, trained together (full ITDNet).
    Union,
    /// Union's graphs as the service's `restore=auto` runs them: a query is described as
    /// it came, and restored and described again only when its nearest place is no match
    /// (farther than the descriptor's threshold); the ranking with the nearer nearest
    /// place answers.
    Auto,
}

impl Mode {
    /// The name in tables.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Direct => "direct",
            Mode::Separate => "separate",
            Mode::Union => "union",
            Mode::Auto => "auto",
        }
    }

    /// Whether queries are restored before they are described.
    pub fn restores(self) -> bool {
        self != Mode::Direct
    }
}

plan::from_names!(
    Mode,
    [Mode::Direct, Mode::Separate, Mode::Union, Mode::Auto]
);

/// What to evaluate.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// The protocol.
    pub protocol: ProtocolKind,
    /// The clean tree (`DIR/sequences/NN/...`).
    pub dataset: PathBuf,
    /// The weather twin's folder (see [`plan::weather_tree`]); unused for clean queries.
    pub weather_root: Option<PathBuf>,
    /// The database sequence.
    pub seq: String,
    /// The query sequences; by default the protocol's.
    pub query_seqs: Option<Vec<String>>,
    /// Boreas's query set.
    pub boreas: BoreasSplit,
    /// The queries' weather.
    pub weather: QueryWeather,
    /// How queries are described.
    pub mode: Mode,
    /// "itdnet" or "scancontext".
    pub descriptor: String,
    /// The graphs and sessions of "itdnet".
    pub models: DescriptorOptions,
    /// Every `stride`-th frame of each sequence.
    pub stride: usize,
    /// The radius, metres, if not the protocol's.
    pub radius: Option<f64>,
    /// The recent-frame exclusion, if not the protocol's (kitti).
    pub exclude_recent: Option<u32>,
    /// What the dataset's scans are, where not KITTI's (see
    /// [`crate::model::engine::Engine::set_source`]).
    pub source: Stated,
    /// The longest N of the Recall@N curve.
    pub curve: usize,
}

/// Wall time per scan of each stage, milliseconds.
#[derive(Clone, Debug, Default, Serialize)]
pub struct StageTimes {
    /// Decoding scan files.
    pub decode_ms: f64,
    /// Projection to range images.
    pub project_ms: f64,
    /// Restoration (LDR), per restored query.
    pub ldr_ms: f64,
    /// Description (LPR or Scan Context), per described scan.
    pub describe_ms: f64,
    /// Ranking every query against the database.
    pub rank_ms_per_query: f64,
}

/// The resolved configuration of a run, recorded with its results.
#[derive(Clone, Debug, Serialize)]
pub struct RunConfig {
    /// The protocol.
    pub protocol: ProtocolKind,
    /// Boreas's query set (boreas only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub boreas: Option<BoreasSplit>,
    /// The clean tree.
    pub dataset: PathBuf,
    /// The weather run the queries came from.
    pub weather_tree: Option<PathBuf>,
    /// The database sequence.
    pub seq: String,
    /// The query sequences.
    pub query_seqs: Vec<String>,
    /// The queries' weather.
    pub weather: QueryWeather,
    /// How queries are described.
    pub mode: Mode,
    /// The descriptor.
    pub descriptor: String,
    /// The export folder of "itdnet".
    pub models: Option<PathBuf>,
    /// The model preset of the manifest.
    pub preset: Option<String>,
    /// The providers that ran the LDR and the LPR.
    pub providers: Option<[String; 2]>,
    /// Frame stride.
    pub stride: usize,
    /// True-match radius, metres.
    pub radius: f64,
    /// Frames excluded before each query.
    pub exclude_recent: Option<u32>,
    /// The sensor and intensity full scale the graphs read the scans as, when not KITTI's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub source: Option<ScanSource>,
}

/// What an evaluation found.
#[derive(Clone, Debug, Serialize)]
pub struct Evaluation {
    /// How it ran.
    pub config: RunConfig,
    /// Database scans.
    pub database: usize,
    /// Query scans.
    pub queries: usize,
    /// R@N, F1max.
    pub place: PlaceMetrics,
    /// SSIM of the images the LPR saw (restored, or degraded in direct mode) against
    /// their clean twins; `None` for Scan Context.
    pub ssim: Option<f64>,
    /// Mean cosine between query descriptors and their clean twins' descriptors.
    pub fss: Option<f64>,
    /// Share of the queries answered restored (mode auto; the other modes restore all
    /// or none).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub restored_share: Option<f64>,
    /// Stage times.
    pub timing: StageTimes,
    /// The database descriptors (not in the JSON: written as .npy).
    #[serde(skip)]
    pub database_descriptors: Vec<Vec<f32>>,
    /// The query descriptors.
    #[serde(skip)]
    pub query_descriptors: Vec<Vec<f32>>,
    /// The descriptors of the queries' clean twins.
    #[serde(skip)]
    pub clean_descriptors: Vec<Vec<f32>>,
    /// Where the database and query scans were taken.
    #[serde(skip)]
    pub positions: Positions,
}

/// Protocol positions (metres) and frame numbers of the database and the queries.
#[derive(Clone, Debug, Default)]
pub struct Positions {
    /// Database positions.
    pub database: Vec<[f64; 3]>,
    /// Query positions.
    pub queries: Vec<[f64; 3]>,
    /// Database frame numbers.
    pub database_frames: Vec<u32>,
    /// Query frame numbers.
    pub query_frames: Vec<u32>,
}

/// The `depth` nearest database rows of each query as a map ranks them: by the index's
/// key, its shortlist re-ranked by the exact comparison where the ranking has one.
fn rank_rows(
    ranker: &(dyn Rank + Sync),
    queries: &[Vec<f32>],
    database: &[Vec<f32>],
    protocol: &Protocol,
    depth: usize,
) -> Ranking {
    match ranker.rerank_depth() {
        0 => metrics::rank(queries, database, protocol, depth),
        shortlist => {
            let keys = |rows: &[Vec<f32>]| rows.iter().map(|r| ranker.key(r)).collect();
            let (query_keys, database_keys): (Vec<_>, Vec<_>) = (keys(queries), keys(database));
            let nearest =
                metrics::rank(&query_keys, &database_keys, protocol, depth.max(shortlist));
            metrics::rerank(nearest, depth, |q, m| {
                ranker
                    .compare(&queries[q], &database[m])
                    .map_or(f64::INFINITY, |c| f64::from(c.distance))
            })
        }
    }
}

/// Mode auto's answers: each query's ranking as it came where its nearest is a match
/// (within `threshold`), else whichever of it and the restored ranking has the nearer
/// nearest place; with the share answered restored.
fn auto(as_sent: Ranking, restored: Ranking, threshold: f32) -> (Ranking, f64) {
    let n = as_sent.len().max(1);
    let mut restores = 0;
    let nearest = |r: &[Option<(usize, f64)>]| r.first().copied().flatten().map(|(_, d)| d);
    let ranking = as_sent
        .into_iter()
        .zip(restored)
        .map(|(first, second)| {
            let (d, e) = (nearest(&first), nearest(&second));
            let matched = d.is_some_and(|d| d <= f64::from(threshold));
            match answers_restored(matched, d, e) {
                true => {
                    restores += 1;
                    second
                }
                false => first,
            }
        })
        .collect();
    (ranking, restores as f64 / n as f64)
}

/// Decodes the dataset's scans.
struct Reader {
    /// The scale the learned descriptors read intensities over, and what the options said
    /// of it; `None` for Scan Context, which reads no intensity.
    scale: Option<(ScanSource, Stated)>,
}

impl Reader {
    /// Decodes scans in parallel, refusing one whose intensities pass the scale taken for
    /// them (they would clamp in silence).
    fn decode(&self, paths: &[&Path]) -> Result<Vec<PointCloud>, EvalError> {
        paths
            .par_iter()
            .map(|path| {
                let cloud = points::read(path, Format::KittiBin, Limits::default())?;
                if let Some((source, stated)) = &self.scale {
                    within_scale(source, stated, &cloud).map_err(|cause| EvalError::Source {
                        path: path.to_path_buf(),
                        cause,
                    })?;
                }
                Ok(cloud)
            })
            .collect()
    }
}

/// The clouds' range images, refusing a scan (by its path) that the projection keeps
/// nothing of: it would be described as the one empty image every such scan is.
fn project_seen(
    net: &Itdnet,
    clouds: &[PointCloud],
    paths: &[&Path],
) -> Result<Vec<RangeImage>, EvalError> {
    let projection = net.engine().projection();
    (net.project_all(clouds).into_iter().zip(paths))
        .map(|(image, path)| {
            itdnet::seen(image, projection).map_err(|cause| EvalError::Undescribable {
                path: path.to_path_buf(),
                cause,
            })
        })
        .collect()
}

/// Adds the seconds since `start` to `acc`.
fn lap(acc: &mut f64, start: Instant) {
    *acc += start.elapsed().as_secs_f64();
}

/// The descriptor of an evaluation: the graphs (with Scan Context beside them, for the
/// fused descriptor), or Scan Context alone.
enum Describer {
    Learned(Box<Itdnet>, Option<Fusion>),
    ScanContext(ScanContext),
}

/// Seconds per stage, summed, and how many scans each stage saw.
#[derive(Default)]
struct Clock {
    decode: (f64, usize),
    project: (f64, usize),
    ldr: (f64, usize),
    describe: (f64, usize),
}

impl Clock {
    fn per_scan(acc: (f64, usize)) -> f64 {
        if acc.1 == 0 {
            0.0
        } else {
            1e3 * acc.0 / acc.1 as f64
        }
    }
}

/// Describes clean scans (the database, or clean twins).
fn describe_clean(
    describer: &mut Describer,
    reader: &Reader,
    entries: &[&Path],
    clock: &mut Clock,
    progress: Report,
) -> Result<Vec<Vec<f32>>, EvalError> {
    let mut out = Vec::with_capacity(entries.len());
    for chunk in entries.chunks(CHUNK) {
        let t = Instant::now();
        let clouds = reader.decode(chunk)?;
        lap(&mut clock.decode.0, t);
        clock.decode.1 += chunk.len();
        match describer {
            Describer::Learned(net, fusion) => {
                let t = Instant::now();
                let images = project_seen(net, &clouds, chunk)?;
                lap(&mut clock.project.0, t);
                clock.project.1 += chunk.len();
                let t = Instant::now();
                let learned = net.describe_images(&images, false)?;
                out.extend(with_scan_context(fusion.as_ref(), learned, &clouds)?);
                lap(&mut clock.describe.0, t);
            }
            Describer::ScanContext(sc) => {
                let t = Instant::now();
                out.extend(sc.describe_batch(&clouds)?);
                lap(&mut clock.describe.0, t);
            }
        }
        clock.describe.1 += chunk.len();
        progress(Progress::Advance(chunk.len()));
    }
    Ok(out)
}

/// The fused descriptors of clouds from their learned ones, or the learned ones as they
/// are without a fusion.
fn with_scan_context(
    fusion: Option<&Fusion>,
    learned: Vec<Vec<f32>>,
    clouds: &[PointCloud],
) -> Result<Vec<Vec<f32>>, DescribeError> {
    match fusion {
        Some(fusion) => fusion.join_all(learned, clouds),
        None => Ok(learned),
    }
}

/// Runs an evaluation, reporting one step per scan described (database, then queries).
pub fn evaluate(options: &EvalOptions, progress: Report) -> Result<Evaluation, EvalError> {
    let weather_tree = match (options.weather, &options.weather_root) {
        (QueryWeather::Clean, None) => None,
        (QueryWeather::Clean, Some(_)) => {
            return Err(EvalError::Options(
                "--weather clean scores the clean scans themselves: --weather-root would not \
                 be read; leave it out, or name the weather of its scans"
                    .into(),
            ));
        }
        (w, None) => {
            return Err(EvalError::WeatherRootRequired {
                weather: w.name().into(),
            });
        }
        (w, Some(root)) => Some(plan::weather_tree(root, w)?),
    };
    let query_seqs = options.query_seqs.clone().unwrap_or_else(|| {
        options
            .protocol
            .default_queries(&options.seq, options.boreas)
    });
    let plan: Plan = plan::plan(&PlanOptions {
        protocol: options.protocol,
        clean: &options.dataset,
        weather: weather_tree.as_deref(),
        seq: &options.seq,
        query_seqs: &query_seqs,
        stride: options.stride,
        radius: options.radius,
        exclude_recent: options.exclude_recent,
    })?;

    let source =
        ScanSource::stated(&options.source, &ScanSource::default()).map_err(DescribeError::from)?;
    let mut describer = match options.descriptor.as_str() {
        itdnet::NAME | fused::NAME => {
            let dir =
                options
                    .models
                    .models
                    .as_deref()
                    .ok_or_else(|| DescribeError::ModelsRequired {
                        name: options.descriptor.clone(),
                    })?;
            let mut net = Itdnet::load(dir, &options.models.session, false)?;
            net.engine_mut().set_source(&source)?;
            let fusion =
                (options.descriptor == fused::NAME).then(|| Fusion::of(net.engine().manifest()));
            Describer::Learned(Box::new(net), fusion)
        }
        scancontext::NAME => {
            if options.mode.restores() {
                return Err(EvalError::Options(format!(
                    "Scan Context is training-free and restores nothing: use --mode direct, not {}",
                    options.mode.name()
                )));
            }
            Describer::ScanContext(ScanContext::default())
        }
        other => {
            return Err(EvalError::Options(format!(
                "the evaluator knows the descriptors {}, not '{other}'",
                crate::descriptor::KNOWN
            )));
        }
    };
    let (preset, providers) = match &describer {
        Describer::Learned(net, _) => {
            let (ldr, lpr) = net.engine().providers();
            (
                Some(net.engine().manifest().preset.clone()),
                Some([
                    ldr.map_or("none (no LDR)", |p| p.name()).to_owned(),
                    lpr.name().to_owned(),
                ]),
            )
        }
        Describer::ScanContext(_) => (None, None),
    };
    let config = RunConfig {
        protocol: options.protocol,
        boreas: (options.protocol == ProtocolKind::Boreas).then_some(options.boreas),
        dataset: options.dataset.clone(),
        weather_tree,
        seq: options.seq.clone(),
        query_seqs,
        weather: options.weather,
        mode: options.mode,
        descriptor: options.descriptor.clone(),
        models: matches!(describer, Describer::Learned(..))
            .then(|| options.models.models.clone())
            .flatten(),
        preset,
        providers,
        stride: options.stride,
        radius: plan.radius,
        exclude_recent: plan.exclude_recent,
        source: (source != ScanSource::default() && matches!(describer, Describer::Learned(..)))
            .then_some(source),
    };
    tracing::info!(
        database = plan.database.len(),
        queries = plan.queries.len(),
        descriptor = %options.descriptor,
        mode = options.mode.name(),
        "evaluating"
    );

    progress(Progress::Begin {
        name: "",
        total: plan.database.len() + plan.queries.len(),
    });
    let mut clock = Clock::default();
    let db_paths: Vec<&Path> = plan.database.iter().map(|e| e.path.as_path()).collect();
    let reader = Reader {
        scale: matches!(describer, Describer::Learned(..)).then_some((source, options.source)),
    };
    let database = describe_clean(&mut describer, &reader, &db_paths, &mut clock, progress)?;
    let db_index: HashMap<(&str, u32), usize> = plan
        .database
        .iter()
        .enumerate()
        .map(|(i, e)| ((e.sequence.as_str(), e.frame), i))
        .collect();

    let mut queries = Vec::with_capacity(plan.queries.len());
    // Mode auto: the queries described as they came, besides the restored ones.
    let mut as_sent = Vec::new();
    let mut clean = Vec::with_capacity(plan.queries.len());
    let mut ssim_sum = SsimSum::default();
    for chunk in plan.queries.chunks(CHUNK) {
        let t = Instant::now();
        let paths: Vec<&Path> = chunk.iter().map(|q| q.entry.path.as_path()).collect();
        let clouds = reader.decode(&paths)?;
        lap(&mut clock.decode.0, t);
        clock.decode.1 += chunk.len();
        match &mut describer {
            Describer::Learned(net, fusion) => {
                let learned_dim = net.engine().manifest().descriptor_size;
                let t = Instant::now();
                let images = project_seen(net, &clouds, &paths)?;
                lap(&mut clock.project.0, t);
                clock.project.1 += chunk.len();
                let restored = if options.mode.restores() {
                    let t = Instant::now();
                    let restored = net.restore_images(&images)?;
                    lap(&mut clock.ldr.0, t);
                    clock.ldr.1 += chunk.len();
                    Some(restored)
                } else {
                    None
                };
                let seen = restored.as_ref().unwrap_or(&images);
                let t = Instant::now();
                // Scan Context sees the scan as it came: restoration serves the learned part.
                let learned = net.describe_images(seen, false)?;
                queries.extend(with_scan_context(fusion.as_ref(), learned, &clouds)?);
                if options.mode == Mode::Auto {
                    let learned = net.describe_images(&images, false)?;
                    as_sent.extend(with_scan_context(fusion.as_ref(), learned, &clouds)?);
                }
                lap(&mut clock.describe.0, t);
                clock.describe.1 += chunk.len();
                // The clean twins: their images for SSIM, their descriptors for FSS (the
                // database's where it holds the frame, as in the KITTI protocol).
                let twin_paths: Vec<&Path> = chunk.iter().map(|q| q.clean.as_path()).collect();
                let twins = reader.decode(&twin_paths)?;
                let twin_images = net.project_all(&twins);
                let sums = seen
                    .par_iter()
                    .zip(&twin_images)
                    .map(|(a, b)| ssim::ssim(a, b))
                    .collect::<Result<Vec<_>, _>>()?;
                sums.into_iter().for_each(|s| ssim_sum.add(s));
                let missing: Vec<usize> = (0..chunk.len())
                    .filter(|&i| {
                        !db_index
                            .contains_key(&(chunk[i].entry.sequence.as_str(), chunk[i].entry.frame))
                    })
                    .collect();
                let missing_images: Vec<_> =
                    missing.iter().map(|&i| twin_images[i].clone()).collect();
                let mut described = net.describe_images(&missing_images, false)?.into_iter();
                for q in chunk {
                    match db_index.get(&(q.entry.sequence.as_str(), q.entry.frame)) {
                        Some(&i) => clean.push(database[i][..learned_dim].to_vec()),
                        None => clean.push(described.next().unwrap_or_default()),
                    }
                }
            }
            Describer::ScanContext(sc) => {
                let t = Instant::now();
                queries.extend(sc.describe_batch(&clouds)?);
                lap(&mut clock.describe.0, t);
                clock.describe.1 += chunk.len();
            }
        }
        progress(Progress::Advance(chunk.len()));
    }

    let db_positions: Vec<_> = plan.database.iter().map(|e| e.position).collect();
    let q_positions: Vec<_> = plan.queries.iter().map(|q| q.entry.position).collect();
    let db_frames: Vec<u32> = plan.database.iter().map(|e| e.frame).collect();
    let q_frames: Vec<u32> = plan.queries.iter().map(|q| q.entry.frame).collect();
    let protocol = Protocol::new(
        &q_positions,
        &db_positions,
        plan.radius,
        plan.exclude_recent.map(|r| (r, db_frames.as_slice())),
    );
    let depth = metrics::depth(protocol.database, options.curve);
    let t = Instant::now();
    let (ranking, restored_share) = match &describer {
        Describer::Learned(net, fusion) => {
            // As a map ranks: the index's order of the keys, its nearest re-ranked by the
            // exact comparison where there is one (a grid, or the fusion with Scan Context).
            let ranker: &(dyn Rank + Sync) = match fusion {
                Some(fusion) => fusion,
                None => net.ranking(),
            };
            let ranking = rank_rows(ranker, &queries, &database, &protocol, depth);
            match options.mode {
                Mode::Auto => {
                    let first = rank_rows(ranker, &as_sent, &database, &protocol, depth);
                    let (ranking, restored) = auto(first, ranking, ranker.threshold());
                    (ranking, Some(restored))
                }
                _ => (ranking, None),
            }
        }
        Describer::ScanContext(sc) => (
            metrics::rank_by(&protocol, depth, |q, m| {
                f64::from(sc.distance(&queries[q], &database[m]).distance)
            }),
            None,
        ),
    };
    let rank_ms_per_query = 1e3 * t.elapsed().as_secs_f64() / plan.queries.len().max(1) as f64;
    let place = metrics::place_recognition(&ranking, &protocol, options.curve);
    let learned = matches!(describer, Describer::Learned(..));
    let to3 = |v: &nalgebra::Vector3<f64>| [v.x, v.y, v.z];
    Ok(Evaluation {
        config,
        database: plan.database.len(),
        queries: plan.queries.len(),
        place,
        ssim: learned.then(|| ssim_sum.mean()),
        fss: learned.then(|| {
            let restored: Vec<Vec<f32>> = queries
                .iter()
                .zip(&clean)
                .map(|(q, c)| q[..c.len()].to_vec())
                .collect();
            metrics::fss(&restored, &clean)
        }),
        restored_share,
        timing: StageTimes {
            decode_ms: Clock::per_scan(clock.decode),
            project_ms: Clock::per_scan(clock.project),
            ldr_ms: Clock::per_scan(clock.ldr),
            describe_ms: Clock::per_scan(clock.describe),
            rank_ms_per_query,
        },
        database_descriptors: database,
        query_descriptors: queries,
        clean_descriptors: clean,
        positions: Positions {
            database: db_positions.iter().map(to3).collect(),
            queries: q_positions.iter().map(to3).collect(),
            database_frames: db_frames,
            query_frames: q_frames,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_keeps_a_query_that_matches_as_it_came_and_else_the_nearer_of_both_passes() {
        // Matches as it came; restored into a match; found nothing as it came; restored
        // farther; restored nearer, though still no match.
        let as_sent = vec![
            vec![Some((3, 0.2))],
            vec![Some((4, 0.9))],
            vec![None],
            vec![Some((8, 0.7))],
            vec![Some((10, 0.9))],
        ];
        let restored = vec![
            vec![Some((5, 0.1))],
            vec![Some((6, 0.5))],
            vec![Some((7, 0.4))],
            vec![Some((9, 0.8))],
            vec![Some((11, 0.7))],
        ];
        let (ranking, share) = auto(as_sent, restored, 0.5);
        assert_eq!(
            ranking,
            vec![
                vec![Some((3, 0.2))],
                vec![Some((6, 0.5))],
                vec![Some((7, 0.4))],
                vec![Some((8, 0.7))],
                vec![Some((11, 0.7))]
            ]
        );
        assert!((share - 3.0 / 5.0).abs() < 1e-12);
    }
}
