//! Building a map from a KITTI-layout sequence: every `stride`-th scan, described, with
//! its pose and time, under the frame id `SEQ/FRAME` (so a second build adds nothing);
//! and describing a map that keeps its scans again, with other graphs.
//!
//! Scans go in chunks of [`CHUNK`]: decoded in parallel (rayon), then described with
//! [`Describe::describe_batch`], so that a learned descriptor runs its graphs on batches.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use super::PlaceError;
use crate::descriptor::{self, Describe, DescribeError, DescriptorOptions};
use crate::lidar::cloud::PointCloud;
use crate::lidar::kitti::{Frame, KittiSequence};
use crate::lidar::points::Limits;
use crate::lidar::source::{ScanSource, Stated, fit};
use crate::map::{AddReport, IndexSpec, MapSpec, Maps, Place};
use crate::progress::{Progress, Report};

/// How to build.
#[derive(Clone, Debug)]
pub struct BuildOptions {
    /// The map's name in the directory.
    pub name: String,
    /// Keep every `stride`-th scan of the sequence (1: all).
    pub stride: usize,
    /// The faiss index.
    pub index: IndexSpec,
    /// Bounds on each scan.
    pub limits: Limits,
    /// Whether a new map keeps each scan's points, so that [`redescribe_dir`] can
    /// describe it again with other graphs.
    pub keep_scans: bool,
    /// The sensor and intensity scale of the sequence's scans, which the map records.
    pub source: ScanSource,
}

/// What a build did.
#[derive(Clone, Debug, Serialize)]
pub struct BuildReport {
    /// The map.
    pub map: String,
    /// The descriptor.
    pub descriptor: String,
    /// Scans described.
    pub described: usize,
    /// Scans new to the map.
    pub added: usize,
    /// Scans the map held already.
    pub present: usize,
    /// Scans the map holds now.
    pub total: usize,
    /// Wall time of decoding and describing, seconds (adding and snapshotting excluded).
    pub describe_seconds: f64,
    /// Scans described per second of that time.
    pub scans_per_second: f64,
}

/// Scans decoded and described together: a few graph batches, a few MB of clouds.
pub const CHUNK: usize = 64;

/// Describes a sequence's scans into a map of `maps` (created if missing) and snapshots
/// it. The scans are added in one transaction, so that an IVF index trains on all of
/// them; a build that stops early adds nothing and can simply be run again. A map that
/// keeps its scans (2 MB of points a KITTI scan, 9 GB for sequence 00) gets each chunk as
/// it is described where its index takes batches ([`Maps::takes_batches`]); stopped
/// early, it keeps those, and running the build again adds the rest. Reports one step
/// per scan described.
pub fn build_from_kitti(
    maps: &mut Maps,
    sequence: &KittiSequence,
    describer: &mut dyn Describe,
    options: &BuildOptions,
    progress: Report,
) -> Result<BuildReport, PlaceError> {
    let spec = MapSpec {
        descriptor: describer.name().to_owned(),
        dim: describer.key_dim(),
        index: options.index.clone(),
        graphs: describer.graphs().map(str::to_owned),
        keeps_scans: options.keep_scans,
        source: options.source,
        calibration: None,
    };
    let frames: Vec<_> = sequence
        .frames
        .iter()
        .step_by(options.stride.max(1))
        .collect();
    (frames.par_iter()).try_for_each(|frame| sequence.check_size(frame, options.limits))?;
    maps.ensure_map(&options.name, &spec)?;
    let mut scans = Vec::with_capacity(frames.len());
    let mut report = AddReport::default();
    progress(Progress::Begin {
        name: "",
        total: frames.len(),
    });
    let started = Instant::now();
    for chunk in frames.chunks(CHUNK) {
        let clouds = chunk
            .par_iter()
            .map(|frame| {
                let mut cloud = sequence.read(frame, options.limits)?;
                fit(&options.source, &Stated::default(), &mut cloud).map_err(|cause| {
                    PlaceError::Source {
                        scan: frame.path.display().to_string(),
                        cause,
                    }
                })?;
                Ok(cloud)
            })
            .collect::<Result<Vec<_>, PlaceError>>()?;
        let descriptors = match describer.describe_batch(&clouds) {
            Ok(descriptors) => descriptors,
            // A scan that cannot be described is named exactly: the first of the chunk that
            // fails alone, with its own error. Other failures (the graphs') are no scan's.
            Err(cause @ (DescribeError::NothingInRange { .. } | DescribeError::Source(_))) => {
                let culprit = (chunk.iter().zip(&clouds))
                    .find_map(|(frame, cloud)| Some((frame, describer.describe(cloud).err()?)));
                return Err(match culprit {
                    Some((frame, cause)) => PlaceError::Describe {
                        scan: format!("{} (remove or replace it)", frame.path.display()),
                        cause,
                    },
                    None => PlaceError::Describe {
                        scan: frames_of(&sequence.name, chunk),
                        cause,
                    },
                });
            }
            Err(cause) => {
                let scan = frames_of(&sequence.name, chunk);
                return Err(PlaceError::Describe { scan, cause });
            }
        };
        for ((frame, descriptor), cloud) in chunk.iter().zip(descriptors).zip(clouds) {
            let place = Place {
                frame_id: format!("{}/{:06}", sequence.name, frame.index),
                sequence: sequence.name.clone(),
                frame: frame.index,
                timestamp: frame.timestamp,
                pose: std::array::from_fn(|k| frame.pose[(k / 4, k % 4)]),
            };
            let cloud = options.keep_scans.then(|| Arc::new(cloud));
            scans.push(super::map_scan(place, descriptor, &*describer, cloud));
        }
        if options.keep_scans && maps.takes_batches(&options.name)? {
            report += maps.add(&options.name, &scans)?;
            scans.clear();
        }
        progress(Progress::Advance(chunk.len()));
    }
    let (described, describe_seconds) = (frames.len(), started.elapsed().as_secs_f64());
    tracing::info!(
        scans = described,
        seconds = describe_seconds,
        per_second = described as f64 / describe_seconds.max(1e-9),
        "described"
    );
    report += maps.add(&options.name, &scans)?;
    maps.snapshot(&options.name)?;
    Ok(BuildReport {
        map: options.name.clone(),
        descriptor: spec.descriptor,
        described,
        added: report.added,
        present: report.present,
        total: maps.len(&options.name)?,
        describe_seconds,
        scans_per_second: described as f64 / describe_seconds.max(1e-9),
    })
}

