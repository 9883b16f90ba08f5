//! The synthetic twin: procedural worlds along real and designed routes, scanned by a
//! simulated LiDAR and written as datasets in the KITTI odometry layout.
//!
//! The parts, from the ground up: [`rng`] (keyed randomness), [`geometry`] (shapes and ray
//! intersections), [`scene`] (materials), [`road`] and [`raster`] (fields over the plane),
//! [`props`] (what things look like), [`world`](mod@world) (where static things stand), [`dynamic`]
//! (what changes between visits), [`scanner`] (the sensor), [`routes`](mod@routes) (where the sensor
//! drives), [`writer`] (the files) and [`realism`] (the comparison with real scans).
//! [`simulate`] ties them together. The specification is `docs/simulator.md`.

pub mod dynamic;
pub mod geometry;
pub mod props;
pub mod raster;
pub mod realism;
pub mod rng;
pub mod road;
pub mod routes;
pub mod scanner;
pub mod scene;
pub mod world;
pub mod writer;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use thiserror::Error;

use crate::figure::FigureError;
use crate::fsutil::IoError;
use crate::lidar;
use crate::lidar::points::PointsError;
use crate::lidar::pose::PoseError;
use crate::lidar::sensor::UnknownSensor;
use crate::progress::{Progress, Report};

use rng::{Stream, hash};
use routes::{Protocol, Route, Run};
use scanner::{Scan, Scanner, Sensor};
use world::World;

