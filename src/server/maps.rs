//! The server's maps: one [`Maps`] directory behind a mutex, and a writer thread that
//! commits concurrent uploads together.
//!
//! Every commit of the store is an fsync (synchronous FULL: what is acknowledged
//! survives kill -9), about 17 ms on this machine's disk: one transaction per upload
//! would cap uploads near 60/s. The writer takes every upload waiting when it wakes and
//! commits them as one transaction ([`Maps::add_batches`]), each upload still judged on
//! its own; an upload is answered only after that commit. Idle, the writer snapshots
//! the indexes that changed, so that a restart is quick; a crash loses no scan either
//! way (the store is the truth, see [`crate::map`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tokio::sync::oneshot;

use super::error::ApiError;
use super::metrics::{Metrics, Stage};
use crate::descriptor::Rank;
use crate::fsutil::IoError;
use crate::map::{AddReport, Calibration, MapError, MapSpec, Maps, Scan, lock};
use crate::place::PlaceError;
use crate::place::calibrate::{Calibrating, calibrate};

/// Uploads committed in one transaction, at most.
const GROUP: usize = 64;

/// Idle time after which changed maps are snapshotted.
const SNAPSHOT_IDLE: Duration = Duration::from_secs(5);

struct Write {
    map: String,
    scans: Vec<Scan>,
    reply: oneshot::Sender<Result<AddReport, MapError>>,
}

/// The maps of the server's data folder.
pub struct MapService {
    dir: PathBuf,
    maps: Arc<Mutex<Maps>>,
    writer: Mutex<Option<(mpsc::Sender<Write>, JoinHandle<()>)>>,
    /// The calibration running: one at a time, so that it takes one core.
    calibrating: Arc<Mutex<Option<Running>>>,
}

/// A calibration that runs: its map, and the flag that stops it.
struct Running {
    map: String,
    stop: Arc<AtomicBool>,
}

/// Sets a flag when dropped, however the scope it lives in ends.
struct SetOnDrop(Arc<AtomicBool>);

impl Drop for SetOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Release);
    }
}

/// Lets the next calibration start when dropped: when a calibration's thread is done with
/// the maps.
struct FinishOnDrop(Arc<Mutex<Option<Running>>>);

impl Drop for FinishOnDrop {
    fn drop(&mut self) {
        lock(&self.0).take();
    }
}

impl MapService {
    /// Opens (or creates) the map directory and starts the writer.
    pub fn open(dir: &Path, metrics: Arc<Metrics>) -> Result<Self, MapError> {
        let maps = Arc::new(Mutex::new(Maps::create_or_open(dir)?));
        let (sender, receiver) = mpsc::channel();
        let writer = {
            let maps = maps.clone();
            std::thread::Builder::new()
                .name("itdnet-map-writer".into())
                .spawn(move || run_writer(&maps, &receiver, &metrics))
                .map_err(IoError::at(dir))?
        };
        Ok(Self {
            dir: dir.to_owned(),
            maps,
            writer: Mutex::new(Some((sender, writer))),
            calibrating: Arc::default(),
        })
    }

