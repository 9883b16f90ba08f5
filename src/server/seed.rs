//! The first-start map: on a data folder without it, the server describes a
//! KITTI-layout sequence (the synthetic twin `make run` generates) into a map before it
//! says it is ready. The frame ids are `SEQ/FRAME`, so an interrupted build resumes.

use std::path::PathBuf;

use super::ServeError;
use super::maps::MapService;
use super::pipeline::{self, RawScan, Target};
use super::state::{AppState, Core};
use crate::descriptor::Kind;
use crate::lidar::kitti::KittiSequence;
use crate::lidar::points::Format;
use crate::lidar::source::Stated;
use crate::map::{MapSpec, Place};

/// Scans described and committed together.
const CHUNK: usize = 32;

/// Which sequence to build the first-start map from.
#[derive(Clone, Debug)]
pub struct Seed {
    /// The dataset root (`sequences/SEQ/{velodyne,poses.txt,times.txt}`).
    pub dataset: PathBuf,
    /// The sequence.
    pub seq: String,
    /// The map's name.
    pub map: String,
}

/// Builds the map if it holds fewer scans than the sequence has.
pub(super) async fn seed(core: &Core, seed: &Seed, state: &AppState) -> Result<(), ServeError> {
    let fail = |e: String| ServeError::Seed(format!("{}: {e}", seed.dataset.display()));
    let sequence = {
        let (dataset, seq) = (seed.dataset.clone(), seed.seq.clone());
        tokio::task::spawn_blocking(move || KittiSequence::open(&dataset, &seq))
            .await
            .map_err(|e| fail(e.to_string()))?
            .map_err(|e| fail(e.to_string()))?
    };
    // The fused descriptor where the graphs carry its threshold: it answers best
    // (docs/results.md, held-out world).
    let manifest = core.manifest();
    let descriptor = match manifest {
        Some(m) if m.fusion_threshold.is_some() => Kind::Fused,
        Some(_) => Kind::Itdnet,
        None => Kind::ScanContext,
    };
    let dim = descriptor
        .key_dim(manifest)
        .map_err(|e| fail(e.to_string()))?;
    let spec = MapSpec {
        graphs: descriptor.graphs_sha256(manifest).map(str::to_owned),
        ..MapSpec::exact(descriptor.name(), dim)
    };
    let (target, held) = ensure(&core.maps, &seed.map, spec).await?;
    if held >= sequence.frames.len() {
        return Ok(());
    }
    tracing::info!(map = %seed.map, scans = sequence.frames.len(), "building the first-start map");
    for chunk in sequence.frames.chunks(CHUNK) {
        let mut places = Vec::with_capacity(chunk.len());
        let mut raws = Vec::with_capacity(chunk.len());
        for frame in chunk {
            let bytes = tokio::fs::read(&frame.path)
                .await
                .map_err(|e| fail(format!("{}: {e}", frame.path.display())))?;
            raws.push(RawScan {
                bytes: bytes.into(),
                format: Format::KittiBin,
                field: frame.path.display().to_string(),
            });
            places.push(Place {
                frame_id: format!("{}/{:06}", sequence.name, frame.index),
                sequence: sequence.name.clone(),
                frame: frame.index,
                timestamp: frame.timestamp,
                pose: std::array::from_fn(|k| frame.pose[(k / 4, k % 4)]),
            });
        }
        pipeline::add(state, core, &target, places, raws)
            .await
            .map_err(|e| fail(e.to_string()))?;
    }
    Ok(())
}

/// Creates the map with `spec` if missing; a map already there keeps its own descriptor and
/// graphs (a data folder made by earlier graphs or an older release is not rebuilt behind
/// its owner's back: a map of other graphs is refused for search and listed by
/// `/readyz`). Returns the map as the target of the twin's scans, and the scans it holds.
async fn ensure(
    maps: &MapService,
    name: &str,
    spec: MapSpec,
) -> Result<(Target, usize), ServeError> {
    let map = name.to_owned();
    let (held, count) = maps
        .with(move |maps| {
            let held = match maps.spec(&map) {
                Ok(held) => held.clone(),
                Err(_) => {
                    maps.ensure_map(&map, &spec)?;
                    spec
                }
            };
            Ok::<_, crate::map::MapError>((held, maps.len(&map)?))
        })
        .await
        .map_err(|e| ServeError::Seed(e.to_string()))?
        .map_err(ServeError::from)?;
    let target = Target::new(name, held, Stated::default()).map_err(ServeError::Seed)?;
    Ok((target, count))
}
