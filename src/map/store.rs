//! The SQLite half of a map directory: every map's spec and every scan's place, key and
//! descriptor. WAL with synchronous FULL: a committed transaction is on disk.

#[cfg(unix)]
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use rusqlite::{Connection, OptionalExtension, Transaction, params};

use super::{IndexSpec, MapError, MapSpec, Place, Scan};
use crate::lidar::cloud::{Point, PointCloud};
use crate::lidar::source::ScanSource;

/// The schema this build reads and writes (`PRAGMA user_version`); older versions are
/// upgraded at open: 1 had no row checksums, 2 no graphs, kept points nor sensor (its
/// maps were all of KITTI's scans), 3 no calibration.
const SCHEMA_VERSION: i64 = 4;

// AUTOINCREMENT: ids are never reused, so an id in an old snapshot cannot name a newer
// scan. `version` counts the committed changes of a map: a snapshot records the version
// it covers. `crc` is the CRC-32 of a scan's row (`row_crc`), checked on every read: a
// row changed outside itdnet is an error, never a wrong pose. `graphs` is the sha256 of
// the graph that described a map (NULL: none, or not recorded). `clouds` holds the points
// of a map that keeps its scans, zstd with its checksum: a damaged blob fails to decode.
// `calibration` is a map's own match threshold as JSON ([`Calibration`]; NULL: none).
const SCHEMA: &str = "
CREATE TABLE maps (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    name TEXT NOT NULL UNIQUE,
    descriptor TEXT NOT NULL,
    dim INTEGER NOT NULL,
    factory TEXT NOT NULL,
    search TEXT NOT NULL,
    version INTEGER NOT NULL DEFAULT 0,
    graphs TEXT,
    keeps_scans INTEGER NOT NULL DEFAULT 0,
    sensor TEXT NOT NULL DEFAULT 'hdl64',
    intensity_scale REAL NOT NULL DEFAULT 1.0,
    calibration TEXT
);
CREATE TABLE scans (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    map INTEGER NOT NULL REFERENCES maps(id),
    frame_id TEXT NOT NULL,
    sequence TEXT NOT NULL,
    frame INTEGER NOT NULL,
    timestamp REAL NOT NULL,
    pose BLOB NOT NULL,
    key BLOB NOT NULL,
    descriptor BLOB,
    crc INTEGER NOT NULL,
    UNIQUE (map, frame_id)
);
CREATE INDEX scans_by_map ON scans (map, id);
CREATE TABLE clouds (
    scan INTEGER PRIMARY KEY REFERENCES scans(id) ON DELETE CASCADE,
    points BLOB NOT NULL
);
";

/// What version 2 lacks.
const UPGRADE_TO_3: &str = "
ALTER TABLE maps ADD COLUMN graphs TEXT;
ALTER TABLE maps ADD COLUMN keeps_scans INTEGER NOT NULL DEFAULT 0;
ALTER TABLE maps ADD COLUMN sensor TEXT NOT NULL DEFAULT 'hdl64';
ALTER TABLE maps ADD COLUMN intensity_scale REAL NOT NULL DEFAULT 1.0;
CREATE TABLE clouds (
    scan INTEGER PRIMARY KEY REFERENCES scans(id) ON DELETE CASCADE,
    points BLOB NOT NULL
);
";

/// What version 3 lacks.
const UPGRADE_TO_4: &str = "ALTER TABLE maps ADD COLUMN calibration TEXT;";

/// A map as the store records it.
#[derive(Clone, Debug)]
pub(crate) struct MapRow {
    pub id: i64,
    pub name: String,
    pub spec: MapSpec,
    pub version: i64,
}

/// A scan row's columns that its checksum covers, in order.
const ROW: &str = "frame_id, sequence, frame, timestamp, pose, key, descriptor";

/// A scan row as stored.
struct RawRow {
    frame_id: String,
    sequence: String,
    frame: i64,
    timestamp: f64,
    pose: Vec<u8>,
    key: Vec<u8>,
    descriptor: Option<Vec<u8>>,
}

impl RawRow {
    /// The [`ROW`] columns of a query's row, from column `first` on.
    fn read(r: &rusqlite::Row<'_>, first: usize) -> rusqlite::Result<Self> {
        Ok(Self {
            frame_id: r.get(first)?,
            sequence: r.get(first + 1)?,
            frame: r.get(first + 2)?,
            timestamp: r.get(first + 3)?,
            pose: r.get(first + 4)?,
            key: r.get(first + 5)?,
            descriptor: r.get(first + 6)?,
        })
    }

