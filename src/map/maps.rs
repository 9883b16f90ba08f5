//! [`Maps`]: the maps of one directory, their store and their indexes kept in agreement.

use std::collections::{BTreeMap, HashMap};
use std::fs::{File, TryLockError};
use std::path::Path;
use std::sync::{Mutex, MutexGuard, PoisonError};

use rusqlite::Transaction;

use super::index::{IndexSpec, VectorIndex};
use super::snapshot::Snapshots;
use super::store::{MapRow, Store};
use super::{Calibration, Description, Hit, MapError, MapSpec, Place, Scan};
use crate::fsutil::IoError;
use crate::lidar::cloud::PointCloud;

const STORE: &str = "store.sqlite";
const LOCK: &str = "lock";
/// How long a held lock is waited for before the directory counts as in use: a process the
/// holder spawns shares the lock's descriptor for an instant, until it execs.
const LOCK_PATIENCE: std::time::Duration = std::time::Duration::from_millis(500);
const SNAPSHOTS: &str = "snapshots";

/// What an add did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AddReport {
    /// Scans new to the map.
    pub added: usize,
    /// Scans whose frame id the map held already, with the same contents.
    pub present: usize,
}

impl std::ops::AddAssign for AddReport {
    fn add_assign(&mut self, other: Self) {
        self.added += other.added;
        self.present += other.present;
    }
}

struct Map {
    row: MapRow,
    /// `Err` says why the index is unavailable (a failed change it could not be rebuilt
    /// after); the map then answers nothing until the directory is opened again.
    index: Result<VectorIndex, String>,
    /// The store version the snapshot on disk covers.
    snapshot_version: Option<i64>,
}

/// The maps of one directory: one SQLite store and one faiss index per map.
///
/// One process at a time: opening takes an exclusive lock on `MAPDIR/lock`.
pub struct Maps {
    store: Store,
    snapshots: Snapshots,
    maps: BTreeMap<String, Map>,
    // Held for the lifetime of `Maps`; the lock goes with the file.
    _lock: File,
}