/// [`build_from_kitti`] into the map directory `out` (created if missing) with the
/// descriptor of this name (its graphs, for "itdnet", from `models`, reading scans of
/// `options.source`); closes the directory, snapshotting it.
pub fn build_dir(
    out: &Path,
    dataset: &Path,
    seq: &str,
    descriptor: &str,
    models: &DescriptorOptions,
    options: &BuildOptions,
    progress: Report,
) -> Result<BuildReport, PlaceError> {
    let models = DescriptorOptions {
        source: options.source,
        ..models.clone()
    };
    let mut describer = descriptor::by_name(descriptor, &models)?;
    // Read before the map directory is made: a missing dataset leaves no empty store.
    let sequence = KittiSequence::open(dataset, seq)?;
    let mut maps = Maps::create_or_open(out)?;
    let report = build_from_kitti(&mut maps, &sequence, describer.as_mut(), options, progress)?;
    maps.close()?;
    Ok(report)
}

/// What a re-description did.
#[derive(Clone, Debug, Serialize)]
pub struct RedescribeReport {
    /// The map.
    pub map: String,
    /// The sha256 of the graph that described it before, if it recorded one.
    pub graphs_before: Option<String>,
    /// The one that describes it now.
    pub graphs: Option<String>,
    /// Scans described.
    pub described: usize,
    /// Wall time of the whole re-description, seconds.
    pub seconds: f64,
}

/// Describes every scan of map `name` in the directory `dir` again with the map's
/// descriptor and the graphs of `models`, from the points the map keeps (read as the
/// map's source); one transaction (see [`Maps::redescribe`]). Reports one step per scan
/// described.
pub fn redescribe_dir(
    dir: &Path,
    name: &str,
    models: &DescriptorOptions,
    progress: Report,
) -> Result<RedescribeReport, PlaceError> {
    let started = Instant::now();
    let mut maps = Maps::open(dir)?;
    let spec = maps.spec(name)?.clone();
    let models = DescriptorOptions {
        source: spec.source,
        ..models.clone()
    };
    let mut describer = descriptor::by_name(&spec.descriptor, &models)?;
    let graphs = describer.graphs().map(str::to_owned);
    progress(Progress::Begin {
        name: "",
        total: maps.len(name)?,
    });
    let mut done = 0;
    let described =
        maps.redescribe(name, graphs.as_deref(), CHUNK, |clouds: &[PointCloud]| {
            let descriptors =
                describer
                    .describe_batch(clouds)
                    .map_err(|cause| PlaceError::Describe {
                        scan: format!("map '{name}', kept scans {done} to {}", done + clouds.len()),
                        cause,
                    })?;
            done += clouds.len();
            progress(Progress::Advance(clouds.len()));
            Ok::<_, PlaceError>(
                descriptors
                    .into_iter()
                    .map(|d| super::key_and_descriptor(d, &*describer))
                    .collect(),
            )
        })?;
    maps.close()?;
    Ok(RedescribeReport {
        map: name.to_owned(),
        graphs_before: spec.graphs,
        graphs,
        described,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// A chunk of a sequence's frames, as an error names them.
fn frames_of(sequence: &str, chunk: &[&Frame]) -> String {
    format!(
        "{sequence} (frames {} to {})",
        chunk[0].index,
        chunk[chunk.len() - 1].index
    )
}
