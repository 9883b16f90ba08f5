//! Degrading files: one scan, or a whole dataset in the KITTI layout.
//!
//! In: `ROOT/sequences/NN/velodyne/FRAME.bin` (any sequence names, any number of frames).
//! Out: `OUT/NAME/sequences/NN/velodyne/FRAME.bin` and `labels/FRAME.label` (one
//! little-endian u32 per point, SemanticKITTI style), the sequence's `poses.txt`,
//! `calib.txt` and `times.txt` copied, and `OUT/NAME/weather.json` with every parameter,
//! written first with `"complete": false` and last with the counts per sequence: its
//! `pending` lists the sequences a run began and did not finish, and it is complete when
//! none is (an interrupted run). A run of some sequences keeps the counts of the others.
//! A run is one weather for every scan, or a mix: each scan then draws one of its levels,
//! listed per sequence in `severity.txt`. Each scan's seed derives from the run's seed and
//! the scan's sequence and frame ([`scan_seed`]), so a scan is degraded the same way
//! whatever else is processed with it and in whatever order; scans run in parallel.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::{Degraded, LABEL_WEATHER, Sensor, Weather, WeatherError, apply};
use crate::figure::FigureError;
use crate::fsutil::IoError;
use crate::lidar::points::{self, Format, Limits, PointCloud, PointsError};
use crate::progress::{Progress, Report};

/// Files a sequence folder may hold beside its scans; copied as they are.
const SEQUENCE_FILES: [&str; 3] = ["poses.txt", "calib.txt", "times.txt"];

/// Why degrading files failed.
#[derive(Debug, Error)]
pub enum DatasetError {
    /// A file or folder could not be read or written.
    #[error(transparent)]
    Io(#[from] IoError),
    /// The input holds no scan where the KITTI layout puts them.
    #[error("{path}: no scans found (expected sequences/NN/velodyne/*.bin){detail}")]
    NoScans {
        /// The dataset root.
        path: PathBuf,
        /// What was looked for, when a selection narrowed the search.
        detail: String,
    },
    /// A scan could not be decoded.
    #[error(transparent)]
    Points(#[from] PointsError),
    /// A scan could not be degraded.
    #[error("{path}: {cause}")]
    Weather {
        /// The scan.
        path: PathBuf,
        /// The cause.
        #[source]
        cause: WeatherError,
    },
    /// A figure could not be written.
    #[error(transparent)]
    Figure(#[from] FigureError),
    /// The output folder cannot take this run.
    #[error("{path}: {reason}")]
    Refused {
        /// The run's folder.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// One scan of a dataset.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Scan {
    /// Sequence folder name, e.g. `00`.
    pub sequence: String,
    /// File stem, e.g. `000042`.
    pub frame: String,
    /// The `.bin` file.
    pub path: PathBuf,
}

/// Which scans of a dataset to take.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Selection {
    /// Only these sequences (`None`: all).
    pub sequences: Option<Vec<String>>,
    /// Every `every`-th frame of a sequence (1: all).
    pub every: usize,
    /// At most this many frames per sequence, after `every` (`None`: no limit).
    pub limit: Option<usize>,
}

impl Default for Selection {
    fn default() -> Self {
        Self {
            sequences: None,
            every: 1,
            limit: None,
        }
    }
}

fn sorted_entries(dir: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let mut entries = std::fs::read_dir(dir)
        .map_err(IoError::at(dir))?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<Vec<_>, _>>()
        .map_err(IoError::at(dir))?;
    entries.sort();
    Ok(entries)
}

/// The scans of the dataset at `root` that `selection` picks, in sequence and frame order.
/// A sequence without a `velodyne` folder is skipped.
pub fn find_scans(root: &Path, selection: &Selection) -> Result<Vec<Scan>, DatasetError> {
    let mut scans = Vec::new();
    for dir in sorted_entries(&root.join("sequences"))? {
        let sequence = dir
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned();
        let wanted = selection
            .sequences
            .as_ref()
            .is_none_or(|s| s.contains(&sequence));
        let velodyne = dir.join("velodyne");
        if !wanted || !velodyne.is_dir() {
            continue;
        }
        let bins = sorted_entries(&velodyne)?
            .into_iter()
            .filter(|p| p.extension().is_some_and(|e| e == "bin"))
            .step_by(selection.every.max(1))
            .take(selection.limit.unwrap_or(usize::MAX));
        for path in bins {
            let frame = path
                .file_stem()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned();
            scans.push(Scan {
                sequence: sequence.clone(),
                frame,
                path,
            });
        }
    }
    if scans.is_empty() {
        let detail = selection
            .sequences
            .as_ref()
            .map(|s| format!(" for sequences {}", s.join(", ")))
            .unwrap_or_default();
        return Err(DatasetError::NoScans {
            path: root.to_owned(),
            detail,
        });
    }
    Ok(scans)
}

/// The seed of one scan: FNV-1a over its sequence and frame names, mixed with the run's
/// seed by SplitMix64's finaliser.
pub fn scan_seed(seed: u64, sequence: &str, frame: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in sequence.bytes().chain([b'/']).chain(frame.bytes()) {
        h = (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3);
    }
    let mut z = seed ^ h;
    for _ in 0..2 {
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
    }
    z
}

/// One named level of a run: a severity, or one value of a training mix.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Level {
    /// Its name, e.g. `heavy`.
    pub name: String,
    /// What it does.
    pub weather: Weather,
}

/// One degraded copy of a dataset.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Run {
    /// Folder under the output root, e.g. `fog_heavy` or `test/fog_mixed`.
    pub name: String,
    /// One level for every scan, or several to draw from per scan.
    pub levels: Vec<Level>,
    /// The sensor that recorded the scans.
    pub sensor: Sensor,
    /// The run's seed.
    pub seed: u64,
}

impl Run {
    /// The level a scan gets, as an index into `levels`.
    fn level_of(&self, scan: &Scan) -> usize {
        let draw = scan_seed(self.seed ^ 0x6c65_7665_6c73, &scan.sequence, &scan.frame);
        (draw % self.levels.len() as u64) as usize
    }
}

/// What a run wrote, per sequence, also recorded in its `weather.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Counts per sequence.
    pub sequences: BTreeMap<String, Counts>,
}