/// A mutex locked, poisoned or not. For the maps shared behind one, a panic elsewhere
/// while the lock was held leaves nothing to undo, since the store is transactional and
/// the index is repaired on a failed change ([`crate::map`]).
pub fn lock<T>(shared: &Mutex<T>) -> MutexGuard<'_, T> {
    shared.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Maps {
    /// Opens the maps of an existing directory (see [`Maps::create_or_open`]).
    pub fn open(dir: &Path) -> Result<Self, MapError> {
        let store = dir.join(STORE);
        if !store.is_file() {
            return Err(IoError {
                path: store,
                source: std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    "no map store here (`itdnet map build` makes one)",
                ),
            }
            .into());
        }
        Self::create_or_open(dir)
    }

    /// Opens the maps of a directory, creating it when it does not exist. Each map's
    /// snapshot is checked against the store and used only if it covers exactly the
    /// store's scans; otherwise the index is rebuilt from the store and snapshotted.
    pub fn create_or_open(dir: &Path) -> Result<Self, MapError> {
        std::fs::create_dir_all(dir).map_err(IoError::at(dir))?;
        let lock_path = dir.join(LOCK);
        let lock = File::options()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&lock_path)
            .map_err(IoError::at(&lock_path))?;
        let asked = std::time::Instant::now();
        loop {
            match lock.try_lock() {
                Ok(()) => break,
                Err(TryLockError::WouldBlock) if asked.elapsed() < LOCK_PATIENCE => {
                    std::thread::sleep(std::time::Duration::from_millis(10));
                }
                Err(TryLockError::WouldBlock) => {
                    return Err(MapError::Locked { path: lock_path });
                }
                Err(TryLockError::Error(source)) => {
                    return Err(IoError::at(lock_path)(source).into());
                }
            }
        }
        let store_path = dir.join(STORE);
        refuse_snapshots_without_store(&store_path, &dir.join(SNAPSHOTS))?;
        let store = Store::open(&store_path)?;
        let snapshots = Snapshots::open(dir.join(SNAPSHOTS))?;
        let mut maps = BTreeMap::new();
        for row in store.maps()? {
            let map = load(&store, &snapshots, row)?;
            maps.insert(map.row.name.clone(), map);
        }
        let live: Vec<&str> = maps.keys().map(String::as_str).collect();
        snapshots.clean(&live)?;
        Ok(Self {
            store,
            snapshots,
            maps,
            _lock: lock,
        })
    }

    /// The names of the maps, sorted.
    pub fn names(&self) -> Vec<&str> {
        self.maps.keys().map(String::as_str).collect()
    }

    /// A map's spec.
    pub fn spec(&self, name: &str) -> Result<&MapSpec, MapError> {
        Ok(&self.get(name)?.row.spec)
    }

    /// The map's identity in its store: a map deleted and made again under the same name
    /// has another.
    pub fn identity(&self, name: &str) -> Result<i64, MapError> {
        Ok(self.get(name)?.row.id)
    }

    /// The index a map searches now: its spec, an automatic one resolved for its size.
    pub fn index_in_use(&self, name: &str) -> Result<IndexSpec, MapError> {
        Ok(self.index(name)?.spec().clone())
    }

    /// Whether a map's index takes scans a batch at a time: one that needs no training
    /// (exact, HNSW, an automatic or IVF one while small) or has had it.
    pub fn takes_batches(&self, name: &str) -> Result<bool, MapError> {
        Ok(self.index(name)?.is_trained())
    }

    /// The number of scans the store holds for a map, whether its index is available or not.
    pub fn stored(&self, name: &str) -> Result<usize, MapError> {
        Ok(self.store.ids(self.get(name)?.row.id)?.len())
    }

    /// The number of scans a map holds.
    pub fn len(&self, name: &str) -> Result<usize, MapError> {
        Ok(self.index(name)?.len())
    }

    fn index(&self, name: &str) -> Result<&VectorIndex, MapError> {
        self.get(name)?
            .index
            .as_ref()
            .map_err(|reason| unavailable(name, reason))
    }

    /// Up to `limit` places of a map in the order they were added, after the scan whose
    /// row id is `after` (0: from the first), each with its row id (the next page's
    /// `after`).
    pub fn places(
        &self,
        name: &str,
        after: i64,
        limit: usize,
    ) -> Result<Vec<(i64, Place)>, MapError> {
        let scans = self.scans(name, after, limit)?;
        Ok(scans.into_iter().map(|(id, s)| (id, s.place)).collect())
    }

    /// [`Maps::places`] with each scan's key and descriptor (not its points).
    pub fn scans(
        &self,
        name: &str,
        after: i64,
        limit: usize,
    ) -> Result<Vec<(i64, Scan)>, MapError> {
        let map = self.get(name)?;
        self.store
            .ids_after(map.row.id, after, limit)?
            .into_iter()
            .map(|id| Ok((id, self.store.scan(&map.row, id)?)))
            .collect()
    }

    /// Sets (or, with `None`, clears) a map's own match threshold.
    pub fn set_calibration(
        &mut self,
        name: &str,
        calibration: Option<Calibration>,
    ) -> Result<(), MapError> {
        // A number JSON cannot hold would make the whole store unreadable at the next open.
        if let Some(c) = calibration
            && !(c.threshold.is_finite() && c.precision.is_finite() && c.recall.is_finite())
        {
            return Err(MapError::BadSpec {
                name: name.to_owned(),
                reason: format!("a calibration of non-finite figures ({c:?})"),
            });
        }
        let Self { store, maps, .. } = self;
        let map = map_mut(maps, name)?;
        let mut row = map.row.clone();
        row.spec.calibration = calibration;
        store.set_description(&row)?;
        map.row = row;
        Ok(())
    }

    /// The place of a map's scan with this frame id, if the map holds one.
    pub fn place(&self, name: &str, frame_id: &str) -> Result<Option<Place>, MapError> {
        let map = self.get(name)?;
        Ok(self.store.find(&map.row, frame_id)?.map(|scan| scan.place))
    }

    /// Creates a map, or checks that the one of this name has this spec. A name follows
    /// [`super::NAME_RULE`]: it names files, and the API reaches it by it.
    /// An existing map described by other graphs is [`MapError::OtherGraphs`].
    pub fn ensure_map(&mut self, name: &str, spec: &MapSpec) -> Result<(), MapError> {
        if let Some(map) = self.maps.get(name) {
            let existing = &map.row.spec;
            let same_layout = MapSpec {
                graphs: existing.graphs.clone(),
                calibration: existing.calibration,
                ..spec.clone()
            } == *existing;
            if !same_layout {
                return Err(MapError::SpecMismatch {
                    name: name.to_owned(),
                    existing: Box::new(existing.clone()),
                    requested: Box::new(spec.clone()),
                });
            }
            return existing.check_graphs(name, spec.graphs.as_deref());
        }
        let bad = |reason: String| MapError::BadSpec {
            name: name.to_owned(),
            reason,
        };
        if !super::valid_name(name) {
            return Err(bad(super::NAME_RULE.into()));
        }
        if spec.dim == 0 {
            return Err(bad("the key dimension must be at least 1".into()));
        }
        let index = VectorIndex::build(&spec.index, spec.dim, &[], &[]).map_err(|e| {
            bad(format!(
                "faiss cannot build '{}' with search parameters '{}': {e}",
                spec.index.factory(),
                spec.index.search()
            ))
        })?;
        let tx = self.store.begin()?;
        let row = self.store.insert_map(name, spec)?;
        tx.commit().map_err(self.store.sql())?;
        self.maps.insert(
            name.to_owned(),
            Map {
                row,
                index: Ok(index),
                snapshot_version: None,
            },
        );
        Ok(())
    }

    /// Adds scans to a map in one transaction, durable when this returns. A frame id the
    /// map holds already is skipped when its contents are the same and refused
    /// ([`MapError::Conflict`]) when they differ; a refused batch changes nothing. An IVF
    /// index is searched exactly until the map holds as many scans as its lists, then
    /// trained on all of them ([`IndexSpec::resolved`]).
    pub fn add(&mut self, name: &str, scans: &[Scan]) -> Result<AddReport, MapError> {
        let mut reports = self.add_batches(name, &[scans])?;
        reports.pop().unwrap_or(Ok(AddReport::default()))
    }

    /// Adds several independent batches to a map in one transaction (one fsync for all:
    /// a server commits concurrent uploads together this way). Each batch is judged as
    /// [`Maps::add`] judges one: a batch with a conflict or a bad key is refused alone,
    /// with its own error, and the others are added. The outer error is for a failure of
    /// the whole transaction, which then changes nothing.
    ///
    /// "The same contents" allows a difference of 1e-5 (relative) in the key and the
    /// descriptor: a learned descriptor computed in another batch of the inference engine
    /// differs in its last bits, and a client re-sending the same scan must not get a
    /// conflict for that.
    pub fn add_batches(
        &mut self,
        name: &str,
        batches: &[&[Scan]],
    ) -> Result<Vec<Result<AddReport, MapError>>, MapError> {
        let Self { store, maps, .. } = self;
        let map = map_mut(maps, name)?;
        let index = map
            .index
            .as_mut()
            .map_err(|reason| unavailable(name, reason))?;
        let mut reports = Vec::with_capacity(batches.len());
        let (mut ids, mut keys) = (Vec::new(), Vec::new());
        let tx = store.begin()?;
        for batch in batches {
            let scans = match batch
                .iter()
                .map(|scan| checked(name, scan, map.row.spec.dim, map.row.spec.keeps_scans))
                .collect::<Result<Vec<_>, _>>()
            {
                Ok(scans) => scans,
                Err(e) => {
                    reports.push(Err(e));
                    continue;
                }
            };
            // Judge the whole batch before inserting any of it, so that a refused batch
            // leaves nothing behind in the shared transaction.
            let mut report = AddReport::default();
            let mut new: Vec<&Scan> = Vec::new();
            let mut in_batch: HashMap<&str, &Scan> = HashMap::new();
            let mut conflict = None;
            for scan in &scans {
                let held = match in_batch.get(scan.place.frame_id.as_str()) {
                    Some(s) => Some((*s).clone()),
                    None => store.find(&map.row, &scan.place.frame_id)?,
                };
                match held {
                    Some(held) if same_contents(&held, scan) => report.present += 1,
                    Some(_) => {
                        conflict = Some(scan.place.frame_id.clone());
                        break;
                    }
                    None => {
                        in_batch.insert(&scan.place.frame_id, scan);
                        new.push(scan);
                    }
                }
            }
            if let Some(frame_id) = conflict {
                reports.push(Err(MapError::Conflict {
                    map: name.to_owned(),
                    frame_id,
                }));
                continue;
            }
            for scan in new {
                ids.push(store.insert(&map.row, scan)?);
                keys.extend_from_slice(&scan.key);
                report.added += 1;
            }
            reports.push(Ok(report));
        }
        if ids.is_empty() {
            return Ok(reports);
        }
        let version = store.bump_version(map.row.id)?;
        // An automatic index that this add outgrows is rebuilt as the bigger one it calls
        // for (a second or so at 100k: it happens when the size passes a threshold).
        let grown = index.needs_rebuild(&map.row.spec.index, index.len() + ids.len());
        let changed = if index.is_trained() && !grown {
            index.add(&ids, &keys).map_err(index_error(name, "add"))
        } else {
            rebuild(store, &map.row).map(|fresh| *index = fresh)
        };
        commit(store, map, tx, version, changed)?;
        Ok(reports)
    }

    /// Removes the scans with these frame ids (unknown ones are ignored) in one
    /// transaction; returns how many it removed.
    pub fn remove(&mut self, name: &str, frame_ids: &[&str]) -> Result<usize, MapError> {
        let Self { store, maps, .. } = self;
        let map = map_mut(maps, name)?;
        let index = map
            .index
            .as_mut()
            .map_err(|reason| unavailable(name, reason))?;
        let tx = store.begin()?;
        let ids = store.delete(&map.row, frame_ids)?;
        if ids.is_empty() {
            return Ok(0);
        }
        let version = store.bump_version(map.row.id)?;
        // HNSW cannot remove, and a partial removal cannot be trusted: rebuild from the
        // store as this transaction leaves it; so too an automatic index shrunk past a
        // threshold, so that it is always the one its size calls for.
        let changed = match index.remove(&ids) {
            Ok(n) if n == ids.len() && !index.needs_rebuild(&map.row.spec.index, index.len()) => {
                Ok(())
            }
            _ => rebuild(store, &map.row).map(|fresh| *index = fresh),
        };
        commit(store, map, tx, version, changed)?;
        Ok(ids.len())
    }

    /// Describes every scan of a map that keeps its scans again, and records `graphs` (the
    /// new descriptor's graph sha256) as what described the map. `describe` gets the kept
    /// clouds of up to `chunk` scans at a time and returns each one's key and descriptor
    /// ([`Scan::key`], [`Scan::descriptor`]), of any length that is the same for all. One
    /// transaction, the index rebuilt after: an error anywhere leaves the map as it was.
    /// Returns how many scans were described.
    pub fn redescribe<E, F>(
        &mut self,
        name: &str,
        graphs: Option<&str>,
        chunk: usize,
        mut describe: F,
    ) -> Result<usize, E>
    where
        E: From<MapError>,
        F: FnMut(&[PointCloud]) -> Result<Vec<Description>, E>,
    {
        let Self { store, maps, .. } = self;
        let map = map_mut(maps, name)?;
        if !map.row.spec.keeps_scans {
            return Err(MapError::NoKeptScans {
                map: name.to_owned(),
            }
            .into());
        }
        let tx = store.begin()?;
        let ids = store.ids(map.row.id)?;
        let mut dim = None;
        for ids in ids.chunks(chunk.max(1)) {
            let clouds = ids
                .iter()
                .map(|&id| store.cloud(&map.row, id))
                .collect::<Result<Vec<_>, _>>()?;
            let described = describe(&clouds)?;
            if described.len() != clouds.len() {
                return Err(MapError::BadVector {
                    map: name.to_owned(),
                    what: "redescribe".into(),
                    reason: format!("{} descriptions of {} scans", described.len(), clouds.len()),
                }
                .into());
            }
            for (&id, (key, descriptor)) in ids.iter().zip(described) {
                let dim = *dim.get_or_insert(key.len());
                let scan = Scan {
                    key,
                    descriptor,
                    ..store.scan(&map.row, id)?
                };
                store.redescribe(&map.row, id, &checked(name, &scan, dim, false)?)?;
            }
        }
        let mut row = map.row.clone();
        row.spec.graphs = graphs.map(str::to_owned);
        row.spec.dim = dim.unwrap_or(row.spec.dim);
        // Other graphs' distances: the old threshold says nothing of them.
        row.spec.calibration = None;
        store.set_description(&row)?;
        row.version = store.bump_version(row.id)?;
        let index = rebuild(store, &row)?;
        tx.commit().map_err(store.sql())?;
        // Only now: until the commit, the old index stands for the old store.
        map.row = row;
        map.index = Ok(index);
        Ok(ids.len())
    }

    /// Deletes a map: its scans, its spec and its snapshot.
    pub fn delete_map(&mut self, name: &str) -> Result<(), MapError> {
        let map = self.get(name)?;
        let tx = self.store.begin()?;
        self.store.delete_map(map.row.id)?;
        tx.commit().map_err(self.store.sql())?;
        self.maps.remove(name);
        self.snapshots.remove(name);
        Ok(())
    }

    /// The `k` scans of a map whose keys are nearest to `query`, nearest first.
    pub fn search(&mut self, name: &str, query: &[f32], k: usize) -> Result<Vec<Hit>, MapError> {
        let Self { store, maps, .. } = self;
        let map = map_mut(maps, name)?;
        let index = map
            .index
            .as_mut()
            .map_err(|reason| unavailable(name, reason))?;
        let query = normalised(query, map.row.spec.dim).map_err(|reason| MapError::BadVector {
            map: name.to_owned(),
            what: "query".into(),
            reason,
        })?;
        let found = index
            .search(&query, k)
            .map_err(index_error(name, "search"))?;
        found
            .into_iter()
            .map(|(id, squared_l2)| {
                let scan = store.scan(&map.row, id)?;
                Ok(Hit {
                    place: scan.place,
                    distance: squared_l2 / 2.0,
                    descriptor: scan.descriptor,
                })
            })
            .collect()
    }

    /// Writes a map's snapshot if the store has changed since the last one; returns
    /// whether it wrote one.
    pub fn snapshot(&mut self, name: &str) -> Result<bool, MapError> {
        let Self {
            store,
            snapshots,
            maps,
            ..
        } = self;
        let map = map_mut(maps, name)?;
        if map.snapshot_version == Some(map.row.version) {
            return Ok(false);
        }
        let index = map
            .index
            .as_ref()
            .map_err(|reason| unavailable(name, reason))?;
        snapshots.write(name, index, store.coverage(&map.row)?)?;
        map.snapshot_version = Some(map.row.version);
        Ok(true)
    }

    /// Snapshots every changed map and closes the directory. Dropping [`Maps`] without
    /// closing loses nothing: the next open rebuilds the indexes that lack a snapshot.
    pub fn close(mut self) -> Result<(), MapError> {
        let names: Vec<String> = self.maps.keys().cloned().collect();
        for name in names {
            self.snapshot(&name)?;
        }
        Ok(())
    }

    fn get(&self, name: &str) -> Result<&Map, MapError> {
        self.maps
            .get(name)
            .ok_or_else(|| no_such_map(name, &self.maps))
    }
}

