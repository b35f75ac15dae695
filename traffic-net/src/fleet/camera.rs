//! The cameras of a fleet: their specifications in a key-value bucket, their files in an
//! object store, and one assignment message each in the work queue.

use super::{
    CAMERAS_BUCKET, FILES_BUCKET, FleetError, LEASES_BUCKET, RUNS_BUCKET, WORKERS_CONSUMER,
    assign_subject, check_camera_id, nats_error,
};
use async_nats::jetstream::{self, consumer, kv, object_store};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;
use tokio::io::AsyncReadExt;

/// The lease of a new fleet.
pub const DEFAULT_LEASE: Duration = Duration::from_secs(10);

/// What a worker needs to run a camera.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CameraSpec {
    /// The camera's id (subjects `traffic.<id>.…`).
    pub id: String,
    /// What `run --video` takes: a stream URL, a file the workers can read, or `sim:<scene>`
    /// for a simulated scene (tests, load tests).
    pub video: String,
    /// The camera's files: `run` option name (`calibration`, `satellite`, `zones`,
    /// `size-priors`, `road-mask`) → object name in the files bucket.
    #[serde(default)]
    pub files: BTreeMap<String, String>,
    /// Further `run` options, e.g. `["--interval", "1min", "--speed-limit-kmh", "50"]`.
    #[serde(default)]
    pub options: Vec<String>,
}

/// The `run` options whose value is a file the fleet stores for its workers.
pub const FILE_OPTIONS: [&str; 5] = [
    "calibration",
    "satellite",
    "zones",
    "size-priors",
    "road-mask",
];

/// A file given to `fleet add`.
#[derive(Debug, Clone)]
pub struct CameraFile {
    /// The `run` option it is for (one of [`FILE_OPTIONS`]).
    pub option: String,
    /// The file on this machine.
    pub path: PathBuf,
}

/// A camera as `fleet list` shows it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct CameraStatus {
    /// The specification (the video without credentials).
    pub spec: CameraSpec,
    /// The worker running it now, if any.
    pub worker: Option<String>,
    /// How its last run of this specification ended, if one did.
    pub last_run: Option<LastRun>,
}

/// How a camera's run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunEnd {
    /// Its video ended; the outputs are complete. The camera runs again only when it is added
    /// again.
    Finished,
    /// It failed; the assignment went back to the queue and a worker retries it.
    Failed,
}

/// How a camera's last run ended, as its worker recorded it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LastRun {
    /// Finished or failed.
    pub end: RunEnd,
    /// The worker that ran it.
    pub worker: String,
    /// When it ended, RFC 3339.
    pub at: String,
    /// Why it failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
    /// The revision of the specification it ran (a newer specification makes it stale).
    pub spec_revision: u64,
}
/// The lease of a camera: the worker that runs it and the assignment message it holds.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct Lease {
    pub worker: String,
    pub assignment: u64,
}

/// A connection to a fleet's server: the buckets and streams, created on first use.
pub struct Fleet {
    pub(crate) url: String,
    pub(crate) js: jetstream::Context,
    pub(crate) cameras: kv::Store,
    pub(crate) leases: kv::Store,
    pub(crate) runs: kv::Store,
    pub(crate) files: object_store::ObjectStore,
    rt: Option<tokio::runtime::Runtime>,
}

impl Fleet {
    /// Connects to the server at `url` (a blocking call; for async code see
    /// [`Fleet::connect_async`]). `lease`, when given, sets how long a camera stays a dead
    /// worker's, for the whole fleet (workers give theirs; the others leave it as it is, 10 s
    /// in a new fleet).
    pub fn connect(url: &str, lease: Option<Duration>) -> Result<Self, FleetError> {
        let rt = super::runtime()?;
        let mut fleet = rt.block_on(Self::connect_async(url, lease))?;
        fleet.rt = Some(rt);
        Ok(fleet)
    }

