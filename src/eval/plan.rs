//! Which scans an evaluation compares: the database (clean scans, described by the LPR)
//! and the queries (weather scans, with the clean twin of each), their positions, and the
//! protocol's radius and recent-frame exclusion (`../shared/reference/ITDNET.md`).
//!
//! - `kitti`: one sequence revisiting itself. Database = its clean scans; queries = the
//!   same frames under weather; query i may match frames j < i - 50; 5 m.
//! - `apollo`: database = the clean run `00`, queries = the degraded run `01` (another
//!   day); every database scan may match; 5 m.
//! - `boreas`: database = the clean run `00`; queries = the snowed run `01` (easy: the
//!   forward traversal) or `01` and the reverse run `02` (hard: both directions); 15 m.
//!
//! The clean tree is a KITTI-layout root (`DIR/sequences/NN/...`, as `itdnet simulate`
//! writes it); the weather tree is one run of `itdnet weather-twin` or `itdnet weather`
//! (see [`weather_tree`]). Positions are the protocol's (the left camera's,
//! [`pose::protocol_position`]), from the clean tree's poses and calibration.

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use serde::Serialize;

use super::EvalError;
use crate::lidar::kitti::{self, KittiSequence};
use crate::lidar::pose;

/// The evaluation protocols of the paper.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ProtocolKind {
    /// Weather-KITTI: same-sequence revisits.
    Kitti,
    /// Weather-Apollo: database run against query run.
    Apollo,
    /// Boreas: clean run against a snowed run (easy) or two (hard).
    Boreas,
}

/// Boreas's two query sets.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum BoreasSplit {
    /// The forward traversal only.
    #[default]
    Easy,
    /// Both directions.
    Hard,
}

/// The weather of the queries.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum QueryWeather {
    /// The clean scans themselves (the upper bound).
    Clean,
    /// Fog.
    Fog,
    /// Rain.
    Rain,
    /// Snow.
    Snow,
}

impl QueryWeather {
    /// The name in folder names and tables.
    pub fn name(self) -> &'static str {
        match self {
            QueryWeather::Clean => "clean",
            QueryWeather::Fog => "fog",
            QueryWeather::Rain => "rain",
            QueryWeather::Snow => "snow",
        }
    }
}

impl ProtocolKind {
    /// The name in tables.
    pub fn name(self) -> &'static str {
        match self {
            ProtocolKind::Kitti => "kitti",
            ProtocolKind::Apollo => "apollo",
            ProtocolKind::Boreas => "boreas",
        }
    }

    /// The true-match radius, metres.
    pub fn radius(self) -> f64 {
        match self {
            ProtocolKind::Kitti | ProtocolKind::Apollo => 5.0,
            ProtocolKind::Boreas => 15.0,
        }
    }

    /// Frames excluded before each query (same-sequence protocols only).
    pub fn exclude_recent(self) -> Option<u32> {
        match self {
            ProtocolKind::Kitti => Some(50),
            ProtocolKind::Apollo | ProtocolKind::Boreas => None,
        }
    }

    /// The database sequence when none is given.
    pub fn default_database(self) -> &'static str {
        "00"
    }

    /// The query sequences when none are given (`seq`: the database sequence).
    pub fn default_queries(self, seq: &str, split: BoreasSplit) -> Vec<String> {
        match (self, split) {
            (ProtocolKind::Kitti, _) => vec![seq.to_owned()],
            (ProtocolKind::Apollo, _) | (ProtocolKind::Boreas, BoreasSplit::Easy) => {
                vec!["01".into()]
            }
            (ProtocolKind::Boreas, BoreasSplit::Hard) => vec!["01".into(), "02".into()],
        }
    }
}