    /// The row of a scan.
    fn of(scan: &Scan) -> Self {
        let p = &scan.place;
        Self {
            frame_id: p.frame_id.clone(),
            sequence: p.sequence.clone(),
            frame: i64::from(p.frame),
            timestamp: p.timestamp,
            pose: to_blob(&p.pose, f64::to_le_bytes),
            key: to_blob(&scan.key, f32::to_le_bytes),
            descriptor: scan
                .descriptor
                .as_deref()
                .map(|d| to_blob(d, f32::to_le_bytes)),
        }
    }

    /// CRC-32 of every column, each prefixed by its length so that no two rows read alike.
    fn crc(&self) -> i64 {
        let mut crc = crc32fast::Hasher::new();
        let mut field = |bytes: &[u8]| {
            crc.update(&(bytes.len() as u64).to_le_bytes());
            crc.update(bytes);
        };
        field(self.frame_id.as_bytes());
        field(self.sequence.as_bytes());
        field(&self.frame.to_le_bytes());
        field(&self.timestamp.to_le_bytes());
        field(&self.pose);
        field(&self.key);
        match &self.descriptor {
            Some(d) => field(d),
            None => field(b"none"),
        }
        i64::from(crc.finalize())
    }
}

/// What a snapshot must match to stand for a map's scans: the map's row, its version,
/// and the ids it holds (count and checksum).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub(crate) struct Coverage {
    pub map_id: i64,
    pub version: i64,
    pub count: u64,
    pub ids_crc32: u32,
}

pub(crate) struct Store {
    conn: Connection,
    path: PathBuf,
}

impl Store {
    /// Opens or creates the store; refuses a file that is not a store of this schema.
    pub fn open(path: &Path) -> Result<Self, MapError> {
        let unusable = |reason: String| MapError::StoreUnusable {
            path: path.to_owned(),
            reason,
        };
        // Created empty and private first: SQLite gives its journal files the same mode.
        #[cfg(unix)]
        if !path.exists() {
            std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .mode(0o600)
                .open(path)
                .map_err(|e| unusable(e.to_string()))?;
        }
        let conn = Connection::open(path).map_err(|e| unusable(e.to_string()))?;
        let store = Self {
            conn,
            path: path.to_owned(),
        };
        // The first read of the file: a file that is not SQLite fails here.
        let mode: String = store
            .conn
            .query_row("PRAGMA journal_mode = WAL", [], |r| r.get(0))
            .map_err(|e| unusable(e.to_string()))?;
        if mode != "wal" {
            return Err(unusable(format!("journal mode is {mode}, not wal")));
        }
        store
            .conn
            .execute_batch("PRAGMA synchronous = FULL; PRAGMA foreign_keys = ON;")
            .map_err(store.sql())?;
        let version: i64 = store
            .conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .map_err(store.sql())?;
        let tables: i64 = store
            .conn
            .query_row("SELECT count(*) FROM sqlite_schema", [], |r| r.get(0))
            .map_err(|e| unusable(e.to_string()))?;
        match (version, tables) {
            (0, 0) => {
                let tx = store.begin()?;
                tx.execute_batch(SCHEMA).map_err(store.sql())?;
                tx.pragma_update(None, "user_version", SCHEMA_VERSION)
                    .map_err(store.sql())?;
                tx.commit().map_err(store.sql())?;
            }
            (1..=3, _) => {
                store.check_pages()?;
                store.upgrade(version)?;
            }
            (SCHEMA_VERSION, _) => store.check_pages()?,
            (newer, _) if newer > SCHEMA_VERSION => {
                return Err(unusable(format!(
                    "schema version {newer}, written by a newer itdnet; this build reads \
                     version {SCHEMA_VERSION}"
                )));
            }
            _ => {
                return Err(unusable(format!(
                    "schema version {version} ({tables} tables), this build reads version \
                     {SCHEMA_VERSION}: it is not a map store of this build"
                )));
            }
        }
        Ok(store)
    }

    /// SQLite's quick_check: a damaged page would otherwise surface later, as 500s on the
    /// queries that touch it (quick_check reads every page, skipping the indexes).
    fn check_pages(&self) -> Result<(), MapError> {
        let check: String = self
            .conn
            .query_row("PRAGMA quick_check(1)", [], |r| r.get(0))
            .map_err(|e| self.unusable(e.to_string()))?;
        if check != "ok" {
            return Err(self.unusable(format!(
                "SQLite's quick_check found damage ({check}): restore the store from a backup"
            )));
        }
        Ok(())
    }