/// Point counts of degraded scans.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counts {
    /// Scans written.
    pub scans: usize,
    /// Points read.
    pub points_in: usize,
    /// Points written.
    pub points_out: usize,
    /// Points written with [`LABEL_WEATHER`].
    pub weather_points: usize,
}

impl Counts {
    fn of(clean: usize, degraded: &Degraded) -> Self {
        Self {
            scans: 1,
            points_in: clean,
            points_out: degraded.labels.len(),
            weather_points: degraded
                .labels
                .iter()
                .filter(|&&l| l == LABEL_WEATHER)
                .count(),
        }
    }

    fn add(&mut self, other: Counts) {
        self.scans += other.scans;
        self.points_in += other.points_in;
        self.points_out += other.points_out;
        self.weather_points += other.weather_points;
    }
}

impl Summary {
    /// The counts of every sequence together.
    pub fn total(&self) -> Counts {
        let mut total = Counts::default();
        for &counts in self.sequences.values() {
            total.add(counts);
        }
        total
    }

    /// This summary with `newer`'s sequences in place of its own.
    fn updated_by(mut self, newer: &Summary) -> Summary {
        self.sequences.extend(newer.sequences.clone());
        self
    }

    fn record(&self) -> serde_json::Value {
        serde_json::json!({"sequences": self.sequences, "total": self.total()})
    }
}

/// Writes labels as SemanticKITTI does: one little-endian u32 per point.
pub fn write_labels(path: &Path, labels: &[u32]) -> Result<(), DatasetError> {
    let bytes: Vec<u8> = labels.iter().flat_map(|l| l.to_le_bytes()).collect();
    Ok(std::fs::write(path, bytes).map_err(IoError::at(path))?)
}

