//! A map's own match threshold, calibrated on its revisits.
//!
//! The graphs' threshold was calibrated on the twin's revisits; a map of real scans has its
//! own: on real KITTI a revisit 3.55 m on sits at 0.90 where the twin's median true match
//! is at 0.66, over the graphs' 0.79 (docs/training.md). A map whose scans come back to
//! places already in it holds what calibrating takes: each scan is searched for in its map
//! as a query is ([`super::query::answer`]: the index's shortlist re-ranked by the
//! descriptor), the scans of its own sequence within `exclude_recent` frames left out; its
//! nearest place is right when it lies within `radius_m` by the map's poses. The
//! threshold is the farthest top-1 distance at which the accepted scans are right at
//! least `precision` of the time, as the exporter calibrates the graphs' own.
//!
//! The map's scans are clean, as maps are: a weather query's distances are larger, so at
//! the same threshold it matches less often, not more wrongly.

use std::collections::{HashMap, HashSet};
use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

use nalgebra::Vector3;

use super::PlaceError;
use super::query::answer;
use crate::descriptor::{DescribeError, Kind, Rank};
use crate::eval::metrics::sweep;
use crate::map::{Calibration, Maps, Place, lock};
use crate::model::engine::EngineError;
use crate::model::manifest::Manifest;
use crate::progress::{Progress, Report};

/// Fewer revisits than this say too little of a threshold.
pub const MIN_REVISITS: usize = 10;

/// What a calibration asks.
#[derive(Clone, Copy, Debug)]
pub struct Calibrating {
    /// The precision the threshold must keep.
    pub precision: f64,
    /// A revisit's distance, metres.
    pub radius_m: f64,
    /// Scans of the same sequence this many frames apart or fewer are no revisit.
    pub exclude_recent: u32,
}

impl Calibrating {
    /// What is wrong with the ask, if anything: the field and why.
    pub fn problem(&self) -> Option<(&'static str, String)> {
        if !(self.precision > 0.0 && self.precision <= 1.0) {
            return Some((
                "precision",
                format!("precision {} is not in (0, 1]", self.precision),
            ));
        }
        if !(self.radius_m.is_finite() && self.radius_m > 0.0) {
            return Some((
                "radius_m",
                format!("radius {} m is not a distance", self.radius_m),
            ));
        }
        if self.exclude_recent > MAX_EXCLUDE_RECENT {
            return Some((
                "exclude_recent",
                format!(
                    "{} frames to leave out is more than {MAX_EXCLUDE_RECENT}",
                    self.exclude_recent
                ),
            ));
        }
        None
    }
}

impl Default for Calibrating {
    /// The exporter's precision, the KITTI protocol's 5 m and 50 frames.
    fn default() -> Self {
        Self {
            precision: 0.95,
            radius_m: 5.0,
            exclude_recent: 50,
        }
    }
}

/// Scans read from the store at a time.
const PAGE: usize = 1000;

/// The most frames `exclude_recent` may leave out: each search is that much deeper.
pub const MAX_EXCLUDE_RECENT: u32 = 1000;

