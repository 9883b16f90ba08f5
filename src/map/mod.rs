//! Maps: described scans with their poses, searchable by descriptor, kept across restarts.
//!
//! A directory of maps ([`Maps`]) holds one SQLite store for every map in it and one
//! faiss index per map:
//!
//! ```text
//! MAPDIR/store.sqlite         maps (spec, the graphs that described them), scans (frame id,
//!                             sequence, frame, time, pose, key, descriptor), kept points
//! MAPDIR/snapshots/NAME.json  which store state the snapshot below covers, and its checksum
//! MAPDIR/snapshots/NAME-SEQ.faiss
//! ```
//!
//! The store is the truth: every scan's key (the vector the index searches) is in it, so
//! an index can always be rebuilt. An add or remove is one SQLite transaction (WAL,
//! synchronous FULL: an acknowledged change survives kill -9), and the index is changed
//! before that transaction commits; when the index cannot follow, the transaction rolls
//! back and the index is rebuilt from the store. Snapshots of the index are written aside
//! and renamed into place ([`Maps::snapshot`]); on open, a snapshot is used only when its
//! sidecar names exactly the store's current state, and otherwise the index is rebuilt.
//! Index and store therefore never disagree about which scans a map holds.
//!
//! Keys are L2-normalised on the way in, so the index's L2 distance is a cosine distance;
//! searches report `1 - cosine` (the squared L2 distance over 2), in [0, 2].
//!
//! ```no_run
//! use itdnet::map::{MapSpec, Maps, Place, Scan};
//! let mut maps = Maps::create_or_open("out/maps".as_ref())?;
//! maps.ensure_map("kitti-00", &MapSpec::exact("itdnet", 256))?;
//! let place = Place {
//!     frame_id: "00/000000".into(),
//!     sequence: "00".into(),
//!     frame: 0,
//!     timestamp: 0.0,
//!     pose: [1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1.],
//! };
//! maps.add("kitti-00", &[Scan { place, key: vec![1.0; 256], descriptor: None, cloud: None }])?;
//! let hits = maps.search("kitti-00", &vec![1.0; 256], 5)?;
//! assert_eq!(hits[0].place.frame_id, "00/000000");
//! maps.close()?;
//! # Ok::<(), itdnet::map::MapError>(())
//! ```

pub mod index;
mod maps;
mod omp;
mod snapshot;
mod store;

use std::path::PathBuf;
use std::sync::Arc;

use serde::Serialize;
use thiserror::Error;

use crate::fsutil::IoError;
use crate::lidar::cloud::PointCloud;
use crate::lidar::source::ScanSource;

pub use index::IndexSpec;
pub use maps::{AddReport, Maps, lock};

/// What a map name may be: the API's map id (`^[A-Za-z0-9_-]{1,64}$`), so that every map,
/// however made, can be reached at `/v1/maps/{id}`.
pub const NAME_RULE: &str = "a map name is 1 to 64 letters, digits, '_' or '-'";

/// Whether `name` follows [`NAME_RULE`].
pub fn valid_name(name: &str) -> bool {
    (1..=64).contains(&name.len())
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
}

/// A match threshold calibrated on a map's own revisits (`itdnet map calibrate`,
/// [`crate::place::calibrate`]): the map's queries are decided by it in place of the
/// descriptor's.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct Calibration {
    /// Top-1 distances at or below it are a match.
    pub threshold: f32,
    /// The precision it was calibrated at: of the map's scans whose nearest other place
    /// is within the threshold, at least this share found a revisit of theirs.
    pub precision: f64,
    /// The share of the map's scans with a revisit that found one within the threshold.
    pub recall: f64,
    /// The map's scans with a revisit in it (each pair of a revisit counts from both
    /// sides).
    pub revisits: usize,
    /// A revisit's distance in metres.
    pub radius_m: f64,
    /// Scans of the same sequence this many frames apart or fewer are no revisit.
    pub exclude_recent: u32,
}