fn write_json(path: &Path, value: &serde_json::Value) -> Result<(), DatasetError> {
    let text = serde_json::to_string_pretty(value).expect("a JSON value always serialises");
    Ok(crate::fsutil::write_atomic(path, (text + "\n").as_bytes()).map_err(IoError::at(path))?)
}

/// What every `weather.json` says about its conventions.
fn conventions() -> serde_json::Value {
    serde_json::json!({
        "labels": {"0": "scene", "1": "weather or corruption"},
        "intensity": "KITTI reflectance in [0, 1]",
        "units": "metres, seconds, mm/h, mm (docs/weather.md)",
        "itdnet_version": env!("CARGO_PKG_VERSION"),
    })
}

fn degrade(
    path: &Path,
    weather: &Weather,
    sensor: &Sensor,
    seed: u64,
) -> Result<(usize, Degraded), DatasetError> {
    let cloud = points::read(path, Format::KittiBin, Limits::default())?;
    let degraded = apply(&cloud, weather, sensor, seed)
        .map_err(|cause| DatasetError::weather(path, &cloud, cause))?;
    Ok((cloud.points.len(), degraded))
}

/// The record of a KITTI `.bin` that holds its `index`-th finite point (`points::read`
/// leaves records with a NaN or infinite value out of the cloud).
fn finite_record(path: &Path, index: usize) -> Option<usize> {
    let bytes = std::fs::read(path).ok()?;
    let finite = |record: &[u8]| {
        record
            .chunks_exact(4)
            .all(|v| f32::from_le_bytes([v[0], v[1], v[2], v[3]]).is_finite())
    };
    bytes
        .chunks_exact(16)
        .enumerate()
        .filter(|(_, record)| finite(record))
        .nth(index)
        .map(|(i, _)| i)
}

impl DatasetError {
    /// Why the scan at `path`, read as `cloud`, could not be degraded; a point named by
    /// its index in the cloud is named by its record in the file.
    pub(crate) fn weather(path: &Path, cloud: &PointCloud, mut cause: WeatherError) -> Self {
        if let WeatherError::IntensityOutOfRange { index, .. } = &mut cause
            && cloud.dropped > 0
            && let Some(record) = finite_record(path, *index)
        {
            *index = record;
        }
        DatasetError::Weather {
            path: path.to_owned(),
            cause,
        }
    }
}

/// Degrades one scan file: writes `output` (KITTI `.bin`), its labels beside it
/// (`.label`) and the parameters (`.json`).
pub fn degrade_file(
    input: &Path,
    output: &Path,
    weather: &Weather,
    sensor: &Sensor,
    seed: u64,
) -> Result<Counts, DatasetError> {
    let (clean, degraded) = degrade(input, weather, sensor, seed)?;
    points::write_kitti(output, &degraded.cloud)?;
    write_labels(&output.with_extension("label"), &degraded.labels)?;
    let counts = Counts::of(clean, &degraded);
    let mut record = conventions();
    record["input"] = input.display().to_string().into();
    record["weather"] = serde_json::to_value(weather).expect("parameters serialise");
    record["sensor"] = serde_json::to_value(sensor).expect("parameters serialise");
    record["seed"] = seed.into();
    record["points_in"] = counts.points_in.into();
    record["points_out"] = counts.points_out.into();
    record["weather_points"] = counts.weather_points.into();
    write_json(&output.with_extension("json"), &record)?;
    Ok(counts)
}

