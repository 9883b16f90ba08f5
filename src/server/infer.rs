//! Inference off the async runtime: worker threads, each owning an engine (an ONNX Runtime
//! session runs mutably), take jobs from one bounded queue. Jobs waiting together run as
//! one batch per sensor (the LPR takes the rows' elevations of the scans' sensor); a full
//! queue is refused at once, so memory stays bounded and clients get a 503 to retry.
//!
//! Whether batching pays is measured, not assumed (BENCHMARKS.md, "A 10 ms answer"): the
//! LDR and the LPR run the waiting images as one batch (`--max-batch 1` turns that off).
//! How many workers, and how many threads each engine has, is a measured choice too
//! (`--inference-workers`, `--threads`).

use std::panic::AssertUnwindSafe;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use tokio::sync::{mpsc, oneshot};

use super::error::ApiError;
use super::metrics::{Metrics, Stage};
use crate::lidar::projection::{Projection, RangeImage};
use crate::lidar::source::ScanSource;
use crate::map::lock;
use crate::model::engine::{Engine, EngineError};
use crate::model::manifest::Manifest;

/// What to do with a job's images.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Work {
    /// Descriptors (LPR), after restoration (LDR) when `restore`.
    Describe {
        /// Run the LDR first.
        restore: bool,
    },
    /// Restored images only (for a Scan Context query with `restore=always`).
    Restore,
}

struct Job {
    images: Vec<RangeImage>,
    /// The scans' sensor: its field sets the rows' elevations the LPR is given.
    source: ScanSource,
    work: Work,
    reply: oneshot::Sender<Result<Output, String>>,
}

/// The engine's answer for one job.
#[derive(Clone, Debug, Default)]
pub struct Output {
    /// One L2-normalised descriptor per image ([`Work::Describe`]).
    pub descriptors: Vec<Vec<f32>>,
    /// One restored image per image ([`Work::Restore`]).
    pub restored: Vec<RangeImage>,
    /// LDR time of the batch the job ran in, milliseconds (0 without restoration).
    pub ldr_ms: f64,
    /// LPR time of that batch, milliseconds (0 without description).
    pub lpr_ms: f64,
    /// Images in that batch.
    pub batch: usize,
}

/// What the server needs of the graphs: what they were exported with, and a queue that
/// runs work on images. [`InferenceQueue`] is the real one; a router test may bring a fake.
pub trait Graphs: Send + Sync {
    /// The graphs' manifest.
    fn manifest(&self) -> &Manifest;

    /// The projection the graphs take their images from.
    fn projection(&self) -> &Projection;

    /// Queues `work` on `images`, projected from scans of `source`
    /// ([`ScanSource::projection`]): 503 at once when the queue is full.
    fn submit(
        &self,
        images: Vec<RangeImage>,
        source: ScanSource,
        work: Work,
    ) -> Result<Pending, ApiError>;

    /// Jobs waiting now.
    fn depth(&self) -> usize;
}

impl dyn Graphs {
    /// Runs `work` on `images` of scans of `source` and waits for the answer.
    pub async fn run(
        &self,
        images: Vec<RangeImage>,
        source: ScanSource,
        work: Work,
    ) -> Result<Output, ApiError> {
        self.submit(images, source, work)?.output().await
    }
}

/// A queued job's answer to come.
pub struct Pending(oneshot::Receiver<Result<Output, String>>);

impl Pending {
    /// An answer already known (a fake engine's).
    pub fn ready(result: Result<Output, String>) -> Self {
        let (reply, answer) = oneshot::channel();
        let _ = reply.send(result);
        Self(answer)
    }

    /// Waits for the answer: a failed job is a 500 with its message.
    pub async fn output(self) -> Result<Output, ApiError> {
        match self.0.await {
            Ok(Ok(output)) => Ok(output),
            Ok(Err(message)) => Err(ApiError::internal(message)),
            Err(_) => Err(ApiError::internal("the inference thread dropped a job")),
        }
    }
}

/// The sending side of the engine's queue, and what the engine was loaded with.
pub struct InferenceQueue {
    sender: mpsc::Sender<Job>,
    capacity: usize,
    manifest: Manifest,
    projection: Projection,
}

