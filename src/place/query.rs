//! "Where am I?": a scan's nearest places in a map, and the match decision.
//!
//! The map's index proposes candidates by key; a descriptor with an exact comparison
//! (Scan Context) re-ranks them by it. The original Scan Context re-ranks its 10 nearest
//! ring keys, but the ring key is what weather disturbs most (snow fills the near rings,
//! fog empties the far ones): on the held-out twin under moderate weather 10 candidates kept
//! R@1 at 0.00-0.62 where ranking the whole map gave 0.80-0.99 (BENCHMARKS.md, "Scan
//! Context queries"). So such a descriptor re-ranks up to [`Rank::rerank_depth`]
//! candidates: the whole of a map that size or smaller, as `itdnet eval` ranks it. A
//! descriptor without an exact comparison (a learned global descriptor) keeps the index's
//! order and distances.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::PlaceError;
use crate::descriptor::{self, Describe, DescriptorOptions, Kind, Rank};
use crate::lidar::points::{self, Format, Limits, PointCloud};
use crate::lidar::source::{Fitted, Stated, fit};
use crate::map::{Maps, Place};

/// One place found.
#[derive(Clone, Debug, Serialize)]
pub struct Found {
    /// Where the map scan was taken.
    #[serde(flatten)]
    pub place: Place,
    /// The descriptor's distance (0: the same place); the scale of the threshold.
    pub distance: f32,
    /// The rotation about z (degrees, counter-clockwise) from the map scan to the query,
    /// when the descriptor estimates it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub yaw_deg: Option<f32>,
}

/// The answer to a query.
#[derive(Clone, Debug, Serialize)]
pub struct Answer {
    /// The map searched.
    pub map: String,
    /// Its descriptor.
    pub descriptor: String,
    /// The match threshold applied to the top distance.
    pub threshold: f32,
    /// The precision the threshold was calibrated at, when it was: on the map's own
    /// revisits, or on the graphs' held-out data.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub threshold_precision: Option<f32>,
    /// Whether the nearest place is within the threshold.
    #[serde(rename = "match")]
    pub is_match: bool,
    /// The nearest places, nearest first.
    pub places: Vec<Found>,
}

impl Answer {
    /// The nearest place's distance, if the map had any.
    pub fn nearest(&self) -> Option<f64> {
        self.places.first().map(|f| f64::from(f.distance))
    }
}

/// When a query's scan is restored (LDR) before it is described.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Restoration {
    /// Never: the scan is described as it came.
    Never,
    /// Always.
    Always,
    /// Only when the scan as it came finds no match (its nearest place is farther than the
    /// match threshold): a scan the map recognises is answered without the LDR, which then
    /// cannot move it, and the LDR's time goes to the scans that need help. The restored
    /// scan's answer is taken only where its nearest place is nearer
    /// ([`answers_restored`]): on the twins' mixed fog, restoring every query costs up to
    /// 0.07 R@1 (docs/results.md), and on real scans the LDR moves a scan away from its own
    /// place (docs/training.md).
    WhenNoMatch,
}

/// Whether a query under [`Restoration::WhenNoMatch`] answers with its restored pass: its
/// scan as it came found no match (`matched` is false), and restored, its nearest place
/// (at `restored`) is nearer than as it came (`as_sent`). Nearer is the LDR's purpose: a
/// restoration that leaves the scan farther from every place answers no better.
pub fn answers_restored(matched: bool, as_sent: Option<f64>, restored: Option<f64>) -> bool {
    match (as_sent, restored) {
        _ if matched => false,
        (Some(d), Some(e)) => e < d,
        (None, Some(_)) => true,
        (_, None) => false,
    }
}

/// `restore` of a query, as a user asks it (the service's query string, `itdnet query`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Restore {
    /// A learned map's query is restored when the scan as it came finds no match; a
    /// Scan Context map's never.
    #[default]
    Auto,
    /// Always; of a Scan Context map, only the service's (it projects, restores and
    /// unprojects the scan for Scan Context).
    Always,
    /// Never.
    Never,
}