/// Degrades `scans` of the dataset at `input`, those `selection` picked, into
/// `output/run.name`, in parallel, reporting one step per scan.
pub fn degrade_dataset(
    input: &Path,
    scans: &[Scan],
    selection: &Selection,
    output: &Path,
    run: &Run,
    progress: Report,
) -> Result<Summary, DatasetError> {
    let root = output.join(&run.name);
    if crate::fsutil::same_file(input, &root) {
        return Err(DatasetError::Refused {
            path: root,
            reason: "is the input dataset itself; degrading it would overwrite its scans".into(),
        });
    }
    let record_path = root.join("weather.json");
    let mut record = conventions();
    record["run"] = serde_json::to_value(run).expect("parameters serialise");
    let canonical = input.canonicalize().map_err(IoError::at(input))?;
    record["input"] = canonical.display().to_string().into();
    // Which frames of a sequence: the same in every run into this folder, so that a run of
    // some sequences writes exactly the scans an earlier run of them wrote.
    record["frames"] = serde_json::json!({"every": selection.every, "limit": selection.limit});
    let earlier = refuse_other_run(&record_path, &record)?;
    record["seeding"] =
        "each scan's seed is scan_seed(seed, sequence, frame) (src/weather/dataset.rs)".into();
    let mut sequences: Vec<&str> = scans.iter().map(|s| s.sequence.as_str()).collect();
    sequences.dedup();
    // Until it finishes, this run's sequences are pending and only the others are counted:
    // an interrupted run leaves a record that says which sequences to do again.
    let kept = Summary {
        sequences: (earlier.summary.sequences.into_iter())
            .filter(|(sequence, _)| !sequences.contains(&sequence.as_str()))
            .collect(),
    };
    let mut pending = earlier.pending.clone();
    pending.extend(sequences.iter().map(|s| s.to_string()));
    record["summary"] = kept.record();
    record["pending"] = serde_json::to_value(&pending).expect("names serialise");
    record["complete"] = false.into();
    std::fs::create_dir_all(&root).map_err(IoError::at(&root))?;
    write_json(&record_path, &record)?;
    for sequence in &sequences {
        let from = input.join("sequences").join(sequence);
        let to = root.join("sequences").join(sequence);
        for sub in ["velodyne", "labels"] {
            std::fs::create_dir_all(to.join(sub)).map_err(IoError::at(&to))?;
        }
        for name in SEQUENCE_FILES {
            if from.join(name).is_file() {
                std::fs::copy(from.join(name), to.join(name))
                    .map_err(IoError::at(&from.join(name)))?;
            }
        }
    }
    progress(Progress::Begin {
        name: &run.name,
        total: scans.len(),
    });
    let results = scans
        .par_iter()
        .map(|scan| {
            let level = run.level_of(scan);
            let seed = scan_seed(run.seed, &scan.sequence, &scan.frame);
            let weather = &run.levels[level].weather;
            let (clean, degraded) = degrade(&scan.path, weather, &run.sensor, seed)?;
            let dir = root.join("sequences").join(&scan.sequence);
            let bin = dir.join("velodyne").join(format!("{}.bin", scan.frame));
            points::write_kitti(&bin, &degraded.cloud)?;
            let label = dir.join("labels").join(format!("{}.label", scan.frame));
            write_labels(&label, &degraded.labels)?;
            progress(Progress::Advance(1));
            Ok((Counts::of(clean, &degraded), level))
        })
        .collect::<Result<Vec<_>, DatasetError>>()?;

    let mut summary = Summary::default();
    let mut levels_by_sequence: BTreeMap<&str, String> = BTreeMap::new();
    for (scan, &(counts, level)) in scans.iter().zip(&results) {
        (summary.sequences.entry(scan.sequence.clone()).or_default()).add(counts);
        let lines = levels_by_sequence.entry(&scan.sequence).or_default();
        lines.push_str(&format!("{} {}\n", scan.frame, run.levels[level].name));
    }
    if run.levels.len() > 1 {
        for (sequence, lines) in &levels_by_sequence {
            let path = root.join("sequences").join(sequence).join("severity.txt");
            std::fs::write(&path, lines).map_err(IoError::at(&path))?;
        }
    }
    let pending: BTreeSet<&String> = (earlier.pending.iter())
        .filter(|sequence| !sequences.contains(&sequence.as_str()))
        .collect();
    record["summary"] = kept.updated_by(&summary).record();
    record["pending"] = serde_json::to_value(&pending).expect("names serialise");
    record["complete"] = pending.is_empty().into();
    write_json(&record_path, &record)?;
    Ok(summary)
}