/// How a map describes and indexes its scans; fixed when the map is created, except
/// `graphs`, which [`Maps::redescribe`] changes, and `calibration`, which
/// [`Maps::set_calibration`] sets.
#[derive(Clone, Debug, PartialEq)]
pub struct MapSpec {
    /// The descriptor's name ([`crate::descriptor::by_name`]).
    pub descriptor: String,
    /// Length of each scan's key.
    pub dim: usize,
    /// The faiss index.
    pub index: IndexSpec,
    /// The sha256 of the graph whose output the map stores (a learned descriptor's LPR);
    /// `None` for a training-free descriptor, and for a map made before maps recorded it.
    pub graphs: Option<String>,
    /// Whether the map keeps each scan's points beside its descriptor, so that it can be
    /// described again with other graphs.
    pub keeps_scans: bool,
    /// The sensor that took its scans and the scale of their intensities: what a query's
    /// scan must fit ([`crate::lidar::source::fit`]).
    pub source: ScanSource,
    /// The map's own match threshold, if it was calibrated (cleared when it is described
    /// again by other graphs).
    pub calibration: Option<Calibration>,
}

/// What differs between a map's spec and one asked for, field by field.
fn spec_differences(existing: &MapSpec, requested: &MapSpec) -> String {
    let both = |field: fn(&MapSpec) -> String| [field(existing), field(requested)];
    let fields = [
        ("descriptor", both(|s| s.descriptor.clone())),
        ("key length", both(|s| s.dim.to_string())),
        ("index", both(|s| s.index.to_string())),
        ("keep_scans", both(|s| s.keeps_scans.to_string())),
        (
            "sensor",
            both(|s| {
                format!(
                    "{} (intensity scale {})",
                    s.source.sensor.name(),
                    s.source.intensity_scale
                )
            }),
        ),
    ];
    (fields.into_iter())
        .filter(|(_, [has, asked])| has != asked)
        .map(|(field, [has, asked])| format!("{field} {has}, not {asked}"))
        .collect::<Vec<_>>()
        .join(", ")
}

impl MapSpec {
    /// A map searched exactly (faiss `IDMap2,Flat`), of a training-free descriptor, that
    /// keeps no scans, of KITTI's scans.
    pub fn exact(descriptor: &str, dim: usize) -> Self {
        Self {
            descriptor: descriptor.to_owned(),
            dim,
            index: IndexSpec::exact(),
            graphs: None,
            keeps_scans: false,
            source: ScanSource::default(),
            calibration: None,
        }
    }

    /// Whether scans described by `graphs` (a graph's sha256, `None` for a training-free
    /// descriptor) may be searched against this map or added to it: a map records the
    /// graphs that described it, and descriptors of other graphs are not comparable with
    /// its own. A map that records none (made before maps recorded them) is taken on trust.
    pub fn check_graphs(&self, map: &str, graphs: Option<&str>) -> Result<(), MapError> {
        match (self.graphs.as_deref(), graphs) {
            (Some(made_by), given) if given != Some(made_by) => Err(MapError::OtherGraphs {
                map: map.to_owned(),
                made_by: made_by.to_owned(),
                given: given.unwrap_or("none").to_owned(),
            }),
            _ => Ok(()),
        }
    }
}

/// Where a scan was taken: what a search answers with.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Place {
    /// The client's id for the scan, unique within a map; adding it again changes nothing.
    pub frame_id: String,
    /// The sequence (drive) the scan belongs to.
    pub sequence: String,
    /// The scan's index in its sequence.
    pub frame: u32,
    /// Seconds, as the dataset counts them.
    pub timestamp: f64,
    /// LiDAR to world, 4 x 4 row-major.
    pub pose: [f64; 16],
}

/// A described scan to add to a map.
#[derive(Clone, Debug, PartialEq)]
pub struct Scan {
    /// Where it was taken.
    pub place: Place,
    /// The vector the index searches (normalised by the map).
    pub key: Vec<f32>,
    /// The full descriptor for re-ranking, when the key is not all of it (Scan Context's
    /// matrix beside its ring key); `None` for a descriptor that is its own key.
    pub descriptor: Option<Vec<f32>>,
    /// The scan's points, which a map that keeps its scans stores (and requires) and
    /// another map ignores; searches never read them back.
    pub cloud: Option<Arc<PointCloud>>,
}

/// A scan's key and its whole descriptor, where the key is not all of it ([`Scan::key`],
/// [`Scan::descriptor`]).
pub type Description = (Vec<f32>, Option<Vec<f32>>);