impl InferenceQueue {
    /// Starts one worker thread per engine (at least one: `engines` must not be empty, and
    /// all must be loaded from the same graphs); `capacity` jobs may wait, and jobs of up
    /// to `max_batch` images in all run together.
    pub fn start(
        engines: Vec<Engine>,
        capacity: usize,
        max_batch: usize,
        metrics: Arc<Metrics>,
    ) -> std::io::Result<Self> {
        let first = engines.first().ok_or_else(|| {
            std::io::Error::new(std::io::ErrorKind::InvalidInput, "no inference engine")
        })?;
        let (manifest, projection) = (first.manifest().clone(), first.manifest().projection());
        let (sender, receiver) = mpsc::channel(capacity.max(1));
        let receiver = Arc::new(Mutex::new(receiver));
        for (i, engine) in engines.into_iter().enumerate() {
            let (receiver, metrics) = (receiver.clone(), metrics.clone());
            std::thread::Builder::new()
                .name(format!("itdnet-inference-{i}"))
                .spawn(move || run_worker(engine, &receiver, max_batch.max(1), &metrics))?;
        }
        Ok(Self {
            sender,
            capacity: capacity.max(1),
            manifest,
            projection,
        })
    }
}

impl Graphs for InferenceQueue {
    fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    fn projection(&self) -> &Projection {
        &self.projection
    }

    fn submit(
        &self,
        images: Vec<RangeImage>,
        source: ScanSource,
        work: Work,
    ) -> Result<Pending, ApiError> {
        let (reply, answer) = oneshot::channel();
        self.sender
            .try_send(Job {
                images,
                source,
                work,
                reply,
            })
            .map_err(|e| match e {
                mpsc::error::TrySendError::Full(_) => ApiError::overloaded(1),
                mpsc::error::TrySendError::Closed(_) => {
                    ApiError::unavailable("the inference thread has stopped")
                }
            })?;
        Ok(Pending(answer))
    }

    fn depth(&self) -> usize {
        self.capacity - self.sender.capacity()
    }
}

fn run_worker(
    mut engine: Engine,
    receiver: &Mutex<mpsc::Receiver<Job>>,
    max_batch: usize,
    metrics: &Metrics,
) {
    while let Some(jobs) = next_batch(receiver, max_batch) {
        let results = by_sensor(&jobs, |source, group| {
            metrics.batch(group.iter().map(|j| j.images.len()).sum());
            // A panic inside ONNX Runtime's bindings must not take the thread down with it:
            // the jobs of that group fail, the others run.
            let result = std::panic::catch_unwind(AssertUnwindSafe(|| {
                engine.set_source(source).map_err(|e| e.to_string())?;
                run_group(&mut engine, group)
            }))
            .unwrap_or_else(|_| Err("the inference engine panicked".to_owned()));
            if let Err(message) = &result {
                tracing::error!(error = %message, "inference failed");
            }
            result
        });
        for (job, result) in jobs.into_iter().zip(results) {
            if let Ok(output) = &result {
                if output.ldr_ms > 0.0 {
                    metrics.stage(Stage::Ldr, output.ldr_ms / 1e3);
                }
                if output.lpr_ms > 0.0 {
                    metrics.stage(Stage::Lpr, output.lpr_ms / 1e3);
                }
            }
            // The client may have gone (timeout, disconnect): nothing to do then.
            let _ = job.reply.send(result);
        }
    }
}

/// The next job and those waiting behind it, up to `max_batch` images; `None` once the
/// queue has closed. One worker takes a batch at a time; the others wait for the next.
fn next_batch(receiver: &Mutex<mpsc::Receiver<Job>>, max_batch: usize) -> Option<Vec<Job>> {
    // A worker that panicked while holding the lock held no job half-taken: go on.
    let mut receiver = lock(receiver);
    let first = receiver.blocking_recv()?;
    let mut images = first.images.len();
    let mut jobs = vec![first];
    while images < max_batch {
        match receiver.try_recv() {
            Ok(job) => {
                images += job.images.len();
                jobs.push(job);
            }
            Err(_) => break,
        }
    }
    Some(jobs)
}

/// Runs `run` once on the jobs of each sensor in the batch (another sensor's rows point
/// elsewhere, so it takes a graph batch of its own), with the first of them's source, and
/// gives every job its group's answer, in the jobs' order.
fn by_sensor(
    jobs: &[Job],
    mut run: impl FnMut(&ScanSource, &[&Job]) -> Result<Vec<Output>, String>,
) -> Vec<Result<Output, String>> {
    let mut sensors = Vec::new();
    for job in jobs {
        if !sensors.contains(&job.source.sensor) {
            sensors.push(job.source.sensor);
        }
    }
    let mut results: Vec<Option<Result<Output, String>>> = jobs.iter().map(|_| None).collect();
    for sensor in sensors {
        let (indices, group): (Vec<usize>, Vec<&Job>) = (jobs.iter().enumerate())
            .filter(|(_, job)| job.source.sensor == sensor)
            .unzip();
        let answers: Vec<Result<Output, String>> = match run(&group[0].source, &group) {
            Ok(outputs) => outputs.into_iter().map(Ok).collect(),
            Err(message) => vec![Err(message); indices.len()],
        };
        for (i, answer) in indices.into_iter().zip(answers) {
            results[i] = Some(answer);
        }
    }
    let missing = || Err("the inference engine gave no answer for this job".to_owned());
    (results.into_iter())
        .map(|result| result.unwrap_or_else(missing))
        .collect()
}