/// A map's index from its snapshot when that covers exactly the store's scans, else
/// rebuilt from the store (and snapshotted, so that the next open is quick).
/// Snapshots are only ever made from a store: a snapshot folder with files but no store
/// beside it means the store was lost, and a new empty one would make the maps vanish and
/// their snapshots be cleaned away as leftovers. Refused, and nothing deleted.
fn refuse_snapshots_without_store(store: &Path, snapshots: &Path) -> Result<(), MapError> {
    if store.exists() {
        return Ok(());
    }
    let count = std::fs::read_dir(snapshots).map_or(0, |entries| entries.flatten().count());
    if count == 0 {
        return Ok(());
    }
    Err(MapError::StoreUnusable {
        path: store.to_owned(),
        reason: format!(
            "it is missing while {} holds {count} snapshot files of the maps it held: \
             restore the store (from a backup), or move the snapshots folder away to start \
             with no maps; nothing was deleted",
            snapshots.display()
        ),
    })
}

fn load(store: &Store, snapshots: &Snapshots, row: MapRow) -> Result<Map, MapError> {
    let covers = store.coverage(&row)?;
    let spec = &row.spec;
    match snapshots.load(&row.name, &spec.index, spec.dim, &covers) {
        Ok(index) => Ok(Map {
            snapshot_version: Some(row.version),
            index: Ok(index),
            row,
        }),
        Err(reason) => {
            tracing::warn!(map = %row.name, %reason, "rebuilding the index from the store");
            let index = match rebuild(store, &row) {
                Ok(index) => index,
                // faiss refusing this map's index (an IVF map shrunk below its lists) leaves
                // this one map unavailable, saying why, and every other map in use.
                Err(e @ MapError::Index { .. }) => {
                    tracing::error!(map = %row.name, error = %e, "index unavailable");
                    return Ok(Map {
                        index: Err(format!(
                            "its index could not be rebuilt from the store: {e}"
                        )),
                        snapshot_version: None,
                        row,
                    });
                }
                Err(e) => return Err(e),
            };
            let snapshot_version = match snapshots.write(&row.name, &index, covers) {
                Ok(()) => Some(row.version),
                Err(e) => {
                    tracing::warn!(map = %row.name, error = %e, "could not snapshot the rebuilt index");
                    None
                }
            };
            Ok(Map {
                row,
                index: Ok(index),
                snapshot_version,
            })
        }
    }
}