/// One search result.
#[derive(Clone, Debug, PartialEq)]
pub struct Hit {
    /// The scan found.
    pub place: Place,
    /// `1 - cosine` between the query's key and the scan's.
    pub distance: f32,
    /// The scan's full descriptor, if it has one beside its key.
    pub descriptor: Option<Vec<f32>>,
}

/// Why a map operation failed; every variant names the map, file or scan concerned.
#[derive(Debug, Error)]
pub enum MapError {
    /// SQLite failed on the store.
    #[error("map store {path}: {cause}")]
    Store {
        /// The store file.
        path: PathBuf,
        /// The cause.
        #[source]
        cause: rusqlite::Error,
    },
    /// The store cannot be used as it is; nothing was changed.
    #[error("map store {path} is unusable: {reason}")]
    StoreUnusable {
        /// The store file.
        path: PathBuf,
        /// What is wrong, and what to do.
        reason: String,
    },
    /// A file or folder could not be read or written.
    #[error(transparent)]
    Io(#[from] IoError),
    /// Another process has the map directory open.
    #[error("{path} is in use by another process (it holds the lock on this map directory)")]
    Locked {
        /// The lock file.
        path: PathBuf,
    },
    /// faiss refused an operation on a map's index.
    #[error("map '{map}': faiss {operation}: {cause}")]
    Index {
        /// The map.
        map: String,
        /// What was being done.
        operation: &'static str,
        /// The cause.
        #[source]
        cause: faiss::error::Error,
    },
    /// No map has this name.
    #[error("no map '{name}' (maps here: {known})")]
    NoSuchMap {
        /// The name asked for.
        name: String,
        /// The maps there are, comma-separated.
        known: String,
    },
    /// The map was described by other graphs than the ones given: their descriptors are
    /// not comparable.
    #[error(
        "map '{map}' was described by the graphs with sha256 {made_by}, not by these \
         ({given}): serve the graphs that made it, or describe it again with these \
         (`itdnet map redescribe`, for a map that keeps its scans)"
    )]
    OtherGraphs {
        /// The map.
        map: String,
        /// The sha256 of the graph that described it.
        made_by: String,
        /// The sha256 of the graph given ("none" for a training-free descriptor).
        given: String,
    },
    /// The map keeps no scans, so it cannot be described again.
    #[error(
        "map '{map}' keeps no scans, so it cannot be described again: build it again \
         from its sequence, created to keep its scans (`--keep-scans`, or `keep_scans` in the API)"
    )]
    NoKeptScans {
        /// The map.
        map: String,
    },
    /// A map of this name exists with another spec.
    #[error("map '{name}' exists with {}", spec_differences(.existing, .requested))]
    SpecMismatch {
        /// The map.
        name: String,
        /// Its spec.
        existing: Box<MapSpec>,
        /// The spec asked for.
        requested: Box<MapSpec>,
    },
    /// A map name or spec is not acceptable.
    #[error("map '{name}': {reason}")]
    BadSpec {
        /// The map.
        name: String,
        /// What is wrong.
        reason: String,
    },
    /// A key or query is not acceptable.
    #[error("map '{map}', {what}: {reason}")]
    BadVector {
        /// The map.
        map: String,
        /// The scan's frame id, or "query".
        what: String,
        /// What is wrong.
        reason: String,
    },
    /// A frame id already in the map was sent again with other contents.
    #[error("map '{map}': frame id '{frame_id}' is already in the map with other contents")]
    Conflict {
        /// The map.
        map: String,
        /// The frame id.
        frame_id: String,
    },
    /// The map's index could not be rebuilt, after a failed change or when the directory
    /// was opened; it answers no query until the directory is opened again.
    #[error("map '{map}' is unavailable: {reason}")]
    Unavailable {
        /// The map.
        map: String,
        /// Why.
        reason: String,
    },
}

impl MapError {
    /// Whether the disk was full: the store or a file could not grow. Nothing was changed
    /// (the store's transaction rolled back), and the same request can succeed later.
    pub fn is_disk_full(&self) -> bool {
        match self {
            MapError::Store {
                cause: rusqlite::Error::SqliteFailure(e, _),
                ..
            } => e.code == rusqlite::ErrorCode::DiskFull,
            MapError::Io(e) => e.source.kind() == std::io::ErrorKind::StorageFull,
            _ => false,
        }
    }
}