/// `FromStr` from the names of `ALL`, for the command line (the library has no clap).
macro_rules! from_names {
    ($ty:ty, [$($v:expr),+]) => {
        impl $ty {
            /// Every value.
            pub const ALL: &'static [$ty] = &[$($v),+];
        }

        impl std::str::FromStr for $ty {
            type Err = String;

            fn from_str(s: &str) -> Result<Self, Self::Err> {
                Self::ALL.iter().copied().find(|v| v.name() == s).ok_or_else(|| {
                    let known: Vec<&str> = Self::ALL.iter().map(|v| v.name()).collect();
                    format!("unknown value '{s}' (known: {})", known.join(", "))
                })
            }
        }

        impl std::fmt::Display for $ty {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}

from_names!(
    ProtocolKind,
    [
        ProtocolKind::Kitti,
        ProtocolKind::Apollo,
        ProtocolKind::Boreas
    ]
);
from_names!(BoreasSplit, [BoreasSplit::Easy, BoreasSplit::Hard]);
from_names!(
    QueryWeather,
    [
        QueryWeather::Clean,
        QueryWeather::Fog,
        QueryWeather::Rain,
        QueryWeather::Snow
    ]
);
pub(crate) use from_names;

impl BoreasSplit {
    /// The name in tables.
    pub fn name(self) -> &'static str {
        match self {
            BoreasSplit::Easy => "easy",
            BoreasSplit::Hard => "hard",
        }
    }
}

/// One scan of the database.
#[derive(Clone, Debug)]
pub struct Entry {
    /// Its sequence.
    pub sequence: String,
    /// Its frame number.
    pub frame: u32,
    /// The scan file.
    pub path: PathBuf,
    /// The protocol position (metres).
    pub position: Vector3<f64>,
}

/// One query: the scan searched with, and its clean twin (the same frame, clean tree).
#[derive(Clone, Debug)]
pub struct Query {
    /// The scan searched with, and where it was taken.
    pub entry: Entry,
    /// The clean scan of the same sequence and frame.
    pub clean: PathBuf,
}

/// What an evaluation compares.
#[derive(Clone, Debug)]
pub struct Plan {
    /// The clean database scans.
    pub database: Vec<Entry>,
    /// The queries.
    pub queries: Vec<Query>,
    /// True-match radius, metres.
    pub radius: f64,
    /// Query i may match only database frames j < i - this (same-sequence protocols).
    pub exclude_recent: Option<u32>,
}

/// The folder of a weather run holding `sequences/`: `root` itself when it holds one,
/// else `root/test/KIND_mixed` (what `itdnet weather-twin --out root` writes), else
/// `root/KIND_mixed`. A run whose `weather.json` records another weather is refused (real
/// weather scans, with no record, are taken as they are).
pub fn weather_tree(root: &Path, weather: QueryWeather) -> Result<PathBuf, EvalError> {
    let mixed = format!("{}_mixed", weather.name());
    let candidates = [
        root.to_owned(),
        root.join("test").join(&mixed),
        root.join(&mixed),
    ];
    let tree = candidates
        .iter()
        .find(|c| c.join("sequences").is_dir())
        .cloned()
        .ok_or_else(|| EvalError::NoWeatherTree {
            looked: candidates
                .iter()
                .map(|c| c.join("sequences").display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
        })?;
    refuse_other_weather(&tree.join("weather.json"), weather)?;
    Ok(tree)
}

fn refuse_other_weather(record: &Path, weather: QueryWeather) -> Result<(), EvalError> {
    let Ok(text) = std::fs::read_to_string(record) else {
        return Ok(());
    };
    let parsed: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
    let mut kinds: Vec<&str> = (parsed["run"]["levels"].as_array().into_iter().flatten())
        .filter_map(|level| level["weather"]["kind"].as_str())
        .collect();
    kinds.dedup();
    if kinds.is_empty() || kinds == [weather.name()] {
        return Ok(());
    }
    Err(EvalError::OtherWeather {
        path: record.to_owned(),
        recorded: kinds.join(", "),
        asked: weather.name().into(),
    })
}

/// The frames of a sequence with their protocol positions, every `stride`-th.
fn frames(root: &Path, seq: &str, stride: usize) -> Result<Vec<Entry>, EvalError> {
    let sequence = KittiSequence::open(root, seq)?;
    let calib = root.join("sequences").join(seq).join("calib.txt");
    let tr = pose::read_kitti_calib(&calib)?;
    let tr_inv = tr.try_inverse().ok_or_else(|| EvalError::Calibration {
        path: calib.clone(),
    })?;
    Ok(sequence
        .frames
        .iter()
        .step_by(stride.max(1))
        .map(|f| Entry {
            sequence: seq.to_owned(),
            frame: f.index,
            path: f.path.clone(),
            position: pose::protocol_position(&f.pose, &tr, &tr_inv),
        })
        .collect())
}

/// What [`plan`] needs.
#[derive(Clone, Debug)]
pub struct PlanOptions<'a> {
    /// The protocol.
    pub protocol: ProtocolKind,
    /// The clean tree.
    pub clean: &'a Path,
    /// The weather tree of the queries; `None` for clean queries.
    pub weather: Option<&'a Path>,
    /// The database sequence.
    pub seq: &'a str,
    /// The query sequences.
    pub query_seqs: &'a [String],
    /// Every `stride`-th frame of each sequence.
    pub stride: usize,
    /// The radius, metres, if not the protocol's.
    pub radius: Option<f64>,
    /// The recent-frame exclusion, if not the protocol's (kitti only).
    pub exclude_recent: Option<u32>,
}

/// The database and queries of an evaluation.
pub fn plan(options: &PlanOptions) -> Result<Plan, EvalError> {
    let protocol = options.protocol;
    if protocol == ProtocolKind::Kitti && options.query_seqs != [options.seq.to_owned()] {
        // The recent-frame exclusion compares frame numbers of one sequence.
        return Err(EvalError::Options(format!(
            "the kitti protocol queries the database sequence itself ({}), not {}",
            options.seq,
            options.query_seqs.join(", ")
        )));
    }
    if let Some(r) = options.radius
        && !(r.is_finite() && r > 0.0)
    {
        return Err(EvalError::Options(format!(
            "--radius {r}: a true-match radius is a positive number of metres"
        )));
    }
    if options.exclude_recent.is_some() && protocol != ProtocolKind::Kitti {
        return Err(EvalError::Options(
            "--exclude-recent: only the kitti protocol excludes recent frames (its queries \
             are the database's own)"
                .into(),
        ));
    }
    let seqs = options.query_seqs;
    if let Some(seq) =
        (seqs.iter().enumerate()).find_map(|(n, s)| seqs[..n].contains(s).then_some(s))
    {
        return Err(EvalError::Options(format!(
            "--query-seq names {seq} twice: each query sequence counts once"
        )));
    }
    let radius = options.radius.unwrap_or_else(|| protocol.radius());
    let mut database = frames(options.clean, options.seq, options.stride)?;
    let mut queries = Vec::new();
    for seq in options.query_seqs {
        let clean = if seq == options.seq {
            database.clone()
        } else {
            frames(options.clean, seq, options.stride)?
        };
        let degraded = match options.weather {
            Some(tree) => Some(kitti::scans(tree, seq)?),
            None => None,
        };
        for entry in clean {
            let path = match &degraded {
                None => entry.path.clone(),
                Some(scans) => match scans.get(&entry.frame) {
                    Some(path) => path.clone(),
                    None => continue,
                },
            };
            queries.push(Query {
                clean: entry.path.clone(),
                entry: Entry { path, ..entry },
            });
        }
    }
    let exclude_recent = match protocol {
        ProtocolKind::Kitti => {
            // The same frames on both sides: a database frame without a weather scan
            // leaves too.
            let kept: std::collections::BTreeSet<u32> =
                queries.iter().map(|q| q.entry.frame).collect();
            database.retain(|e| kept.contains(&e.frame));
            Some(
                options
                    .exclude_recent
                    .or(protocol.exclude_recent())
                    .unwrap_or(50),
            )
        }
        _ => None,
    };
    if queries.is_empty() {
        return Err(EvalError::NoQueries {
            seqs: options.query_seqs.join(", "),
        });
    }
    Ok(Plan {
        database,
        queries,
        radius,
        exclude_recent,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weather_tree_finds_the_twin_run_of_the_kind_or_says_where_it_looked() {
        let root = tempfile::tempdir().unwrap();
        let run = root.path().join("test/snow_mixed");
        std::fs::create_dir_all(run.join("sequences")).unwrap();
        assert_eq!(weather_tree(root.path(), QueryWeather::Snow).unwrap(), run);
        // A run folder given directly is taken as it is.
        assert_eq!(weather_tree(&run, QueryWeather::Fog).unwrap(), run);
        // Unless its record says it is another weather's.
        std::fs::write(
            run.join("weather.json"),
            r#"{"run": {"levels": [{"weather": {"kind": "snow"}}]}}"#,
        )
        .unwrap();
        assert_eq!(weather_tree(&run, QueryWeather::Snow).unwrap(), run);
        let err = weather_tree(&run, QueryWeather::Fog).unwrap_err();
        assert!(
            err.to_string()
                .contains("records a run of snow, not of --weather fog"),
            "{err}"
        );
        let err = weather_tree(root.path(), QueryWeather::Fog).unwrap_err();
        assert!(
            err.to_string().contains("test/fog_mixed/sequences"),
            "{err}"
        );
    }

    #[test]
    fn protocols_have_the_papers_radius_exclusion_and_queries() {
        assert_eq!(ProtocolKind::Kitti.radius(), 5.0);
        assert_eq!(ProtocolKind::Kitti.exclude_recent(), Some(50));
        assert_eq!(ProtocolKind::Boreas.radius(), 15.0);
        assert_eq!(
            ProtocolKind::Boreas.default_queries("00", BoreasSplit::Hard),
            ["01", "02"]
        );
        assert_eq!(
            ProtocolKind::Apollo.default_queries("00", BoreasSplit::Easy),
            ["01"]
        );
        assert_eq!("boreas".parse::<ProtocolKind>(), Ok(ProtocolKind::Boreas));
        assert!(
            "nuscenes"
                .parse::<ProtocolKind>()
                .unwrap_err()
                .contains("kitti, apollo, boreas")
        );
    }

    #[test]
    fn a_radius_that_is_no_distance_a_stray_exclusion_and_a_repeated_query_sequence_are_refused() {
        let root = tempfile::tempdir().unwrap();
        let options = |protocol, query_seqs: &'static [&'static str], radius, exclude_recent| {
            let query_seqs: Vec<String> = query_seqs.iter().map(|s| s.to_string()).collect();
            let err = plan(&PlanOptions {
                protocol,
                clean: root.path(),
                weather: None,
                seq: "00",
                query_seqs: &query_seqs,
                stride: 1,
                radius,
                exclude_recent,
            })
            .unwrap_err();
            assert!(matches!(err, EvalError::Options(_)), "{err}");
            err.to_string()
        };
        for radius in [f64::NAN, -1.0, 0.0, f64::INFINITY] {
            let err = options(ProtocolKind::Kitti, &["00"], Some(radius), None);
            assert!(err.contains("a positive number of metres"), "{err}");
        }
        let err = options(ProtocolKind::Apollo, &["01"], None, Some(50));
        assert!(err.contains("only the kitti protocol"), "{err}");
        let err = options(ProtocolKind::Apollo, &["01", "02", "01"], None, None);
        assert!(err.contains("names 01 twice"), "{err}");
    }

    #[test]
    fn a_weather_tree_of_scans_alone_gives_the_queries_it_holds() {
        let clean = tempfile::tempdir().unwrap();
        let dir = clean.path().join("sequences/00");
        std::fs::create_dir_all(dir.join("velodyne")).unwrap();
        std::fs::write(dir.join("calib.txt"), "Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
        let pose = |x: f64| format!("1 0 0 {x} 0 1 0 0 0 0 1 0\n");
        std::fs::write(dir.join("poses.txt"), pose(0.0) + &pose(1.0)).unwrap();
        std::fs::write(dir.join("times.txt"), "0.0\n0.1\n").unwrap();
        let weather = tempfile::tempdir().unwrap();
        let scans = weather.path().join("sequences/00/velodyne");
        std::fs::create_dir_all(&scans).unwrap();
        for frame in ["000000.bin", "000001.bin"] {
            std::fs::write(dir.join("velodyne").join(frame), [0u8; 16]).unwrap();
        }
        std::fs::write(scans.join("000001.bin"), [0u8; 16]).unwrap();
        let plan = plan(&PlanOptions {
            protocol: ProtocolKind::Kitti,
            clean: clean.path(),
            weather: Some(weather.path()),
            seq: "00",
            query_seqs: &["00".to_owned()],
            stride: 1,
            radius: None,
            exclude_recent: None,
        })
        .unwrap();
        // The KITTI protocol keeps the same frames on both sides.
        let database: Vec<_> = plan.database.iter().map(|e| e.frame).collect();
        assert_eq!(database, [1]);
        let queries: Vec<_> = plan.queries.iter().map(|q| &q.entry.path).collect();
        assert_eq!(queries, [&scans.join("000001.bin")]);
    }

    #[test]
    fn kitti_refuses_queries_from_another_sequence() {
        let root = tempfile::tempdir().unwrap();
        let err = plan(&PlanOptions {
            protocol: ProtocolKind::Kitti,
            clean: root.path(),
            weather: None,
            seq: "00",
            query_seqs: &["07".to_owned()],
            stride: 1,
            radius: None,
            exclude_recent: None,
        })
        .unwrap_err();
        assert!(matches!(err, EvalError::Options(_)), "{err}");
    }
}