/// Why a simulation could not run.
#[derive(Debug, Error)]
pub enum SimError {
    /// No sensor has this name.
    #[error(transparent)]
    UnknownSensor(#[from] UnknownSensor),
    /// The sensor's parameters cannot be cast.
    #[error("invalid sensor {0}")]
    InvalidSensor(String),
    /// The frame selection is empty or malformed.
    #[error("frame selection: {0}")]
    Selection(String),
    /// A pose or calibration file was refused.
    #[error(transparent)]
    Pose(#[from] PoseError),
    /// A scan could not be read or written.
    #[error(transparent)]
    Points(#[from] PointsError),
    /// A figure could not be written.
    #[error(transparent)]
    Figure(#[from] FigureError),
    /// An input file is malformed.
    #[error("{path}: {reason}")]
    Input {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A file could not be read or written.
    #[error(transparent)]
    Io(#[from] IoError),
}

/// Which world to render.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WorldKind {
    /// KITTI sequences 00-10 along their real poses.
    Kitti,
    /// A suburb-and-highway route driven twice (database and query run).
    Apollo,
    /// A city route driven forward twice and once in reverse.
    Boreas,
}

impl WorldKind {
    /// The name used on the command line and in the dataset's record.
    pub fn name(self) -> &'static str {
        match self {
            WorldKind::Kitti => "kitti",
            WorldKind::Apollo => "apollo",
            WorldKind::Boreas => "boreas",
        }
    }

    /// The sensor the dataset this world imitates was recorded with.
    pub fn default_sensor(self) -> lidar::Sensor {
        match self {
            WorldKind::Kitti | WorldKind::Apollo => lidar::Sensor::Hdl64,
            WorldKind::Boreas => lidar::Sensor::Vls128,
        }
    }
}

/// Which frames of each run to render: `start..end` (source frames), every `stride`-th.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Selection {
    /// First source frame.
    pub start: usize,
    /// One past the last source frame; `None` is the run's end.
    pub end: Option<usize>,
    /// Render every `stride`-th frame.
    pub stride: usize,
}

impl Default for Selection {
    fn default() -> Self {
        Self {
            start: 0,
            end: None,
            stride: 1,
        }
    }
}

impl Selection {
    /// The source frames selected from a run of `n` frames.
    pub fn frames(&self, n: usize) -> Result<Vec<usize>, SimError> {
        if self.stride == 0 {
            return Err(SimError::Selection("the stride must be at least 1".into()));
        }
        let end = self.end.unwrap_or(n).min(n);
        let frames: Vec<usize> = (self.start..end).step_by(self.stride).collect();
        if frames.is_empty() {
            return Err(SimError::Selection(format!(
                "frames {}..{end} of a {n}-frame run select nothing",
                self.start
            )));
        }
        Ok(frames)
    }
}

/// Everything a simulation needs.
#[derive(Clone, Debug)]
pub struct Options {
    /// The world.
    pub world: WorldKind,
    /// KITTI sequences to render (`kitti` only).
    pub sequences: Vec<String>,
    /// The real KITTI folder holding `sequences/NN/{poses,calib,times}.txt`.
    pub kitti: PathBuf,
    /// The dataset root to write.
    pub out: PathBuf,
    /// Frames of each run.
    pub selection: Selection,
    /// World seed: the same seed gives byte-identical datasets.
    pub seed: u64,
    /// The sensor.
    pub sensor: Sensor,
}

impl Options {
    /// The preset CI uses: five frames per run at a quarter of the azimuth resolution.
    pub fn tiny(mut self) -> Self {
        self.selection = Selection {
            start: 0,
            end: Some(50),
            stride: 10,
        };
        self.sensor.columns /= 4;
        self
    }
}

/// What a simulation wrote.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Summary {
    /// Scans written.
    pub scans: usize,
    /// Points written.
    pub points: usize,
}

/// The routes of a world.
pub fn routes(options: &Options) -> Result<Vec<Route>, SimError> {
    let mount = options.sensor.mount_height;
    Ok(match options.world {
        WorldKind::Kitti => options
            .sequences
            .iter()
            .map(|seq| routes::kitti(&options.kitti, seq))
            .collect::<Result<_, _>>()?,
        WorldKind::Apollo => vec![routes::apollo(mount)],
        WorldKind::Boreas => vec![routes::boreas(mount)],
    })
}

/// The world of a route: KITTI sequences lie in frames of their own, so each gets its own
/// world, keyed by the seed and its first run's name.
pub fn world(seed: u64, route: &Route) -> World {
    let name = route.runs.first().map_or("", |r| r.name.as_str());
    World::new(
        hash(&[seed, rng::hash_str(name)]),
        route.style.clone(),
        &route.roads,
    )
}

/// Renders frame `frame` of `run` in `world`: its dynamic objects and its scan. The noise
/// key depends on the seed, the run and the frame only.
pub fn render(
    scanner: &Scanner,
    world: &World,
    actors: &dynamic::Actors,
    run: &Run,
    frame: usize,
) -> Scan {
    let mut objects = Vec::new();
    actors.objects(frame, scanner.sensor().max_range, &mut objects);
    let key = hash(&[
        world.seed(),
        Stream::Scan as u64,
        rng::hash_str(&run.name),
        frame as u64,
    ]);
    scanner.scan(world, &objects, &run.poses[frame], key)
}

/// Renders and writes the dataset of `options`, reporting one step per scan.
pub fn simulate(options: &Options, progress: Report) -> Result<Summary, SimError> {
    let scanner = Scanner::new(options.sensor.clone())?;
    let routes = routes(options)?;
    let mut selected = Vec::new();
    for route in &routes {
        let frames = route
            .runs
            .iter()
            .map(|run| options.selection.frames(run.poses.len()))
            .collect::<Result<Vec<_>, _>>()?;
        selected.push(frames);
    }
    progress(Progress::Begin {
        name: "",
        total: selected.iter().flatten().map(Vec::len).sum(),
    });
    refuse_foreign_scans(&options.out)?;
    let record = record(options, &routes, &selected)?;
    let mut summary = Summary::default();
    for (route, frames) in routes.iter().zip(&selected) {
        let world = world(options.seed, route);
        for (run, frames) in route.runs.iter().zip(frames) {
            writer::write_sequence_files(&options.out, run, frames)?;
            let actors = dynamic::Actors::new(&world, run);
            // Each task writes its own file: memory stays at one scan per thread.
            let points = frames
                .par_iter()
                .enumerate()
                .map(|(index, &frame)| {
                    let scan = render(&scanner, &world, &actors, run, frame);
                    writer::write_scan(&options.out, run, index, &scan.cloud)?;
                    progress(Progress::Advance(1));
                    Ok(scan.cloud.points.len())
                })
                .collect::<Result<Vec<usize>, SimError>>()?;
            summary.scans += points.len();
            summary.points += points.iter().sum::<usize>();
        }
        write_truth(options, route, frames)?;
    }
    // Written last: a dataset whose record lacks it is one whose rendering was interrupted.
    let path = options.out.join(SIMULATION_RECORD);
    let done = format!("{record}complete = {} scans\n", summary.scans);
    crate::fsutil::write_atomic(&path, done.as_bytes()).map_err(IoError::at(path))?;
    Ok(summary)
}

fn write_truth(options: &Options, route: &Route, frames: &[Vec<usize>]) -> Result<(), SimError> {
    let stride = options.selection.stride;
    let (radius, queries) = match route.protocol {
        Protocol::Revisits { radius, .. } => (radius, 0..route.runs.len()),
        Protocol::AgainstDatabase { radius } => (radius, 1..route.runs.len()),
    };
    for query in queries {
        let positives = writer::positives(route.protocol, &route.runs, frames, query, stride)?;
        let dir = writer::sequence_dir(&options.out, &route.runs[query].name);
        lidar::pose::write_ground_truth(&dir, radius, &positives)?;
    }
    Ok(())
}

/// The record a simulation writes in its output folder: its options first, and a last line
/// `complete = N scans` once every scan is written.
pub const SIMULATION_RECORD: &str = "simulation.txt";

/// Refuses an output folder with a sequence of scans that no simulation into it wrote (one
/// `simulation.txt` does not name): the real KITTI folder the twin is built from, or any
/// other real dataset, which rendering would overwrite, or a record that a simulation of
/// another sequence would make seem to vouch for it.
fn refuse_foreign_scans(out: &Path) -> Result<(), SimError> {
    let path = out.join(SIMULATION_RECORD);
    let record = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(e) => return Err(IoError::at(path)(e).into()),
    };
    // A record without any `complete` line is an older itdnet's, which kept only the last
    // simulation's options: it vouches for the whole folder, as it did then.
    if !record.is_empty() && !record.lines().any(|line| line.starts_with("complete = ")) {
        return Ok(());
    }
    let simulated: Vec<&str> = (record.lines())
        .filter_map(|line| Some(line.strip_prefix("sequence ")?.split_once(" = ")?.0))
        .collect();
    let Ok(sequences) = std::fs::read_dir(out.join("sequences")) else {
        return Ok(());
    };
    for sequence in sequences.flatten() {
        let name = sequence.file_name().to_string_lossy().into_owned();
        let velodyne = sequence.path().join("velodyne");
        let has_scans = std::fs::read_dir(&velodyne).is_ok_and(|mut files| files.next().is_some());
        if has_scans && !simulated.contains(&name.as_str()) {
            return Err(SimError::Input {
                path: velodyne,
                reason: format!(
                    "holds scans that no simulation wrote ({SIMULATION_RECORD} in --out does \
                     not name sequence {name}): give --out a folder of its own, never a real \
                     dataset"
                ),
            });
        }
    }
    Ok(())
}

/// Adds this simulation's resolved options to `simulation.txt`, after those of earlier
/// simulations into the same folder (other sequences, other strides), so that a dataset says
/// how it was made; returns the text, which `simulate` completes with a last line once every
/// scan is written.
fn record(
    options: &Options,
    routes: &[Route],
    frames: &[Vec<Vec<usize>>],
) -> Result<String, SimError> {
    let s = &options.sensor;
    let path = options.out.join(SIMULATION_RECORD);
    let mut text = match std::fs::read_to_string(&path) {
        Ok(earlier) => earlier + "\n",
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(e) => return Err(IoError::at(path)(e).into()),
    };
    let _ = writeln!(text, "world = {}", options.world.name());
    let _ = writeln!(text, "seed = {}", options.seed);
    let _ = writeln!(
        text,
        "frames = {}..{}",
        options.selection.start,
        options
            .selection
            .end
            .map_or("end".into(), |e| e.to_string())
    );
    let _ = writeln!(text, "stride = {}", options.selection.stride);
    let _ = writeln!(
        text,
        "sensor = {} ({} beams, {} columns, {} to {} m, sigma {} m)",
        s.name,
        s.elevations_deg.len(),
        s.columns,
        s.min_range,
        s.max_range,
        s.range_sigma
    );
    for (route, frames) in routes.iter().zip(frames) {
        for (run, f) in route.runs.iter().zip(frames) {
            let _ = writeln!(
                text,
                "sequence {} = {} of {} frames, protocol {:?}",
                run.name,
                f.len(),
                run.poses.len(),
                route.protocol
            );
        }
    }
    let _ = writeln!(text, "version = {}", env!("CARGO_PKG_VERSION"));
    std::fs::create_dir_all(&options.out).map_err(IoError::at(&options.out))?;
    crate::fsutil::write_atomic(&path, text.as_bytes()).map_err(IoError::at(path))?;
    Ok(text)
}

/// The real KITTI material: `$ITDNET_SHARED/data/kitti`, by default
/// `../shared/data/kitti` (relative to the repository root).
pub fn default_kitti_dir() -> PathBuf {
    std::env::var_os("ITDNET_SHARED")
        .map_or_else(|| PathBuf::from("../shared"), PathBuf::from)
        .join("data/kitti")
}