    /// [`Fleet::connect`] inside a runtime.
    pub async fn connect_async(url: &str, lease: Option<Duration>) -> Result<Self, FleetError> {
        let client = super::connect(url, "traffic-net fleet", true).await?;
        let js = jetstream::new(client);
        let fleet_stream = js
            .get_or_create_stream(super::fleet_stream_config())
            .await
            .map_err(|err| nats_error(url, "creating the work queue", err))?;
        let workers = consumer::pull::Config {
            durable_name: Some(WORKERS_CONSUMER.into()),
            ack_policy: consumer::AckPolicy::Explicit,
            ack_wait: lease.unwrap_or(DEFAULT_LEASE),
            max_deliver: -1,
            ..Default::default()
        };
        let consumer = fleet_stream
            .get_or_create_consumer(WORKERS_CONSUMER, workers.clone())
            .await
            .map_err(|err| nats_error(url, "creating the workers' consumer", err))?;
        if lease.is_some_and(|l| consumer.cached_info().config.ack_wait != l) {
            fleet_stream
                .create_consumer(workers)
                .await
                .map_err(|err| nats_error(url, "setting the lease time", err))?;
        }
        let cameras = super::kv_bucket(&js, CAMERAS_BUCKET, Duration::ZERO)
            .await
            .map_err(|err| nats_error(url, "opening the camera bucket", err))?;
        let leases = super::kv_bucket(&js, LEASES_BUCKET, lease.unwrap_or(DEFAULT_LEASE))
            .await
            .map_err(|err| nats_error(url, "opening the lease bucket", err))?;
        let runs = super::kv_bucket(&js, RUNS_BUCKET, Duration::ZERO)
            .await
            .map_err(|err| nats_error(url, "opening the run bucket", err))?;
        if let Some(lease) = lease {
            let name = format!("KV_{LEASES_BUCKET}");
            let mut config = js
                .get_stream(&name)
                .await
                .map_err(|err| nats_error(url, "opening the lease bucket", err))?
                .cached_info()
                .config
                .clone();
            if config.max_age != lease {
                config.max_age = lease;
                config.duplicate_window = lease.min(Duration::from_secs(120));
                js.update_stream(config)
                    .await
                    .map_err(|err| nats_error(url, "setting the lease time", err))?;
            }
        }
        // The store's stream is made here for the same reason as the buckets' (see
        // `kv_bucket`).
        js.get_or_create_stream(super::object_stream_config(FILES_BUCKET))
            .await
            .map_err(|err| nats_error(url, "opening the file store", err))?;
        let files = js
            .get_object_store(FILES_BUCKET)
            .await
            .map_err(|err| nats_error(url, "opening the file store", err))?;
        Ok(Self {
            url: url.into(),
            js,
            cameras,
            leases,
            runs,
            files,
            rt: None,
        })
    }

    fn block_on<F: std::future::Future>(&self, f: F) -> Result<F::Output, FleetError> {
        match &self.rt {
            Some(rt) => Ok(rt.block_on(f)),
            None => Err(FleetError::Runtime {
                what: "a blocking fleet call inside a runtime (use the async connection)",
                source: std::io::Error::other("no runtime of its own"),
            }),
        }
    }

    /// Adds `spec` (or replaces it: a running camera restarts with the new one), uploading
    /// `files` into the store; a new camera gets an assignment for the next free worker.
    /// Returns whether the camera is new.
    pub fn add(&self, mut spec: CameraSpec, files: &[CameraFile]) -> Result<bool, FleetError> {
        check_camera_id(&spec.id)?;
        let camera = spec.id.clone();
        let bad = |reason: String| FleetError::Camera {
            camera: camera.clone(),
            reason,
        };
        for f in files {
            if !FILE_OPTIONS.contains(&f.option.as_str()) {
                return Err(bad(format!(
                    "no file option `{}`; the options with files are {}",
                    f.option,
                    FILE_OPTIONS.join(", ")
                )));
            }
            let bytes = std::fs::read(&f.path)
                .map_err(|e| bad(format!("--{} {}: {e}", f.option, f.path.display())))?;
            // The extension tells `run` what kind of image or JSON the file is.
            let ext = f
                .path
                .extension()
                .map(|e| format!(".{}", e.to_string_lossy()))
                .unwrap_or_default();
            let name = format!("{}/{}{ext}", spec.id, f.option);
            self.block_on(async {
                let mut data: &[u8] = &bytes;
                self.files.put(name.as_str(), &mut data).await
            })?
            .map_err(|e| nats_error(&self.url, format!("storing {}", f.path.display()), e))?;
            spec.files.insert(f.option.clone(), name);
        }
        let value = serde_json::to_vec(&spec).map_err(|e| bad(e.to_string()))?;
        let existed = self
            .block_on(self.cameras.get(&spec.id))?
            .map_err(|e| nats_error(&self.url, "reading the camera bucket", e))?
            .is_some();
        // A camera whose video ended holds no assignment any more: adding it again queues one.
        let finished = existed
            && matches!(
                self.block_on(self.last_run(&spec.id))??,
                Some(LastRun {
                    end: RunEnd::Finished,
                    ..
                })
            );
        let revision = self
            .block_on(self.cameras.put(&spec.id, value.into()))?
            .map_err(|e| nats_error(&self.url, "writing the camera bucket", e))?;
        if !existed || finished {
            let publish = jetstream::message::PublishMessage::build()
                .payload(spec.id.clone().into_bytes().into())
                .message_id(format!("assign.{}.{revision}", spec.id));
            self.block_on(async {
                self.js
                    .send_publish(assign_subject(&spec.id), publish)
                    .await?
                    .await
            })?
            .map_err(|e| nats_error(&self.url, "queueing the camera's assignment", e))?;
        }
        Ok(!existed)
    }

