//! A fleet worker: takes camera assignments from the work queue and runs each camera under a
//! lease, so that exactly one worker runs a camera at a time.
//!
//! The rules:
//! - A camera's assignment is one message on the work queue. A worker that takes it creates
//!   the camera's lease (a key in a bucket whose entries expire after the lease time) and
//!   renews it, with the message's in-progress acknowledgement, every third of the lease.
//! - A worker that dies stops renewing: the lease expires and the message is delivered again
//!   (ack wait = the lease), to another worker, within about one lease time.
//! - A worker that cannot renew because someone else holds the lease stops the camera at
//!   once; one that cannot reach the server keeps running (nobody else can take it meanwhile)
//!   and takes the lease back when the server returns.
//! - A draining worker (Ctrl-C / SIGTERM) stops its cameras, finishes their outputs, gives the
//!   leases back and returns the messages, so other workers start them at once.
//! - A camera removed from the bucket is stopped and its message acknowledged; a changed
//!   specification restarts it; a camera whose video ended is done (its message acknowledged).

use super::camera::Lease;
use super::{
    CameraSpec, FLEET_STREAM, Fleet, FleetError, LastRun, RunEnd, WORKERS_CONSUMER, nats_error,
};
use async_nats::jetstream::{AckKind, Message};
use futures_util::StreamExt;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How a worker runs.
#[derive(Debug, Clone)]
#[non_exhaustive]
pub struct WorkerOptions {
    /// The server.
    pub url: String,
    /// The worker's name in the leases (`fleet list` shows it).
    pub worker_id: String,
    /// Cameras this worker runs at once.
    pub max_cameras: usize,
    /// How long a camera stays a dead worker's before another takes it.
    pub lease: Duration,
}

impl WorkerOptions {
    /// Defaults: 4 cameras, a 10 s lease.
    pub fn new(url: impl Into<String>, worker_id: impl Into<String>) -> Self {
        Self {
            url: url.into(),
            worker_id: worker_id.into(),
            max_cameras: 4,
            lease: Duration::from_secs(10),
        }
    }
}

/// A camera to start: its specification and its files, fetched into a folder of the
/// worker's. The camera runs until `stop` is raised or its video ends.
#[derive(Debug)]
#[non_exhaustive]
pub struct Assignment {
    /// The camera.
    pub spec: CameraSpec,
    /// `run` option name → the file on this machine.
    pub files: BTreeMap<String, PathBuf>,
    /// Raised when the camera must stop (removed, taken over, worker draining).
    pub stop: Arc<AtomicBool>,
}

/// How a camera's run ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CameraEnd {
    /// Its video ended, or it was stopped: its outputs are finished.
    Finished,
    /// It failed: tried again later, by any worker.
    Failed(String),
}

/// Starts a camera's run on a thread of its own.
pub type StartCamera =
    dyn Fn(Assignment) -> Result<std::thread::JoinHandle<CameraEnd>, FleetError> + Send + Sync;

/// What a worker did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
#[non_exhaustive]
pub struct WorkerReport {
    /// Camera runs started.
    pub started: u64,
    /// Runs whose video ended.
    pub finished: u64,
    /// Runs that failed.
    pub failed: u64,
    /// Runs stopped because the camera was removed, changed or taken over.
    pub stopped: u64,
    /// Cameras handed back on drain.
    pub handed_back: u64,
}

struct Running {
    message: Message,
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<CameraEnd>,
    lease_revision: u64,
    spec_revision: u64,
    assignment: u64,
    renewed: Instant,
    _dir: tempfile::TempDir,
}

/// Runs a worker until `stop` is raised: takes assignments, runs cameras with `start`,
/// keeps their leases, and hands them back when stopped.
pub fn run_worker(
    options: &WorkerOptions,
    start: &StartCamera,
    stop: &AtomicBool,
) -> Result<WorkerReport, FleetError> {
    super::check_url(&options.url)?;
    let rt = super::runtime()?;
    rt.block_on(worker_loop(options, start, stop))
}