impl Restore {
    /// What the query does on a map of `kind` where the graphs have an LDR or not
    /// (`has_ldr`); `None`: it cannot do what was asked (`Always` without an LDR).
    pub fn restoration(self, kind: Kind, has_ldr: bool) -> Option<Restoration> {
        match (self, kind.is_learned() && has_ldr) {
            (Restore::Always, _) => has_ldr.then_some(Restoration::Always),
            (Restore::Auto, true) => Some(Restoration::WhenNoMatch),
            (Restore::Never, _) | (Restore::Auto, false) => Some(Restoration::Never),
        }
    }
}

/// What a query asks besides its scan.
#[derive(Clone, Copy, Debug)]
pub struct Asked {
    /// Places to return.
    pub k: usize,
    /// The match threshold on the top distance; `None`: the map's own calibration, else
    /// the descriptor's.
    pub threshold: Option<f32>,
    /// When the scan is restored before it is described.
    pub restore: Restore,
}

/// An answer, and whether it is that of the restored scan.
#[derive(Clone, Debug)]
pub struct Searched {
    /// The answer.
    pub answer: Answer,
    /// Whether the scan was restored (LDR) before it was described.
    pub restored: bool,
}

/// The `k` nearest places to a scan in a map, and whether the nearest is a match
/// (distance at most the threshold, by default the map's own, else the descriptor's), the
/// scan restored as `asked` says: `Restore::Always` of a descriptor that cannot restore
/// (Scan Context, graphs without an LDR) is refused, and `Restore::Auto` describes such a
/// scan as it came. The describer is left describing scans as they came.
pub fn query(
    maps: &mut Maps,
    map: &str,
    describer: &mut dyn Describe,
    cloud: &PointCloud,
    asked: &Asked,
) -> Result<Searched, PlaceError> {
    let spec = maps.spec(map)?;
    if spec.descriptor != describer.name() {
        return Err(PlaceError::DescriptorMismatch {
            map: map.to_owned(),
            built: spec.descriptor.clone(),
            given: describer.name().to_owned(),
        });
    }
    spec.check_graphs(map, describer.graphs())?;
    let kind = Kind::from_name(describer.name())?;
    let restoration = asked
        .restore
        .restoration(kind, describer.can_restore())
        .ok_or_else(|| PlaceError::CannotRestore {
            map: map.to_owned(),
            why: if kind.is_learned() {
                "its graphs have no LDR (a direct-mode export)"
            } else {
                "Scan Context reads scans as they are (the service restores them for it with \
                 restore=always)"
            },
        })?;
    let mut search = |describer: &mut dyn Describe, restore: bool| {
        describer.set_restore(restore);
        let described = describer.describe(cloud);
        describer.set_restore(false);
        let descriptor = described.map_err(|cause| PlaceError::Describe {
            scan: "the query scan".into(),
            cause,
        })?;
        answer(maps, map, describer, &descriptor, asked.k, asked.threshold)
    };
    let always = restoration == Restoration::Always;
    let answer = search(describer, always)?;
    if restoration == Restoration::WhenNoMatch && !answer.is_match {
        let restored = search(describer, true)?;
        if answers_restored(false, answer.nearest(), restored.nearest()) {
            return Ok(Searched {
                answer: restored,
                restored: true,
            });
        }
    }
    Ok(Searched {
        answer,
        restored: always,
    })
}