    /// The map directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Runs `f` on the maps on a blocking thread (the lock may wait behind a commit).
    pub async fn with<R: Send + 'static>(
        &self,
        f: impl FnOnce(&mut Maps) -> R + Send + 'static,
    ) -> Result<R, ApiError> {
        let maps = self.maps.clone();
        tokio::task::spawn_blocking(move || f(&mut lock(&maps)))
            .await
            .map_err(ApiError::internal)
    }

    /// Adds scans to a map, durable when this returns; committed together with the
    /// uploads that wait beside it.
    pub async fn add(&self, map: &str, scans: Vec<Scan>) -> Result<AddReport, ApiError> {
        let (reply, answer) = oneshot::channel();
        let sender = lock(&self.writer)
            .as_ref()
            .map(|(sender, _)| sender.clone())
            .ok_or_else(|| ApiError::unavailable("the server is shutting down"))?;
        sender
            .send(Write {
                map: map.to_owned(),
                scans,
                reply,
            })
            .map_err(|_| ApiError::unavailable("the map writer has stopped"))?;
        match answer.await {
            Ok(result) => result.map_err(ApiError::from),
            Err(_) => Err(ApiError::internal("the map writer dropped an upload")),
        }
    }

    /// Calibrates map `name`'s match threshold on its revisits, ranked by `rank`, and
    /// records it ([`calibrate`]): on a blocking thread that locks the maps a page or a
    /// search at a time, so that uploads and queries go on meanwhile. One calibration
    /// runs at a time (409 while another does); a request dropped before the answer (its
    /// client gone) stops its calibration at the next search, recording nothing, and so
    /// does [`MapService::clear_calibration`] of its map.
    pub async fn calibrate(
        &self,
        name: &str,
        rank: Arc<dyn Rank + Send + Sync>,
        asked: Calibrating,
    ) -> Result<Calibration, ApiError> {
        let stop = Arc::new(AtomicBool::new(false));
        {
            let mut running = lock(&self.calibrating);
            if running.is_some() {
                return Err(ApiError::conflict(
                    "a calibration is running: try again when it has finished",
                ));
            }
            *running = Some(Running {
                map: name.to_owned(),
                stop: stop.clone(),
            });
        }
        let finished = FinishOnDrop(self.calibrating.clone());
        // A request that ends (answered, or dropped with its client gone) stops it.
        let _stop_with_the_request = SetOnDrop(stop.clone());
        let (maps, name) = (self.maps.clone(), name.to_owned());
        tokio::task::spawn_blocking(move || {
            let _finished = finished;
            let started = Instant::now();
            let calibration = calibrate(&maps, &name, rank.as_ref(), &asked, &|_| {}, &stop)
                .map_err(|e| match e {
                    PlaceError::Map(e) => ApiError::from(e),
                    // A valid ask the map cannot meet as it stands (too few revisits).
                    refused @ PlaceError::Calibration { .. } => {
                        ApiError::conflict(refused.to_string())
                    }
                    other => ApiError::internal(other),
                })?;
            tracing::info!(map = %name, threshold = calibration.threshold,
                revisits = calibration.revisits, seconds = started.elapsed().as_secs_f64(),
                "calibrated");
            Ok(calibration)
        })
        .await
        .map_err(ApiError::internal)?
    }

    /// Clears map `name`'s own calibration, so that its queries are decided by the
    /// descriptor's threshold again; a calibration of the map that runs meanwhile is
    /// stopped first, so that it records nothing after.
    pub async fn clear_calibration(&self, name: &str) -> Result<(), ApiError> {
        let (name, calibrating) = (name.to_owned(), self.calibrating.clone());
        self.with(move |maps| {
            maps.set_calibration(&name, None)?;
            // With the maps locked: a running calibration's record step checks it under
            // the same lock, so it either recorded before and was cleared, or records
            // nothing.
            if let Some(running) = lock(&calibrating).as_ref().filter(|r| r.map == name) {
                running.stop.store(true, Ordering::Release);
            }
            Ok::<_, MapError>(())
        })
        .await?
        .map_err(ApiError::from)
    }

    /// Every map's spec, by name.
    pub fn specs(&self) -> Vec<(String, MapSpec)> {
        let maps = lock(&self.maps);
        maps.names()
            .into_iter()
            .filter_map(|name| Some((name.to_owned(), maps.spec(name).ok()?.clone())))
            .collect()
    }

    /// Scans per map, for `/metrics` (a map whose index is unavailable counts 0).
    pub fn sizes(&self) -> Vec<(String, usize)> {
        let maps = lock(&self.maps);
        maps.names()
            .into_iter()
            .map(|name| (name.to_owned(), maps.len(name).unwrap_or(0)))
            .collect()
    }

    /// Stops the writer after the uploads it holds, and snapshots every changed map. A
    /// snapshot that cannot be written (a full disk) is logged, not an error: the store
    /// holds every scan, and the next start rebuilds the index from it.
    pub fn close(&self) {
        let writer = lock(&self.writer).take();
        if let Some((sender, handle)) = writer {
            drop(sender);
            if handle.join().is_err() {
                tracing::error!("the map writer panicked");
            }
        }
        snapshot_all(&mut lock(&self.maps));
    }
}

fn run_writer(maps: &Mutex<Maps>, receiver: &mpsc::Receiver<Write>, metrics: &Metrics) {
    let mut changed = false;
    loop {
        let first = match receiver.recv_timeout(SNAPSHOT_IDLE) {
            Ok(write) => write,
            Err(RecvTimeoutError::Timeout) => {
                if changed {
                    snapshot_all(&mut lock(maps));
                    changed = false;
                }
                continue;
            }
            Err(RecvTimeoutError::Disconnected) => return,
        };
        let mut writes = vec![first];
        while writes.len() < GROUP {
            match receiver.try_recv() {
                Ok(write) => writes.push(write),
                Err(_) => break,
            }
        }
        let mut by_map: BTreeMap<String, Vec<Write>> = BTreeMap::new();
        for write in writes {
            by_map.entry(write.map.clone()).or_default().push(write);
        }
        let mut maps = lock(maps);
        for (map, writes) in by_map {
            let started = Instant::now();
            let batches: Vec<&[Scan]> = writes.iter().map(|w| w.scans.as_slice()).collect();
            match maps.add_batches(&map, &batches) {
                Ok(reports) => {
                    for (write, report) in writes.into_iter().zip(reports) {
                        let _ = write.reply.send(report);
                    }
                }
                Err(e) if writes.len() == 1 => {
                    let _ = writes.into_iter().next().map(|w| w.reply.send(Err(e)));
                }
                Err(e) => {
                    // The whole transaction failed and changed nothing (an IVF index that
                    // cannot train, a store fault): each upload is tried alone, so that
                    // each gets its own answer.
                    tracing::warn!(map = %map, error = %e, "group commit failed; committing one by one");
                    for write in writes {
                        let result = maps
                            .add_batches(&map, &[write.scans.as_slice()])
                            .and_then(|mut r| r.pop().unwrap_or(Ok(AddReport::default())));
                        let _ = write.reply.send(result);
                    }
                }
            }
            metrics.stage(Stage::Store, started.elapsed().as_secs_f64());
            changed = true;
        }
    }
}

/// Snapshots every map; a failure is logged (a snapshot is a cache of the store).
fn snapshot_all(maps: &mut Maps) {
    let names: Vec<String> = maps.names().iter().map(|s| (*s).to_owned()).collect();
    for name in names {
        if let Err(e) = maps.snapshot(&name) {
            tracing::warn!(map = %name, error = %e, "snapshot failed");
        }
    }
}