/// What a run folder's record says it holds: the sequences written through, counted, and
/// those a run began and did not finish.
#[derive(Default)]
struct Written {
    summary: Summary,
    pending: BTreeSet<String>,
}

/// Refuses a run folder that holds another run's scans (its `weather.json` records other
/// parameters or another input): two weathers, or two datasets, in one folder could no
/// longer be told apart. Returns what the record says the folder holds, which a run of some
/// of its sequences keeps for the others.
fn refuse_other_run(
    record_path: &Path,
    record: &serde_json::Value,
) -> Result<Written, DatasetError> {
    let text = match std::fs::read_to_string(record_path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Written::default()),
        Err(e) => return Err(IoError::at(record_path)(e).into()),
    };
    let refused = |reason: &str| DatasetError::Refused {
        path: record_path.to_owned(),
        reason: format!("{reason}; give --out another folder, or remove this run's folder"),
    };
    let recorded: serde_json::Value =
        serde_json::from_str(&text).map_err(|_| refused("is not a weather record"))?;
    // Both sides through the same parser: a float read back from text may differ from the
    // one written in its last bit, and the same parameters must compare equal.
    let reread = |value: &serde_json::Value| -> serde_json::Value {
        serde_json::from_str(&value.to_string()).expect("a JSON value parses back")
    };
    if recorded["run"] != reread(&record["run"]) {
        return Err(refused("records a run with other parameters"));
    }
    if recorded["input"] != record["input"] {
        return Err(refused("records a run of another input dataset"));
    }
    // An older itdnet recorded no frames, nor which sequences were done: this run starts the
    // count afresh (it rewrites every scan it selects).
    if recorded.get("frames").is_none() {
        return Ok(Written::default());
    }
    if recorded["frames"] != record["frames"] {
        return Err(refused(&format!(
            "records a run of other frames ({}, this run {})",
            recorded["frames"], record["frames"]
        )));
    }
    let unreadable = |_| refused("holds a summary or pending list that cannot be read");
    Ok(Written {
        summary: serde_json::from_value(recorded["summary"].clone()).map_err(unreadable)?,
        pending: serde_json::from_value(recorded["pending"].clone()).map_err(unreadable)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scan_seeds_differ_by_sequence_frame_and_seed() {
        let a = scan_seed(0, "00", "000001");
        assert_eq!(a, scan_seed(0, "00", "000001"));
        assert_ne!(a, scan_seed(0, "00", "000002"));
        assert_ne!(a, scan_seed(0, "07", "000001"));
        assert_ne!(a, scan_seed(1, "00", "000001"));
        assert_ne!(scan_seed(0, "0", "0000001"), scan_seed(0, "00", "000001"));
    }

    #[test]
    fn an_intensity_out_of_scale_is_named_by_its_record_in_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let (input, output) = (dir.path().join("in.bin"), dir.path().join("out.bin"));
        // Records 0 and 2 hold a NaN (left out of the cloud); record 3 is out of scale.
        let records: [[f32; 4]; 4] = [
            [f32::NAN, 0.0, 0.0, 0.5],
            [10.0, 0.0, 0.0, 0.5],
            [10.0, f32::INFINITY, 0.0, 0.5],
            [12.0, 1.0, 0.0, 37.0],
        ];
        let bytes: Vec<u8> = records
            .iter()
            .flatten()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        std::fs::write(&input, bytes).unwrap();
        let fog = Weather::preset(super::super::Kind::Fog, super::super::Severity::Light);
        let err = degrade_file(&input, &output, &fog, &Sensor::hdl64(), 0).unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("point 3: intensity 37 is outside [0, 1]"),
            "{text}"
        );
        assert!(!output.exists());
    }
}