/// Runs jobs of one sensor as one batch.
fn run_group(engine: &mut Engine, jobs: &[&Job]) -> Result<Vec<Output>, String> {
    let fail = |e: EngineError| e.to_string();
    let restores = |j: &&Job| matches!(j.work, Work::Restore | Work::Describe { restore: true });
    let started = Instant::now();
    let to_restore: Vec<RangeImage> = jobs
        .iter()
        .filter(|j| restores(j))
        .flat_map(|j| j.images.iter().cloned())
        .collect();
    let ran_ldr = !to_restore.is_empty();
    // The LDR runs on the whole batch, as the LPR does: with the shipped 64 x 256 graphs and
    // OpenVINO, 3.98 ms an image alone, 3.34 in a batch of 4 and 3.21 in one of 8
    // (`cargo bench --bench engine -- batch`, BENCHMARKS.md, "A 10 ms answer"). (The
    // 64 x 1024 graphs before them on the CPU provider were slower per image batched.)
    let restored_images = if ran_ldr {
        engine.restore(&to_restore).map_err(fail)?
    } else {
        Vec::new()
    };
    let mut restored = restored_images.into_iter();
    let ldr_ms = ms_since(started);

    // Each job's images as the LPR (or the client) takes them: restored or as sent.
    let mut per_job: Vec<Vec<RangeImage>> = Vec::with_capacity(jobs.len());
    for job in jobs {
        per_job.push(match restores(job) {
            true => restored.by_ref().take(job.images.len()).collect(),
            false => job.images.clone(),
        });
    }
    let to_describe: Vec<RangeImage> = jobs
        .iter()
        .zip(&per_job)
        .filter(|(j, _)| matches!(j.work, Work::Describe { .. }))
        .flat_map(|(_, images)| images.iter().cloned())
        .collect();
    let started = Instant::now();
    let ran_lpr = !to_describe.is_empty();
    let mut descriptors = engine.describe(&to_describe).map_err(fail)?.into_iter();
    let lpr_ms = ms_since(started);
    let batch = to_restore.len().max(to_describe.len());

    Ok(jobs
        .iter()
        .zip(per_job)
        .map(|(job, images)| {
            let mut output = Output {
                ldr_ms: if restores(job) && ran_ldr {
                    ldr_ms
                } else {
                    0.0
                },
                lpr_ms: 0.0,
                batch,
                ..Output::default()
            };
            match job.work {
                Work::Restore => output.restored = images,
                Work::Describe { .. } => {
                    output.descriptors = descriptors.by_ref().take(images.len()).collect();
                    output.lpr_ms = if ran_lpr { lpr_ms } else { 0.0 };
                }
            }
            output
        })
        .collect())
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lidar::sensor::Sensor;

    #[test]
    fn each_sensors_jobs_run_together_and_every_job_gets_its_own_groups_answer() {
        let job = |sensor| Job {
            images: Vec::new(),
            source: ScanSource::of(sensor),
            work: Work::Restore,
            reply: oneshot::channel().0,
        };
        let jobs = [Sensor::Hdl64, Sensor::Vlp16, Sensor::Hdl64, Sensor::Hdl32].map(job);
        let mut groups = Vec::new();
        let results = by_sensor(&jobs, |source, group| {
            groups.push((source.sensor, group.len()));
            if source.sensor == Sensor::Hdl32 {
                return Err("the hdl32 group failed".to_owned());
            }
            // Each output says which group and which place in it it came from.
            let outputs = (0..group.len()).map(|k| Output {
                batch: 10 * groups.len() + k,
                ..Output::default()
            });
            Ok(outputs.collect())
        });
        let expected = [(Sensor::Hdl64, 2), (Sensor::Vlp16, 1), (Sensor::Hdl32, 1)];
        assert_eq!(groups, expected);
        let batches: Vec<Result<usize, &str>> = (results.iter())
            .map(|r| r.as_ref().map(|o| o.batch).map_err(String::as_str))
            .collect();
        assert_eq!(
            batches,
            [Ok(10), Ok(20), Ok(11), Err("the hdl32 group failed")]
        );
    }
}