    /// Upgrades a store of an older schema `version` to this one, in one transaction: a
    /// version-1 store's rows get their checksums; maps get their graphs (unrecorded) and
    /// the table of kept points, then their calibration (none).
    fn upgrade(&self, version: i64) -> Result<(), MapError> {
        let tx = self.begin()?;
        if version == 1 {
            self.add_row_checksums(&tx)?;
        }
        if version < 3 {
            tx.execute_batch(UPGRADE_TO_3).map_err(self.sql())?;
        }
        tx.execute_batch(UPGRADE_TO_4).map_err(self.sql())?;
        tx.pragma_update(None, "user_version", SCHEMA_VERSION)
            .map_err(self.sql())?;
        tx.commit().map_err(self.sql())
    }

    /// Gives every scan row its checksum (schema version 1 to 2).
    fn add_row_checksums(&self, tx: &Transaction<'_>) -> Result<(), MapError> {
        tx.execute_batch("ALTER TABLE scans ADD COLUMN crc INTEGER NOT NULL DEFAULT 0")
            .map_err(self.sql())?;
        {
            let mut rows = tx
                .prepare(&format!("SELECT id, {ROW} FROM scans"))
                .map_err(self.sql())?;
            let mut update = tx
                .prepare("UPDATE scans SET crc = ?1 WHERE id = ?2")
                .map_err(self.sql())?;
            let ids_and_crcs = rows
                .query_map([], |r| Ok((r.get::<_, i64>(0)?, RawRow::read(r, 1)?.crc())))
                .map_err(self.sql())?
                .collect::<Result<Vec<_>, _>>()
                .map_err(self.sql())?;
            for (id, crc) in ids_and_crcs {
                update.execute(params![crc, id]).map_err(self.sql())?;
            }
        }
        Ok(())
    }