/// The index of every key the store holds for a map (as the current transaction, if
/// any, sees them).
fn rebuild(store: &Store, row: &MapRow) -> Result<VectorIndex, MapError> {
    let (ids, keys) = store.keys(row)?;
    VectorIndex::build(&row.spec.index, row.spec.dim, &ids, &keys)
        .map_err(index_error(&row.name, "build"))
}

/// Ends a change of the store that the index has followed (`changed` is `Ok`) or not:
/// commits it and moves the map to its new version, or rolls it back and repairs.
fn commit(
    store: &Store,
    map: &mut Map,
    tx: Transaction<'_>,
    version: i64,
    changed: Result<(), MapError>,
) -> Result<(), MapError> {
    // On an error the closure, and the transaction with it, is dropped (rolled back)
    // before the repair reads the store.
    match changed.and_then(|()| tx.commit().map_err(store.sql())) {
        Ok(()) => {
            map.row.version = version;
            Ok(())
        }
        Err(e) => Err(repair(store, map, e)),
    }
}

/// After a failed change: the index is rebuilt from the committed store, or marked
/// unavailable if even that fails. Returns the original error.
fn repair(store: &Store, map: &mut Map, error: MapError) -> MapError {
    match rebuild(store, &map.row) {
        Ok(index) => map.index = Ok(index),
        Err(e) => {
            tracing::error!(map = %map.row.name, error = %e, "index unavailable");
            map.index = Err(format!("after '{error}', rebuilding failed: {e}"));
        }
    }
    error
}