async fn worker_loop(
    options: &WorkerOptions,
    start: &StartCamera,
    stop: &AtomicBool,
) -> Result<WorkerReport, FleetError> {
    let url = options.url.as_str();
    let fleet = Fleet::connect_async(url, Some(options.lease)).await?;
    let consumer: async_nats::jetstream::consumer::PullConsumer = fleet
        .js
        .get_stream(FLEET_STREAM)
        .await
        .map_err(|e| nats_error(url, "opening the work queue", e))?
        .get_consumer(WORKERS_CONSUMER)
        .await
        .map_err(|e| nats_error(url, "opening the workers' consumer", e))?;
    let mut running: BTreeMap<String, Running> = BTreeMap::new();
    let mut report = WorkerReport::default();
    let renew_every = options.lease / 3;
    while !stop.load(Ordering::SeqCst) {
        supervise(&fleet, options, &mut running, &mut report, renew_every).await;
        if running.len() >= options.max_cameras.max(1) {
            tokio::time::sleep(Duration::from_millis(200)).await;
            continue;
        }
        // Poll briefly, so renewals and the stop flag are looked at often.
        let batch = consumer
            .fetch()
            .max_messages(1)
            .expires(Duration::from_millis(500))
            .messages()
            .await;
        let Ok(mut batch) = batch else {
            tokio::time::sleep(Duration::from_millis(500)).await;
            continue;
        };
        while let Some(Ok(message)) = batch.next().await {
            take(&fleet, options, start, message, &mut running, &mut report).await;
        }
    }
    // Drain: stop every camera, let it finish its outputs, give the lease and the message
    // back at once.
    for r in running.values() {
        r.stop.store(true, Ordering::SeqCst);
    }
    for (camera, r) in std::mem::take(&mut running) {
        let thread = r.thread;
        let _ = tokio::task::spawn_blocking(move || thread.join()).await;
        let _ = fleet.leases.delete(&camera).await;
        let _ = r.message.ack_with(AckKind::Nak(None)).await;
        report.handed_back += 1;
        log::info!("camera {camera}: handed back");
    }
    // The acknowledgements are on their way only once flushed: leaving before would leave
    // the cameras to the ack wait instead of handing them over now.
    let _ = fleet.js.client().flush().await;
    Ok(report)
}

/// Takes one assignment: starts the camera if its lease is free.
async fn take(
    fleet: &Fleet,
    options: &WorkerOptions,
    start: &StartCamera,
    message: Message,
    running: &mut BTreeMap<String, Running>,
    report: &mut WorkerReport,
) {
    let camera = message
        .subject
        .as_str()
        .rsplit('.')
        .next()
        .unwrap_or_default()
        .to_string();
    let assignment = message.info().map(|i| i.stream_sequence).unwrap_or(0);
    let spec = match fleet.spec(&camera).await {
        Ok(Some(spec)) => spec,
        // Removed: the assignment is void.
        Ok(None) => {
            let _ = message.ack().await;
            return;
        }
        Err(_) => {
            let _ = message.ack_with(AckKind::Nak(Some(options.lease))).await;
            return;
        }
    };
    if running.contains_key(&camera) {
        // A second assignment of a camera this worker runs.
        let _ = message.ack().await;
        return;
    }
    let lease = Lease {
        worker: options.worker_id.clone(),
        assignment,
    };
    let Ok(value) = serde_json::to_vec(&lease) else {
        return;
    };
    let lease_revision = match fleet.leases.create(&camera, value.into()).await {
        Ok(rev) => rev,
        Err(_) => {
            let holder = fleet
                .leases
                .get(&camera)
                .await
                .ok()
                .flatten()
                .and_then(|v| serde_json::from_slice::<Lease>(&v).ok());
            match holder {
                // Another assignment message of a camera someone runs: a duplicate.
                Some(h) if h.assignment != assignment => {
                    let _ = message.ack().await;
                }
                // The holder's own message, delivered again: the holder is gone or late;
                // look again when its lease has run out.
                _ => {
                    let _ = message
                        .ack_with(AckKind::Nak(Some(options.lease / 2)))
                        .await;
                }
            }
            return;
        }
    };
    let (spec, spec_revision) = spec;
    let started = async {
        let dir = tempfile::Builder::new()
            .prefix(&format!("traffic-net-{camera}-"))
            .tempdir()
            .map_err(|e| FleetError::Camera {
                camera: camera.clone(),
                reason: format!("a folder for its files: {e}"),
            })?;
        let files = fleet.fetch_files(&spec, dir.path()).await?;
        let stop = Arc::new(AtomicBool::new(false));
        let thread = start(Assignment {
            spec: spec.clone(),
            files,
            stop: Arc::clone(&stop),
        })?;
        Ok::<_, FleetError>((dir, stop, thread))
    }
    .await;
    match started {
        Ok((dir, stop, thread)) => {
            let _ = message.ack_with(AckKind::Progress).await;
            log::info!("camera {camera}: started on {}", options.worker_id);
            report.started += 1;
            running.insert(
                camera,
                Running {
                    message,
                    stop,
                    thread,
                    lease_revision,
                    spec_revision,
                    assignment,
                    renewed: Instant::now(),
                    _dir: dir,
                },
            );
        }
        Err(e) => {
            log::warn!("camera {camera}: not started: {e}");
            eprintln!("traffic-net fleet worker: camera {camera}: not started: {e}");
            report.failed += 1;
            let _ = fleet.leases.delete(&camera).await;
            let _ = message.ack_with(AckKind::Nak(Some(options.lease))).await;
        }
    }
}