/// The map's threshold at `asked.precision` on its own revisits, ranked by `rank` (the
/// map's descriptor), recorded in the map ([`Maps::set_calibration`]) and returned. The
/// maps are locked a page of scans or one search at a time, so that a server's uploads and
/// queries go on meanwhile: the revisits are those of the scans read, and only they count
/// as answers. Setting `stop` ends it between two searches, recording nothing; so does
/// the map's removal (or its replacement by another of the same name).
pub fn calibrate(
    maps: &Mutex<Maps>,
    map: &str,
    rank: &dyn Rank,
    asked: &Calibrating,
    progress: Report,
    stop: &AtomicBool,
) -> Result<Calibration, PlaceError> {
    let refuse = |reason: String| PlaceError::Calibration {
        map: map.to_owned(),
        reason,
    };
    if let Some((_, why)) = asked.problem() {
        return Err(refuse(why));
    }
    let identity = lock(maps).identity(map)?;
    // The maps, locked, while they still hold the map being calibrated.
    let locked = || {
        let maps = lock(maps);
        if stop.load(Ordering::Relaxed) {
            return Err(refuse(
                "stopped before it finished (its request ended, or its map's calibration was cleared)"
                    .into(),
            ));
        }
        match maps.identity(map) {
            Ok(id) if id == identity => Ok(maps),
            _ => Err(refuse(
                "the map was deleted or replaced while it was calibrated".into(),
            )),
        }
    };
    let mut scans = Vec::new();
    let mut after = 0;
    loop {
        let page = locked()?.scans(map, after, PAGE)?;
        let Some(&(last, _)) = page.last() else { break };
        after = last;
        scans.extend(page.into_iter().map(|(_, scan)| scan));
    }
    let places: Vec<&Place> = scans.iter().map(|s| &s.place).collect();
    let read: HashSet<&str> = places.iter().map(|p| p.frame_id.as_str()).collect();
    let eligible = |q: &Place, m: &Place| {
        m.frame_id != q.frame_id
            && (m.sequence != q.sequence || q.frame.abs_diff(m.frame) > asked.exclude_recent)
    };
    let near = |q: &Place, m: &Place| (position(q) - position(m)).norm() <= asked.radius_m;
    let cells = Cells::of(&places, asked.radius_m);
    // Enough candidates that the nearest eligible one survives the scans left out (the scan
    // itself and its sequence's frames within exclude_recent on either side).
    let depth = rank.rerank_depth().max(1) + 2 * asked.exclude_recent as usize + 1;
    progress(Progress::Begin {
        name: "",
        total: scans.len(),
    });
    let (mut distances, mut correct, mut has_match) = (Vec::new(), Vec::new(), Vec::new());
    for scan in &scans {
        let q = &scan.place;
        progress(Progress::Advance(1));
        if !places.iter().any(|m| eligible(q, m)) {
            continue;
        }
        let descriptor = scan.descriptor.as_deref().unwrap_or(&scan.key);
        let mut maps = locked()?;
        // Scans uploaded since the map was read may take candidates' places: as many more.
        let added = maps.len(map)?.saturating_sub(scans.len());
        let found = answer(
            &mut maps,
            map,
            rank,
            descriptor,
            depth + added,
            Some(f32::INFINITY),
        )?;
        drop(maps);
        let top = found
            .places
            .iter()
            .find(|f| read.contains(f.place.frame_id.as_str()) && eligible(q, &f.place));
        distances.push(top.map_or(f64::INFINITY, |f| f64::from(f.distance)));
        correct.push(top.is_some_and(|f| near(q, &f.place)));
        let around = cells.around(position(q));
        has_match.push(
            around
                .map(|m| places[m])
                .any(|m| eligible(q, m) && near(q, m)),
        );
    }
    let revisits = has_match.iter().filter(|&&h| h).count();
    if revisits < MIN_REVISITS {
        return Err(refuse(format!(
            "{revisits} of its {} scans have a revisit in it (another scan within {} m, more \
             than {} frames apart in its sequence): at least {MIN_REVISITS} are needed",
            scans.len(),
            asked.radius_m,
            asked.exclude_recent
        )));
    }
    let point = sweep(&distances, &correct, &has_match)
        .into_iter()
        .rev()
        .find(|p| p.threshold.is_finite() && p.precision >= asked.precision)
        .ok_or_else(|| {
            refuse(format!(
                "no threshold keeps a precision of {} over its {} scans ({revisits} with a \
                 revisit)",
                asked.precision,
                scans.len()
            ))
        })?;
    // Of every scan with a revisit (sweep's recall leaves out those answered wrongly).
    let found = (0..distances.len())
        .filter(|&q| has_match[q] && correct[q] && distances[q] <= point.threshold)
        .count();
    let calibration = Calibration {
        threshold: point.threshold as f32,
        precision: asked.precision,
        recall: found as f64 / revisits as f64,
        revisits,
        radius_m: asked.radius_m,
        exclude_recent: asked.exclude_recent,
    };
    locked()?.set_calibration(map, Some(calibration))?;
    Ok(calibration)
}

/// The scans by the cube of side `radius` their position falls in: those within `radius`
/// of a point lie in the 27 cubes around its own.
struct Cells {
    side: f64,
    scans: HashMap<[i64; 3], Vec<usize>>,
}

impl Cells {
    fn of(places: &[&Place], radius: f64) -> Self {
        let mut cells = Self {
            side: radius,
            scans: HashMap::new(),
        };
        for (i, place) in places.iter().enumerate() {
            let cell = cells.cell(position(place));
            cells.scans.entry(cell).or_default().push(i);
        }
        cells
    }

    fn cell(&self, at: Vector3<f64>) -> [i64; 3] {
        at.map(|x| (x / self.side).floor() as i64).into()
    }

    /// The scans in the cubes around `at`'s.
    fn around(&self, at: Vector3<f64>) -> impl Iterator<Item = usize> + '_ {
        let [x, y, z] = self.cell(at);
        let offsets =
            (-1..=1).flat_map(|a| (-1..=1).flat_map(move |b| (-1..=1).map(move |c| [a, b, c])));
        offsets
            // Saturating: a radius far below the poses' scale puts them at i64's ends.
            .filter_map(move |[a, b, c]| {
                let cell = [
                    x.saturating_add(a),
                    y.saturating_add(b),
                    z.saturating_add(c),
                ];
                self.scans.get(&cell)
            })
            .flatten()
            .copied()
    }
}

/// Where a scan was taken: its pose's translation (row-major 4 x 4).
fn position(place: &Place) -> Vector3<f64> {
    let p = &place.pose;
    Vector3::new(p[3], p[7], p[11])
}

/// [`calibrate`] of the map `name` in the map directory `dir`, ranked as the graphs of
/// `models` rank (a learned map's; Scan Context needs none), and recorded in the map.
pub fn calibrate_dir(
    dir: &Path,
    name: &str,
    models: &Path,
    asked: &Calibrating,
    progress: Report,
) -> Result<Calibration, PlaceError> {
    let maps = Mutex::new(Maps::open(dir)?);
    let spec = lock(&maps).spec(name)?.clone();
    let kind = Kind::from_name(&spec.descriptor)?;
    let manifest = match kind.is_learned() {
        true => Some(
            Manifest::read(&models.join("manifest.json"))
                .map_err(|e| DescribeError::from(EngineError::from(e)))?,
        ),
        false => None,
    };
    spec.check_graphs(name, kind.graphs_sha256(manifest.as_ref()))?;
    let rank = kind.ranking(manifest.as_ref())?;
    calibrate(
        &maps,
        name,
        rank.as_ref(),
        asked,
        progress,
        &AtomicBool::new(false),
    )
}

/// Removes the calibration of the map `name` in `dir`: its queries are decided by the
/// descriptor's threshold again.
pub fn clear_dir(dir: &Path, name: &str) -> Result<(), PlaceError> {
    Ok(Maps::open(dir)?.set_calibration(name, None)?)
}