/// The scan with its key (of `dim` values) normalised, or why it is refused; with
/// `needs_points` (a map that keeps its scans) a scan must bring its points.
fn checked(name: &str, scan: &Scan, dim: usize, needs_points: bool) -> Result<Scan, MapError> {
    let bad = |reason: String| MapError::BadVector {
        map: name.to_owned(),
        what: format!("frame id '{}'", scan.place.frame_id),
        reason,
    };
    if needs_points && scan.cloud.is_none() {
        return Err(bad(
            "the map keeps its scans, and this one comes without its points".into(),
        ));
    }
    let key = normalised(&scan.key, dim).map_err(bad)?;
    if scan.place.pose.iter().any(|v| !v.is_finite()) || !scan.place.timestamp.is_finite() {
        return Err(bad("the pose or the timestamp is not finite".into()));
    }
    if let Some(d) = &scan.descriptor
        && d.iter().any(|v| !v.is_finite())
    {
        return Err(bad("the descriptor holds a NaN or infinite value".into()));
    }
    Ok(Scan {
        key,
        ..scan.clone()
    })
}

/// Whether a held scan and a new one are the same: the same place, and keys and
/// descriptors equal up to a relative 1e-5 (see [`Maps::add_batches`]).
fn same_contents(held: &Scan, new: &Scan) -> bool {
    let close = |a: &[f32], b: &[f32]| {
        a.len() == b.len()
            && a.iter()
                .zip(b)
                .all(|(x, y)| (x - y).abs() <= 1e-5 * x.abs().max(y.abs()).max(1.0))
    };
    held.place == new.place
        && close(&held.key, &new.key)
        && match (&held.descriptor, &new.descriptor) {
            (None, None) => true,
            (Some(a), Some(b)) => close(a, b),
            _ => false,
        }
}

