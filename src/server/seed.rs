//! The first-start map: on a data folder without it, the server describes a
//! KITTI-layout sequence (the synthetic twin `make run` generates) into a map before it
//! says it is ready. The frame ids are `SEQ/FRAME`, so an interrupted build resumes.

use std::path::PathBuf;

use super::ServeError;
use super::maps::MapService;
use super::pipeline::{self, RawScan};
use super::state::{AppState, Core};
use crate::descriptor::Kind;
use crate::lidar::kitti::KittiSequence;
use crate::lidar::points::Format;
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
    let manifest = core.engine.as_deref().map(|g| g.manifest());
    let descriptor = match manifest {
        Some(m) if m.fusion_threshold.is_some() => Kind::Fused,
        Some(_) => Kind::Itdnet,
        None => Kind::ScanContext,
    };
    let dim = descriptor
        .key_dim(manifest)
        .map_err(|e| fail(e.to_string()))?;
    let spec = MapSpec::exact(descriptor.name(), dim);
    let (descriptor, held) = ensure(&core.maps, &seed.map, spec).await?;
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
        pipeline::add(state, core, &seed.map, descriptor, places, raws)
            .await
            .map_err(|e| fail(e.to_string()))?;
    }
    Ok(())
}

/// Creates the map with `spec` if missing; a map already there keeps its own descriptor (a
/// data folder made by earlier graphs or an older release is not rebuilt behind its
/// owner's back). Returns the map's descriptor and the scans it holds.
async fn ensure(maps: &MapService, name: &str, spec: MapSpec) -> Result<(Kind, usize), ServeError> {
    let name = name.to_owned();
    let (held_by, count) = maps
        .with(move |maps| {
            let existing = maps.spec(&name).ok().map(|s| s.descriptor.clone());
            if existing.is_none() {
                maps.ensure_map(&name, &spec)?;
            }
            Ok::<_, crate::map::MapError>((existing.unwrap_or(spec.descriptor), maps.len(&name)?))
        })
        .await
        .map_err(|e| ServeError::Seed(e.to_string()))?
        .map_err(ServeError::from)?;
    let descriptor = Kind::from_name(&held_by).map_err(|_| {
        ServeError::Seed(format!(
            "the map's descriptor '{held_by}' is not served here"
        ))
    })?;
    Ok((descriptor, count))
}