    /// Wraps an SQLite error with the store's path.
    pub fn sql(&self) -> impl Fn(rusqlite::Error) -> MapError + '_ {
        |cause| MapError::Store {
            path: self.path.clone(),
            cause,
        }
    }

    fn unusable(&self, reason: String) -> MapError {
        MapError::StoreUnusable {
            path: self.path.clone(),
            reason,
        }
    }

    /// Starts a transaction the store's methods then run in; dropping it rolls back.
    pub fn begin(&self) -> Result<Transaction<'_>, MapError> {
        self.conn.unchecked_transaction().map_err(self.sql())
    }

    pub fn maps(&self) -> Result<Vec<MapRow>, MapError> {
        let mut stmt = self
            .conn
            .prepare(
                "SELECT id, name, descriptor, dim, factory, search, version, graphs, keeps_scans, \
                 sensor, intensity_scale, calibration FROM maps",
            )
            .map_err(self.sql())?;
        let rows = stmt
            .query_map([], |r| {
                Ok((
                    (
                        r.get::<_, i64>(0)?,
                        r.get::<_, String>(1)?,
                        r.get::<_, String>(2)?,
                        r.get::<_, i64>(3)?,
                    ),
                    (r.get::<_, String>(4)?, r.get::<_, String>(5)?),
                    (
                        r.get::<_, i64>(6)?,
                        r.get::<_, Option<String>>(7)?,
                        r.get::<_, bool>(8)?,
                    ),
                    (
                        r.get::<_, String>(9)?,
                        r.get::<_, f64>(10)?,
                        r.get::<_, Option<String>>(11)?,
                    ),
                ))
            })
            .map_err(self.sql())?;
        rows.map(|row| {
            let (
                (id, name, descriptor, dim),
                (factory, search),
                (version, graphs, keeps_scans),
                (sensor, intensity_scale, calibration),
            ) = row.map_err(self.sql())?;
            let sensor = sensor
                .parse()
                .map_err(|e| self.unusable(format!("map '{name}': {e}")))?;
            let index = IndexSpec::new(&factory, &search)
                .map_err(|reason| self.unusable(format!("map '{name}': {reason}")))?;
            let dim = usize::try_from(dim)
                .map_err(|_| self.unusable(format!("map '{name}': dimension {dim}")))?;
            let calibration = calibration
                .map(|text| serde_json::from_str(&text))
                .transpose()
                .map_err(|e| self.unusable(format!("map '{name}': calibration: {e}")))?;
            Ok(MapRow {
                id,
                spec: MapSpec {
                    descriptor,
                    dim,
                    index,
                    graphs,
                    keeps_scans,
                    source: ScanSource {
                        sensor,
                        intensity_scale,
                    },
                    calibration,
                },
                name,
                version,
            })
        })
        .collect()
    }

    pub fn insert_map(&self, name: &str, spec: &MapSpec) -> Result<MapRow, MapError> {
        self.conn
            .execute(
                "INSERT INTO maps (name, descriptor, dim, factory, search, graphs, keeps_scans, \
                 sensor, intensity_scale, calibration) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
                params![
                    name,
                    spec.descriptor,
                    spec.dim as i64,
                    spec.index.factory(),
                    spec.index.search(),
                    spec.graphs,
                    spec.keeps_scans,
                    spec.source.sensor.name(),
                    spec.source.intensity_scale,
                    calibration_json(spec),
                ],
            )
            .map_err(self.sql())?;
        Ok(MapRow {
            id: self.conn.last_insert_rowid(),
            name: name.to_owned(),
            spec: spec.clone(),
            version: 0,
        })
    }

    pub fn delete_map(&self, map_id: i64) -> Result<(), MapError> {
        self.conn
            .execute("DELETE FROM scans WHERE map = ?1", [map_id])
            .map_err(self.sql())?;
        self.conn
            .execute("DELETE FROM maps WHERE id = ?1", [map_id])
            .map_err(self.sql())?;
        Ok(())
    }

    /// Counts one more committed change of a map; returns the new version.
    pub fn bump_version(&self, map_id: i64) -> Result<i64, MapError> {
        self.conn
            .query_row(
                "UPDATE maps SET version = version + 1 WHERE id = ?1 RETURNING version",
                [map_id],
                |r| r.get(0),
            )
            .map_err(self.sql())
    }

    /// The ids of a map's scans, ascending.
    pub fn ids(&self, map_id: i64) -> Result<Vec<i64>, MapError> {
        let mut stmt = self
            .conn
            .prepare_cached("SELECT id FROM scans WHERE map = ?1 ORDER BY id")
            .map_err(self.sql())?;
        stmt.query_map([map_id], |r| r.get(0))
            .map_err(self.sql())?
            .collect::<Result<_, _>>()
            .map_err(self.sql())
    }

    /// Up to `limit` ids of a map's scans above `after`, ascending.
    pub fn ids_after(&self, map_id: i64, after: i64, limit: usize) -> Result<Vec<i64>, MapError> {
        let mut stmt = self
            .conn
            .prepare_cached("SELECT id FROM scans WHERE map = ?1 AND id > ?2 ORDER BY id LIMIT ?3")
            .map_err(self.sql())?;
        let limit = i64::try_from(limit).unwrap_or(i64::MAX);
        stmt.query_map(params![map_id, after, limit], |r| r.get(0))
            .map_err(self.sql())?
            .collect::<Result<_, _>>()
            .map_err(self.sql())
    }

    pub fn coverage(&self, map: &MapRow) -> Result<Coverage, MapError> {
        let ids = self.ids(map.id)?;
        let mut crc = crc32fast::Hasher::new();
        for id in &ids {
            crc.update(&id.to_le_bytes());
        }
        Ok(Coverage {
            map_id: map.id,
            version: map.version,
            count: ids.len() as u64,
            ids_crc32: crc.finalize(),
        })
    }

    /// Every key of a map with its id, ascending; a key of the wrong length makes the
    /// store unusable (the index could not be rebuilt from it).
    pub fn keys(&self, map: &MapRow) -> Result<(Vec<i64>, Vec<f32>), MapError> {
        let mut stmt = self
            .conn
            .prepare_cached(&format!(
                "SELECT id, {ROW}, crc FROM scans WHERE map = ?1 ORDER BY id"
            ))
            .map_err(self.sql())?;
        let mut rows = stmt.query([map.id]).map_err(self.sql())?;
        let (mut ids, mut keys) = (Vec::new(), Vec::new());
        while let Some(row) = rows.next().map_err(self.sql())? {
            let id: i64 = row.get(0).map_err(self.sql())?;
            let raw = self.checked(map, id, row, 1)?;
            let key = from_blob(&raw.key, f32::from_le_bytes)
                .filter(|k| k.len() == map.spec.dim)
                .ok_or_else(|| {
                    self.unusable(format!(
                        "map '{}', scan row {id}: the key is not {} float32 values",
                        map.name, map.spec.dim
                    ))
                })?;
            ids.push(id);
            keys.extend(key);
        }
        Ok((ids, keys))
    }

    /// The scan of a map with this frame id, if there is one.
    pub fn find(&self, map: &MapRow, frame_id: &str) -> Result<Option<Scan>, MapError> {
        let id: Option<i64> = self
            .conn
            .prepare_cached("SELECT id FROM scans WHERE map = ?1 AND frame_id = ?2")
            .and_then(|mut s| {
                s.query_row(params![map.id, frame_id], |r| r.get(0))
                    .optional()
            })
            .map_err(self.sql())?;
        id.map(|id| self.scan(map, id)).transpose()
    }

    /// The [`ROW`] columns of a row from column `first` on, and its checksum after them,
    /// verified: a row changed outside itdnet is an error naming the map and the frame.
    fn checked(
        &self,
        map: &MapRow,
        id: i64,
        row: &rusqlite::Row<'_>,
        first: usize,
    ) -> Result<RawRow, MapError> {
        let raw = RawRow::read(row, first).map_err(self.sql())?;
        let stored: i64 = row.get(first + 7).map_err(self.sql())?;
        if raw.crc() != stored {
            return Err(self.unusable(format!(
                "map '{}', scan row {id} (frame id '{}'): the row does not match its checksum \
                 (changed outside itdnet): restore the store from a backup",
                map.name, raw.frame_id
            )));
        }
        Ok(raw)
    }

    /// The scan with this id, which the map must hold.
    pub fn scan(&self, map: &MapRow, id: i64) -> Result<Scan, MapError> {
        let mut stmt = self
            .conn
            .prepare_cached(&format!(
                "SELECT {ROW}, crc FROM scans WHERE id = ?1 AND map = ?2"
            ))
            .map_err(self.sql())?;
        let mut rows = stmt.query(params![id, map.id]).map_err(self.sql())?;
        let bad = |what: &str| self.unusable(format!("map '{}', scan row {id}: {what}", map.name));
        let row = rows
            .next()
            .map_err(self.sql())?
            .ok_or_else(|| bad("missing"))?;
        let raw = self.checked(map, id, row, 0)?;
        let pose: [f64; 16] = from_blob(&raw.pose, f64::from_le_bytes)
            .and_then(|p| p.try_into().ok())
            .ok_or_else(|| bad("the pose is not 16 float64 values"))?;
        let frame = u32::try_from(raw.frame).map_err(|_| bad("the frame index is out of range"))?;
        let key =
            from_blob(&raw.key, f32::from_le_bytes).ok_or_else(|| bad("the key is malformed"))?;
        let descriptor = match raw.descriptor {
            None => None,
            Some(d) => Some(
                from_blob(&d, f32::from_le_bytes)
                    .ok_or_else(|| bad("the descriptor is malformed"))?,
            ),
        };
        let place = Place {
            frame_id: raw.frame_id,
            sequence: raw.sequence,
            frame,
            timestamp: raw.timestamp,
            pose,
        };
        Ok(Scan {
            place,
            key,
            descriptor,
            cloud: None,
        })
    }

    /// Inserts a scan, with its points when the map keeps them (the caller has checked
    /// that the scan brings them).
    pub fn insert(&self, map: &MapRow, scan: &Scan) -> Result<i64, MapError> {
        let row = RawRow::of(scan);
        self.conn
            .prepare_cached(&format!(
                "INSERT INTO scans (map, {ROW}, crc) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)"
            ))
            .and_then(|mut s| {
                s.execute(params![
                    map.id,
                    row.frame_id,
                    row.sequence,
                    row.frame,
                    row.timestamp,
                    row.pose,
                    row.key,
                    row.descriptor,
                    row.crc(),
                ])
            })
            .map_err(self.sql())?;
        let id = self.conn.last_insert_rowid();
        if let (true, Some(cloud)) = (map.spec.keeps_scans, &scan.cloud) {
            self.conn
                .prepare_cached("INSERT INTO clouds (scan, points) VALUES (?1, ?2)")
                .and_then(|mut s| s.execute(params![id, points_blob(cloud)]))
                .map_err(self.sql())?;
        }
        Ok(id)
    }

    /// The kept points of the scan with this id.
    pub fn cloud(&self, map: &MapRow, id: i64) -> Result<PointCloud, MapError> {
        let blob: Option<Vec<u8>> = self
            .conn
            .prepare_cached(
                "SELECT points FROM clouds JOIN scans ON scans.id = clouds.scan \
                 WHERE clouds.scan = ?1 AND scans.map = ?2",
            )
            .and_then(|mut s| s.query_row(params![id, map.id], |r| r.get(0)).optional())
            .map_err(self.sql())?;
        let bad = |what: &str| {
            self.unusable(format!(
                "map '{}', scan row {id}: {what}: restore the store from a backup",
                map.name
            ))
        };
        let blob = blob.ok_or_else(|| bad("its kept points are missing"))?;
        let bytes = zstd::stream::decode_all(blob.as_slice())
            .map_err(|e| bad(&format!("its kept points do not decode ({e})")))?;
        let values = from_blob(&bytes, f32::from_le_bytes)
            .filter(|v| v.len() % 4 == 0)
            .ok_or_else(|| bad("its kept points are not x, y, z, intensity float32 values"))?;
        Ok(PointCloud::new(
            values
                .chunks_exact(4)
                .map(|p| Point {
                    x: p[0],
                    y: p[1],
                    z: p[2],
                    intensity: p[3],
                })
                .collect(),
        ))
    }

    /// Replaces the key and the descriptor of the scan with this id (its checksum with
    /// them).
    pub fn redescribe(&self, map: &MapRow, id: i64, scan: &Scan) -> Result<(), MapError> {
        let row = RawRow::of(scan);
        self.conn
            .prepare_cached(
                "UPDATE scans SET key = ?1, descriptor = ?2, crc = ?3 WHERE id = ?4 AND map = ?5",
            )
            .and_then(|mut s| s.execute(params![row.key, row.descriptor, row.crc(), id, map.id]))
            .map_err(self.sql())?;
        Ok(())
    }

    /// Records what describes a map now: its graphs, its key length and its calibration.
    pub fn set_description(&self, map: &MapRow) -> Result<(), MapError> {
        self.conn
            .execute(
                "UPDATE maps SET graphs = ?1, dim = ?2, calibration = ?3 WHERE id = ?4",
                params![
                    map.spec.graphs,
                    map.spec.dim as i64,
                    calibration_json(&map.spec),
                    map.id
                ],
            )
            .map_err(self.sql())?;
        Ok(())
    }

    /// Deletes the scans with these frame ids; returns the ids of those that existed.
    pub fn delete(&self, map: &MapRow, frame_ids: &[&str]) -> Result<Vec<i64>, MapError> {
        let mut stmt = self
            .conn
            .prepare_cached("DELETE FROM scans WHERE map = ?1 AND frame_id = ?2 RETURNING id")
            .map_err(self.sql())?;
        let mut ids = Vec::new();
        for frame_id in frame_ids {
            let id: Option<i64> = stmt
                .query_row(params![map.id, frame_id], |r| r.get(0))
                .optional()
                .map_err(self.sql())?;
            ids.extend(id);
        }
        Ok(ids)
    }
}