    /// Removes a camera: its worker stops it within a lease period. Returns whether it was
    /// there.
    pub fn remove(&self, id: &str) -> Result<bool, FleetError> {
        check_camera_id(id)?;
        let spec = self
            .block_on(self.cameras.get(id))?
            .map_err(|e| nats_error(&self.url, "reading the camera bucket", e))?;
        let Some(spec) = spec else {
            return Ok(false);
        };
        if let Ok(spec) = serde_json::from_slice::<CameraSpec>(&spec) {
            for name in spec.files.values() {
                let _ = self.block_on(self.files.delete(name));
            }
        }
        self.block_on(self.cameras.delete(id))?
            .map_err(|e| nats_error(&self.url, "writing the camera bucket", e))?;
        let _ = self.block_on(self.runs.delete(id));
        Ok(true)
    }

    /// Every camera, with the worker that runs it.
    pub fn list(&self) -> Result<Vec<CameraStatus>, FleetError> {
        self.block_on(self.list_async())?
    }

    async fn list_async(&self) -> Result<Vec<CameraStatus>, FleetError> {
        use futures_util::StreamExt;
        let mut keys = self
            .cameras
            .keys()
            .await
            .map_err(|e| nats_error(&self.url, "listing the cameras", e))?;
        let mut out = Vec::new();
        while let Some(key) = keys.next().await {
            let Ok(key) = key else { continue };
            let Ok(Some(value)) = self.cameras.get(&key).await else {
                continue;
            };
            let Ok(mut spec) = serde_json::from_slice::<CameraSpec>(&value) else {
                continue;
            };
            spec.video = crate::video::redact_credentials(&spec.video);
            let worker = match self.leases.get(&key).await {
                Ok(Some(v)) => serde_json::from_slice::<Lease>(&v).ok().map(|l| l.worker),
                _ => None,
            };
            let revision = match self.cameras.entry(&key).await {
                Ok(Some(e)) => e.revision,
                _ => 0,
            };
            let last_run = self
                .last_run(&key)
                .await?
                .filter(|r| r.spec_revision == revision);
            out.push(CameraStatus {
                spec,
                worker,
                last_run,
            });
        }
        out.sort_by(|a, b| a.spec.id.cmp(&b.spec.id));
        Ok(out)
    }

    /// How the camera's last run ended, as recorded (of any specification revision).
    async fn last_run(&self, id: &str) -> Result<Option<LastRun>, FleetError> {
        let value = self
            .runs
            .get(id)
            .await
            .map_err(|e| nats_error(&self.url, "reading the run bucket", e))?;
        Ok(value.and_then(|v| serde_json::from_slice(&v).ok()))
    }

    /// Records how a run of the camera ended.
    pub(crate) async fn record_run(&self, id: &str, run: &LastRun) -> Result<(), FleetError> {
        let value = serde_json::to_vec(run).map_err(|e| FleetError::Camera {
            camera: id.into(),
            reason: e.to_string(),
        })?;
        self.runs
            .put(id, value.into())
            .await
            .map_err(|e| nats_error(&self.url, "writing the run bucket", e))?;
        Ok(())
    }

    /// The camera's specification and its revision, if it is there.
    pub(crate) async fn spec(&self, id: &str) -> Result<Option<(CameraSpec, u64)>, FleetError> {
        let entry = self
            .cameras
            .entry(id)
            .await
            .map_err(|e| nats_error(&self.url, "reading the camera bucket", e))?;
        Ok(match entry {
            Some(e) if e.operation == kv::Operation::Put => serde_json::from_slice(&e.value)
                .ok()
                .map(|spec| (spec, e.revision)),
            _ => None,
        })
    }

    /// Writes the camera's files into `dir`: option name → local path.
    pub(crate) async fn fetch_files(
        &self,
        spec: &CameraSpec,
        dir: &Path,
    ) -> Result<BTreeMap<String, PathBuf>, FleetError> {
        let mut out = BTreeMap::new();
        for (option, name) in &spec.files {
            let mut object = self.files.get(name).await.map_err(|e| FleetError::Camera {
                camera: spec.id.clone(),
                reason: format!("its --{option} file {name} is not in the store: {e}"),
            })?;
            let mut bytes = Vec::new();
            object
                .read_to_end(&mut bytes)
                .await
                .map_err(|e| FleetError::Camera {
                    camera: spec.id.clone(),
                    reason: format!("reading its --{option} file {name}: {e}"),
                })?;
            let file = name.rsplit('/').next().unwrap_or(option.as_str());
            let path = dir.join(file);
            std::fs::write(&path, &bytes).map_err(|e| FleetError::Camera {
                camera: spec.id.clone(),
                reason: format!("writing {}: {e}", path.display()),
            })?;
            out.insert(option.clone(), path);
        }
        Ok(out)
    }
}