/// The `k` nearest places to a scan already described by `describer` (the map's
/// descriptor, checked by the caller): the index's candidates, re-ranked by the
/// descriptor's exact comparison where it has one; a match by `threshold`, else by the
/// map's own calibration ([`crate::map::Calibration`]), else by the descriptor's. Apart from [`query`] so that a
/// server can describe outside the lock it holds on the maps.
pub fn answer(
    maps: &mut Maps,
    map: &str,
    describer: &dyn Rank,
    descriptor: &[f32],
    k: usize,
    threshold: Option<f32>,
) -> Result<Answer, PlaceError> {
    let candidates = maps.search(
        map,
        &describer.key(descriptor),
        k.max(describer.rerank_depth()),
    )?;
    // The exact comparison of every candidate that kept its descriptor, the query's side
    // prepared once.
    let stored: Vec<&[f32]> = candidates
        .iter()
        .filter_map(|h| h.descriptor.as_deref())
        .collect();
    let mut compared = describer.compare_all(descriptor, &stored).into_iter();
    let mut places: Vec<Found> = candidates
        .into_iter()
        .map(|hit| {
            let exact = hit
                .descriptor
                .as_ref()
                .and_then(|_| compared.next().flatten());
            Found {
                place: hit.place,
                distance: exact.map_or_else(
                    || describer.distance_from_index(hit.distance),
                    |c| c.distance,
                ),
                yaw_deg: exact.and_then(|c| c.yaw_deg),
            }
        })
        .collect();
    // Stable: without re-ranking the index's order stands.
    places.sort_by(|a, b| a.distance.total_cmp(&b.distance));
    places.truncate(k);
    // A threshold given in place of the calibrated one has no stated precision; a map's
    // own calibration stands before the descriptor's.
    let (threshold, threshold_precision) = match (threshold, maps.spec(map)?.calibration) {
        (Some(given), _) => (given, None),
        (None, Some(own)) => (own.threshold, Some(own.precision as f32)),
        (None, None) => (describer.threshold(), describer.threshold_precision()),
    };
    Ok(Answer {
        map: map.to_owned(),
        descriptor: describer.name().to_owned(),
        threshold,
        threshold_precision,
        is_match: places.first().is_some_and(|p| p.distance <= threshold),
        places,
    })
}

/// An answer, whether the scan was restored, and how it was read: its sensor and
/// intensity scale, and whether its intensities were rescaled to the map's.
#[derive(Clone, Debug, Serialize)]
pub struct Answered {
    /// The answer.
    #[serde(flatten)]
    pub answer: Answer,
    /// Whether the answer is that of the restored scan (LDR).
    pub restored: bool,
    /// How the scan was read.
    pub scan: Fitted,
}

/// [`query`] from files: opens the map directory, picks the map (`name`, or the only
/// one), reads the scan in its format, fits it to the map's sensor
/// and intensity scale from what `stated` says of it, and describes it with the map's
/// descriptor (its graphs, for "itdnet", from `models`).
pub fn query_dir(
    dir: &Path,
    name: Option<&str>,
    (scan, format): (&Path, Format),
    stated: &Stated,
    asked: &Asked,
    models: &DescriptorOptions,
) -> Result<Answered, PlaceError> {
    let mut maps = Maps::open(dir)?;
    let map = match (name, maps.names().as_slice()) {
        (Some(name), _) => name.to_owned(),
        (None, [only]) => (*only).to_owned(),
        (None, names) => {
            return Err(PlaceError::WhichMap {
                count: names.len(),
                names: names.join(", "),
            });
        }
    };
    let spec = maps.spec(&map)?.clone();
    let mut cloud = points::read(scan, format, Limits::default())?;
    if cloud.dropped > 0 {
        tracing::warn!(
            scan = %scan.display(),
            dropped = cloud.dropped,
            "points with a NaN or infinite value left out"
        );
    }
    let fitted = fit(&spec.source, stated, &mut cloud).map_err(|cause| PlaceError::Source {
        scan: scan.display().to_string(),
        cause,
    })?;
    let models = DescriptorOptions {
        source: spec.source,
        ..models.clone()
    };
    let mut describer = descriptor::by_name(&spec.descriptor, &models)?;
    let Searched { answer, restored } = query(&mut maps, &map, describer.as_mut(), &cloud, asked)?;
    Ok(Answered {
        answer,
        restored,
        scan: fitted,
    })
}

#[cfg(test)]
mod tests {
    use super::answers_restored;

    #[test]
    fn the_restored_pass_answers_only_a_query_without_a_match_that_it_brings_nearer() {
        assert!(answers_restored(false, Some(0.9), Some(0.7)));
        assert!(answers_restored(false, None, Some(0.7)));
        // A tie, a farther restored pass, one that found nothing, a match as it came.
        assert!(!answers_restored(false, Some(0.9), Some(0.9)));
        assert!(!answers_restored(false, Some(0.9), Some(1.1)));
        assert!(!answers_restored(false, Some(0.9), None));
        assert!(!answers_restored(true, Some(0.4), Some(0.1)));
    }
}