/// `v / |v|`, refusing a wrong length, non-finite values and the zero vector.
fn normalised(v: &[f32], dim: usize) -> Result<Vec<f32>, String> {
    if v.len() != dim {
        return Err(format!(
            "{} values where the map's keys have {dim}",
            v.len()
        ));
    }
    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if !norm.is_finite() {
        return Err("a NaN or infinite value".into());
    }
    if norm == 0.0 {
        return Err("the zero vector has no direction".into());
    }
    Ok(v.iter().map(|x| x / norm).collect())
}

fn index_error(map: &str, operation: &'static str) -> impl Fn(faiss::error::Error) -> MapError {
    let map = map.to_owned();
    move |cause| MapError::Index {
        map: map.clone(),
        operation,
        cause,
    }
}

fn unavailable(name: &str, reason: &str) -> MapError {
    MapError::Unavailable {
        map: name.to_owned(),
        reason: reason.to_owned(),
    }
}

fn map_mut<'a>(maps: &'a mut BTreeMap<String, Map>, name: &str) -> Result<&'a mut Map, MapError> {
    if !maps.contains_key(name) {
        return Err(no_such_map(name, maps));
    }
    Ok(maps.get_mut(name).expect("checked above"))
}

fn no_such_map(name: &str, maps: &BTreeMap<String, Map>) -> MapError {
    let known: Vec<&str> = maps.keys().map(String::as_str).collect();
    MapError::NoSuchMap {
        name: name.to_owned(),
        known: if known.is_empty() {
            "none".into()
        } else {
            known.join(", ")
        },
    }
}