/// Ends the runs that ended, renews the leases that are due, stops the cameras removed,
/// changed or taken over.
async fn supervise(
    fleet: &Fleet,
    options: &WorkerOptions,
    running: &mut BTreeMap<String, Running>,
    report: &mut WorkerReport,
    renew_every: Duration,
) {
    let cameras: Vec<String> = running.keys().cloned().collect();
    for camera in cameras {
        let Some(r) = running.get_mut(&camera) else {
            continue;
        };
        if r.thread.is_finished() {
            let Some(r) = running.remove(&camera) else {
                continue;
            };
            let end = r
                .thread
                .join()
                .unwrap_or_else(|_| CameraEnd::Failed("the camera's thread panicked".into()));
            let _ = fleet.leases.delete(&camera).await;
            let record = |end, detail| LastRun {
                end,
                worker: options.worker_id.clone(),
                at: jiff::Timestamp::now().to_string(),
                detail,
                spec_revision: r.spec_revision,
            };
            match end {
                // Stopped from here: handled where the stop was raised.
                CameraEnd::Finished if r.stop.load(Ordering::SeqCst) => {}
                CameraEnd::Finished => {
                    log::info!("camera {camera}: its video ended");
                    report.finished += 1;
                    // Recorded before the acknowledgement: `fleet add` of a finished camera
                    // queues a new assignment only when it sees the record.
                    if let Err(e) = fleet
                        .record_run(&camera, &record(RunEnd::Finished, None))
                        .await
                    {
                        log::warn!("camera {camera}: {e}");
                    }
                    let _ = r.message.ack().await;
                }
                CameraEnd::Failed(why) => {
                    eprintln!("traffic-net fleet worker: camera {camera}: {why}");
                    report.failed += 1;
                    if let Err(e) = fleet
                        .record_run(&camera, &record(RunEnd::Failed, Some(why)))
                        .await
                    {
                        log::warn!("camera {camera}: {e}");
                    }
                    let _ = r.message.ack_with(AckKind::Nak(Some(options.lease))).await;
                }
            }
            continue;
        }
        if r.renewed.elapsed() < renew_every {
            continue;
        }
        match fleet.spec(&camera).await {
            Ok(Some((_, revision))) if revision == r.spec_revision => {}
            Ok(changed) => {
                // Removed (acknowledge the assignment) or changed (return it: the camera
                // starts again with its new specification).
                r.stop.store(true, Ordering::SeqCst);
                let Some(r) = running.remove(&camera) else {
                    continue;
                };
                let thread = r.thread;
                let _ = tokio::task::spawn_blocking(move || thread.join()).await;
                let _ = fleet.leases.delete(&camera).await;
                let ack = if changed.is_none() {
                    AckKind::Ack
                } else {
                    AckKind::Nak(None)
                };
                let _ = r.message.ack_with(ack).await;
                report.stopped += 1;
                log::info!("camera {camera}: stopped (removed or changed)");
                continue;
            }
            // The server is away: keep running, nobody can take the camera meanwhile.
            Err(_) => continue,
        }
        let lease = Lease {
            worker: options.worker_id.clone(),
            assignment: r.assignment,
        };
        let Ok(value) = serde_json::to_vec(&lease) else {
            continue;
        };
        let renewed = match fleet
            .leases
            .update(&camera, value.clone().into(), r.lease_revision)
            .await
        {
            Ok(rev) => Some(rev),
            // Expired while the server was away (or late): take it again if it is free.
            Err(_) => match fleet.leases.get(&camera).await {
                Ok(None) => fleet.leases.create(&camera, value.into()).await.ok(),
                Ok(Some(v))
                    if serde_json::from_slice::<Lease>(&v).ok().as_ref() == Some(&lease) =>
                {
                    fleet
                        .leases
                        .entry(&camera)
                        .await
                        .ok()
                        .flatten()
                        .map(|e| e.revision)
                }
                Ok(Some(_)) => None,
                Err(_) => continue,
            },
        };
        match renewed {
            Some(rev) => {
                r.lease_revision = rev;
                r.renewed = Instant::now();
                let _ = r.message.ack_with(AckKind::Progress).await;
            }
            None => {
                // Someone else holds it: stop at once, leave the message to the holder.
                log::warn!("camera {camera}: lease taken over; stopping");
                r.stop.store(true, Ordering::SeqCst);
                if let Some(r) = running.remove(&camera) {
                    let thread = r.thread;
                    let _ = tokio::task::spawn_blocking(move || thread.join()).await;
                    report.stopped += 1;
                }
            }
        }
    }
}