/// A spec's calibration as the `calibration` column holds it.
fn calibration_json(spec: &MapSpec) -> Option<String> {
    // Plain numbers: serialising them cannot fail.
    spec.calibration
        .and_then(|c| serde_json::to_string(&c).ok())
}

/// A cloud as the store keeps it: x, y, z, intensity as little-endian f32, zstd with its
/// content checksum.
fn points_blob(cloud: &PointCloud) -> Vec<u8> {
    let raw: Vec<u8> = cloud
        .points
        .iter()
        .flat_map(|p| [p.x, p.y, p.z, p.intensity])
        .flat_map(f32::to_le_bytes)
        .collect();
    let mut compressor =
        zstd::bulk::Compressor::new(1).expect("zstd level 1 is a valid compression level");
    compressor
        .set_parameter(zstd::zstd_safe::CParameter::ChecksumFlag(true))
        .and_then(|()| compressor.compress(&raw))
        .expect("zstd compresses into a growing buffer")
}

/// The little-endian bytes of f32 or f64 values (`f32::to_le_bytes`).
fn to_blob<T: Copy, const N: usize>(values: &[T], le: fn(T) -> [u8; N]) -> Vec<u8> {
    values.iter().flat_map(|&v| le(v)).collect()
}

/// The values of a blob of little-endian f32 or f64 (`f32::from_le_bytes`); `None` when
/// its length is not a whole number of values.
fn from_blob<T, const N: usize>(blob: &[u8], le: fn([u8; N]) -> T) -> Option<Vec<T>> {
    let (values, rest) = blob.as_chunks::<N>();
    rest.is_empty()
        .then(|| values.iter().map(|&v| le(v)).collect())
}
