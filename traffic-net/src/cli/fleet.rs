//! `--publish` of `run` / `serve`, and `traffic-net fleet`: cameras on NATS JetStream.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use traffic_net::fleet::aggregate::{AggregateOptions, run_aggregate};
use traffic_net::fleet::worker::{Assignment, CameraEnd, WorkerOptions, run_worker};
use traffic_net::fleet::{
    CameraFile, CameraSpec, Fleet, FleetError, PublishOptions, PublishReport, PublishStats,
    Publisher,
};
use traffic_net::pipeline::{FrameDetector, Pipeline, PipelineBuilder, Progress, SharedDetector};

use super::run::{AnalysisArgs, Counting, Inputs};

/// Publishing a run's facts to NATS JetStream.
#[derive(Debug, Args)]
pub struct PublishArgs {
    /// Publish every frame's road users, the traffic events, the line crossings and the
    /// interval counts to NATS JetStream at this server (`nats://HOST:PORT`; subjects
    /// `traffic.<camera-id>.tracks|events|counts`). The run never waits for the server.
    #[arg(long, value_name = "NATS_URL", requires = "camera_id")]
    pub publish: Option<String>,
    /// The camera's id on the bus: letters, digits, `-`, `_`.
    #[arg(long, value_name = "ID", requires = "publish")]
    pub camera_id: Option<String>,
    /// Messages held while the server is away or slow; newer ones are dropped beyond it
    /// (and counted in the summary).
    #[arg(long, default_value_t = 10_000, value_name = "N",
          value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
    pub publish_buffer: u64,
}

impl PublishArgs {
    /// Adds the publisher sink to `builder` when `--publish` is given (checked before anything
    /// runs); the handle on its figures.
    pub fn add_to(
        &self,
        builder: PipelineBuilder,
        counting: Option<&Counting>,
    ) -> Result<(PipelineBuilder, Option<PublishStats>)> {
        Ok(match self.publisher(counting)? {
            Some(publisher) => {
                let stats = publisher.stats();
                (builder.sink(Box::new(publisher)), Some(stats))
            }
            None => (builder, None),
        })
    }

    /// Says what the publisher did (after the run), and warns when messages were lost.
    pub fn report(&self, stats: Option<PublishStats>) {
        if let (Some(stats), Some(url)) = (stats, &self.publish) {
            print_publish_report(url, &stats.report());
        }
    }

    fn publisher(&self, counting: Option<&Counting>) -> Result<Option<Publisher>> {
        let (Some(url), Some(camera)) = (&self.publish, &self.camera_id) else {
            return Ok(None);
        };
        let mut options = PublishOptions::new(url.as_str(), camera.as_str());
        options.buffer = self.publish_buffer as usize;
        Ok(Some(Publisher::start(
            options,
            counting.map(|(p, c, k)| (p.clone(), c.clone(), *k)),
        )?))
    }
}

fn print_publish_report(url: &str, report: &PublishReport) {
    eprintln!(
        "traffic-net: published {} messages to {url} ({} retried)",
        report.published, report.retries
    );
    if report.dropped + report.unsent > 0 {
        eprintln!(
            "traffic-net: warning: {} messages dropped while the server was away (buffer full, --publish-buffer), {} not sent by the end",
            report.dropped, report.unsent
        );
    }
}

/// Cameras on NATS JetStream: workers that run them, their specifications, an aggregator.
#[derive(Debug, Args)]
#[command(
    after_help = "Examples:\n  traffic-net fleet add --nats nats://10.0.0.2:4222 --camera-id north-gate --video rtsp://10.0.0.5/stream --calibration calib.json --satellite sat.png --zones zones.geojson -- --interval 15min\n  traffic-net fleet worker --nats nats://10.0.0.2:4222 --model yolox_nano.onnx --max-cameras 4\n  traffic-net fleet list --nats nats://10.0.0.2:4222\n  traffic-net fleet aggregate --nats nats://10.0.0.2:4222 --out city/"
)]
pub struct FleetArgs {
    /// The NATS server (JetStream enabled), `nats://HOST:PORT`.
    #[arg(
        long,
        global = true,
        default_value = "nats://127.0.0.1:4222",
        value_name = "NATS_URL"
    )]
    nats: String,
    #[command(subcommand)]
    command: FleetCommand,
}

#[derive(Debug, Subcommand)]
enum FleetCommand {
    /// Create the fleet's streams and buckets with this many copies each (a JetStream
    /// cluster), or set the copies of those there; otherwise the first user creates them with one.
    Init {
        /// Copies of each stream (1 to 5; at most the cluster's servers).
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=5))]
        replicas: u32,
    },
    /// Add a camera (or replace its specification: its worker restarts it).
    Add(AddArgs),
    /// Remove a camera: its worker stops it.
    Remove {
        /// The camera's id.
        camera_id: String,
    },
    /// The cameras and the workers running them.
    List {
        /// As JSON.
        #[arg(long)]
        json: bool,
    },
    /// Run cameras taken from the work queue until Ctrl-C / SIGTERM (then hand them back).
    Worker(WorkerArgs),
    /// Keep every camera's interval counts in the totals bucket; write the tables on stop.
    Aggregate(AggregateArgs),
}

#[derive(Debug, Args)]
struct AddArgs {
    /// The camera's id: letters, digits, `-`, `_`.
    #[arg(long, value_name = "ID")]
    camera_id: String,
    /// What the worker opens: a stream URL, a file path on the workers, or `sim:<scene>`
    /// (urban-straight, intersection, curved, motorway) for a simulated camera.
    #[arg(long, value_name = "VIDEO")]
    video: String,
    /// Camera calibration (stored in the fleet's object store).
    #[arg(long, value_name = "CALIB_JSON")]
    calibration: Option<PathBuf>,
    /// The satellite image of the calibration.
    #[arg(long, value_name = "IMAGE")]
    satellite: Option<PathBuf>,
    /// Counting lines and zones.
    #[arg(long, value_name = "GEOJSON")]
    zones: Option<PathBuf>,
    /// Class sizes for the 3D boxes.
    #[arg(long, value_name = "JSON")]
    size_priors: Option<PathBuf>,
    /// A known road mask.
    #[arg(long, value_name = "PNG")]
    road_mask: Option<PathBuf>,
    /// Further `run` options after `--`, e.g. `-- --interval 5min --speed-limit-kmh 50`.
    #[arg(last = true, value_name = "RUN_OPTIONS")]
    options: Vec<String>,
}

#[derive(Debug, Args)]
struct WorkerArgs {
    /// This worker's name (default: host name and process id).
    #[arg(long, value_name = "NAME")]
    worker_id: Option<String>,
    /// Cameras run at once.
    #[arg(long, default_value_t = 4, value_name = "N",
          value_parser = clap::value_parser!(u32).range(1..=1000))]
    max_cameras: u32,
    /// Seconds a dead worker's cameras wait before another worker takes them.
    #[arg(long, default_value_t = 10.0, value_name = "SECONDS")]
    lease_s: f64,
    /// ONNX detector model for the cameras (default: $TRAFFIC_NET_MODEL); simulated cameras
    /// need none.
    #[arg(long, value_name = "MODEL")]
    model: Option<PathBuf>,
    /// Also write each camera's `run` files into DIR/<camera-id>/.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Messages each camera holds while the server is away.
    #[arg(long, default_value_t = 10_000, value_name = "N")]
    publish_buffer: usize,
    /// Run the detector on every n-th frame of the cameras whose options do not say (the
    /// tracker predicts between): more cameras per node, at the cost measured in README
    /// ("Cameras per node").
    #[arg(long, default_value_t = 1, value_name = "N",
          value_parser = clap::value_parser!(u64).range(1..=30))]
    detect_every: u64,
    /// Choose each such camera's detection stride as it runs, from 1 up to MAX frames, so the
    /// node keeps its cameras in real time (the cameras share the detector: when it is behind,
    /// each camera's frames come late and its stride goes up). Instead of --detect-every.
    #[arg(long, value_name = "MAX", conflicts_with = "detect_every",
          value_parser = clap::value_parser!(u64).range(2..=30))]
    auto_stride: Option<u64>,
    /// Frames of different cameras in one inference call at most (the cameras share one
    /// detector session).
    #[arg(long, default_value_t = 4, value_name = "N",
          value_parser = clap::value_parser!(u32).range(1..=64))]
    camera_batch: u32,
}

#[derive(Debug, Args)]
struct AggregateArgs {
    /// Where counts.csv (every camera), city_counts.csv (per bin and class), od.csv and
    /// zones.csv (every camera's turning movements and zones), report.html and the heat maps
    /// (each camera's, and the city-wide one of the cameras with a georeferenced zones file:
    /// heatmap_city_<layer>.png with its .pgw world file) go on stop.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// City-wide bins (`15min`, `1h`, seconds).
    #[arg(long, default_value = "15min", value_name = "DURATION")]
    bin: String,
    /// Stop after this many seconds without a counts message.
    #[arg(long, value_name = "SECONDS")]
    idle_exit_s: Option<f64>,
    /// Cells of the city-wide heat map, metres (default: the coarsest camera's cells).
    #[arg(long, value_name = "METRES")]
    city_cell_m: Option<f64>,
}

/// A camera's `run` options, parsed as `run` parses them.
#[derive(Debug, Parser)]
#[command(name = "camera", no_binary_name = true)]
struct CameraRun {
    #[command(flatten)]
    analysis: AnalysisArgs,
}

pub fn run(args: FleetArgs) -> Result<()> {
    let url = args.nats.as_str();
    traffic_net::fleet::check_url(url)?;
    match args.command {
        FleetCommand::Init { replicas } => {
            for name in traffic_net::fleet::init(url, replicas as usize)? {
                println!("{name}: {replicas} replica(s)");
            }
            Ok(())
        }
        FleetCommand::Add(a) => add(url, a),
        FleetCommand::Remove { camera_id } => {
            let fleet = Fleet::connect(url, None)?;
            if fleet.remove(&camera_id)? {
                println!("removed camera {camera_id}");
                Ok(())
            } else {
                bail!("no camera {camera_id} in the fleet at {url} (see `traffic-net fleet list`)")
            }
        }
        FleetCommand::List { json } => {
            let fleet = Fleet::connect(url, None)?;
            let cameras = fleet.list()?;
            if json {
                println!("{}", serde_json::to_string_pretty(&cameras)?);
            } else if cameras.is_empty() {
                println!("no cameras (add one with `traffic-net fleet add`)");
            } else {
                for c in cameras {
                    println!("{}\t{}\t{}", c.spec.id, camera_state(&c), c.spec.video);
                }
            }
            Ok(())
        }
        FleetCommand::Worker(w) => worker(url, w),
        FleetCommand::Aggregate(a) => aggregate(url, a),
    }
}

/// A camera's state for `fleet list`: running, finished, failed (and retried) or waiting.
fn camera_state(c: &traffic_net::fleet::CameraStatus) -> String {
    use traffic_net::fleet::RunEnd;
    match (&c.worker, &c.last_run) {
        (Some(worker), _) => format!("running on {worker}"),
        (None, Some(r)) if r.end == RunEnd::Finished => {
            format!("finished {} on {} (add it again to rerun)", r.at, r.worker)
        }
        (None, Some(r)) => format!(
            "failed {} on {}: {} (waiting for a worker to retry)",
            r.at,
            r.worker,
            r.detail.as_deref().unwrap_or("no reason recorded")
        ),
        (None, None) => "waiting for a worker".into(),
    }
}

fn add(url: &str, a: AddArgs) -> Result<()> {
    traffic_net::fleet::check_camera_id(&a.camera_id)?;
    let files: Vec<CameraFile> = [
        ("calibration", &a.calibration),
        ("satellite", &a.satellite),
        ("zones", &a.zones),
        ("size-priors", &a.size_priors),
        ("road-mask", &a.road_mask),
    ]
    .into_iter()
    .filter_map(|(option, path)| {
        path.as_ref().map(|p| CameraFile {
            option: option.into(),
            path: p.clone(),
        })
    })
    .collect();
    // The camera is checked as a worker will run it, before anything is stored.
    let mut check = files
        .iter()
        .flat_map(|f| [format!("--{}", f.option), f.path.display().to_string()])
        .collect::<Vec<_>>();
    check.extend(a.options.iter().cloned());
    let parsed = CameraRun::try_parse_from(&check)
        .map_err(|e| anyhow::anyhow!("camera {}: its run options: {e}", a.camera_id))?;
    if let Some(scene) = a.video.strip_prefix("sim:") {
        scene_arg(scene)?;
    } else {
        parsed
            .analysis
            .load()
            .with_context(|| format!("camera {}", a.camera_id))?;
    }
    let spec = CameraSpec {
        id: a.camera_id.clone(),
        video: a.video,
        files: Default::default(),
        options: a.options,
    };
    let fleet = Fleet::connect(url, None)?;
    if fleet.add(spec, &files)? {
        println!("added camera {}; a worker will start it", a.camera_id);
    } else {
        println!("replaced camera {}; its worker restarts it", a.camera_id);
    }
    Ok(())
}

#[cfg(feature = "demo")]
fn scene_arg(scene: &str) -> Result<super::demo::SceneArg> {
    use clap::ValueEnum;
    super::demo::SceneArg::from_str(scene, true).map_err(|_| {
        anyhow::anyhow!(
            "sim:{scene}: no such scene; give sim:urban-straight, sim:intersection, sim:curved or sim:motorway"
        )
    })
}

#[cfg(not(feature = "demo"))]
fn scene_arg(scene: &str) -> Result<()> {
    bail!("sim:{scene}: this build has no simulated scenes (built without the `demo` feature)")
}

fn worker(url: &str, w: WorkerArgs) -> Result<()> {
    if !(w.lease_s.is_finite() && (1.0..=3600.0).contains(&w.lease_s)) {
        bail!("--lease-s {}: give 1 to 3600 seconds", w.lease_s);
    }
    let worker_id = match w.worker_id {
        Some(id) => id,
        None => format!(
            "{}-{}",
            std::fs::read_to_string("/etc/hostname")
                .map(|h| h.trim().to_string())
                .unwrap_or_else(|_| "worker".into()),
            std::process::id()
        ),
    };
    let mut options = WorkerOptions::new(url, worker_id.as_str());
    options.max_cameras = w.max_cameras as usize;
    options.lease = Duration::from_secs_f64(w.lease_s);
    // The first signal drains (the worker hands its cameras back); a second leaves at once.
    let stop = super::run::stop_on_ctrl_c(None);
    let settings = CameraSettings {
        url: url.to_string(),
        model: w.model.clone(),
        out: w.out.clone(),
        buffer: w.publish_buffer,
        detect_every: w.detect_every,
        auto_stride: w.auto_stride,
        camera_batch: w.camera_batch as usize,
        shared: std::sync::Mutex::new(None),
    };
    let start = move |a: Assignment| -> Result<std::thread::JoinHandle<CameraEnd>, FleetError> {
        let camera = a.spec.id.clone();
        let bad = |e: anyhow::Error| FleetError::Camera {
            camera: camera.clone(),
            reason: format!("{e:#}"),
        };
        let pipeline = camera_pipeline(&a, &settings).map_err(bad)?;
        std::thread::Builder::new()
            .name(format!("camera {camera}"))
            .spawn(move || match pipeline.run() {
                Ok(_) => CameraEnd::Finished,
                Err(e) => CameraEnd::Failed(e.to_string()),
            })
            .map_err(|source| FleetError::Runtime {
                what: "a camera thread",
                source,
            })
    };
    eprintln!("traffic-net fleet worker {worker_id}: taking cameras from {url}");
    let report = run_worker(&options, &start, &stop)?;
    eprintln!(
        "traffic-net fleet worker {worker_id}: {} runs started, {} ended, {} failed, {} stopped, {} handed back",
        report.started, report.finished, report.failed, report.stopped, report.handed_back
    );
    Ok(())
}

/// What a worker gives every camera it runs.
struct CameraSettings {
    url: String,
    model: Option<PathBuf>,
    out: Option<PathBuf>,
    buffer: usize,
    detect_every: u64,
    auto_stride: Option<u64>,
    camera_batch: usize,
    /// The one detector session of the worker's cameras, loaded with the first camera that
    /// needs the model.
    shared: std::sync::Mutex<Option<SharedDetector>>,
}

impl CameraSettings {
    /// A handle on the worker's detector session (loaded now if it is the first).
    fn detector(&self, a: &AnalysisArgs) -> Result<(Box<dyn FrameDetector>, String)> {
        let mut shared = self
            .shared
            .lock()
            .map_err(|_| anyhow::anyhow!("the shared detector's lock was poisoned"))?;
        if shared.is_none() {
            let (detector, _) =
                super::run::model_detector_on_device(a.model.clone(), a.score_threshold, 1)?;
            *shared = Some(SharedDetector::new(detector, self.camera_batch)?);
        }
        let handle = shared
            .as_ref()
            .map(SharedDetector::handle)
            .ok_or_else(|| anyhow::anyhow!("no shared detector"))?;
        Ok((Box::new(handle), "shared".into()))
    }
}

/// The pipeline of an assigned camera: its files and options parsed as `run` parses them,
/// publishing as the camera; a camera with a model uses the worker's shared session.
fn camera_pipeline(a: &Assignment, settings: &CameraSettings) -> Result<Pipeline> {
    let (url, out, buffer) = (
        settings.url.as_str(),
        settings.out.as_ref(),
        settings.buffer,
    );
    let mut argv: Vec<String> = a
        .files
        .iter()
        .flat_map(|(option, path)| [format!("--{option}"), path.display().to_string()])
        .collect();
    argv.extend(a.spec.options.iter().cloned());
    let mut parsed =
        CameraRun::try_parse_from(&argv).map_err(|e| anyhow::anyhow!("its run options: {e}"))?;
    if parsed.analysis.model.is_none() && parsed.analysis.detections.is_none() {
        parsed.analysis.model.clone_from(&settings.model);
    }
    if parsed.analysis.detect_every == 1 && parsed.analysis.auto_stride.is_none() {
        parsed.analysis.detect_every = settings.detect_every;
        parsed.analysis.auto_stride = settings.auto_stride;
    }
    let inputs: Inputs = match a.spec.video.strip_prefix("sim:") {
        #[cfg(feature = "demo")]
        Some(scene) => super::run::scene_inputs(
            scene_arg(scene)?,
            None,
            // Nobody sees the frames unless the worker writes the videos.
            out.is_some() && !parsed.analysis.no_video,
            &parsed.analysis,
        )?,
        #[cfg(not(feature = "demo"))]
        Some(scene) => {
            scene_arg(scene)?;
            unreachable!()
        }
        None => {
            let detector = match parsed.analysis.detections {
                Some(_) => None,
                None => Some(settings.detector(&parsed.analysis)?),
            };
            super::run::camera_inputs(&a.spec.video, &parsed.analysis, detector)?
        }
    };
    let mut publish = PublishOptions::new(url, a.spec.id.as_str());
    publish.buffer = buffer;
    let publisher = Publisher::start(
        publish,
        inputs
            .analysis
            .counting
            .as_ref()
            .map(|(p, c, k)| (p.clone(), c.clone(), *k)),
    )?;
    let source = if inputs.pace {
        traffic_net::video::paced(inputs.source)
    } else {
        inputs.source
    };
    let builder = Pipeline::builder(source, inputs.detector)
        .progress(Progress::Quiet)
        .frame_step(parsed.analysis.step)
        .detect_every(parsed.analysis.detect_every)
        .auto_stride(parsed.analysis.auto_stride)
        .stop_flag(Arc::clone(&a.stop))
        .sink(Box::new(publisher));
    let (mut builder, counting) = inputs.analysis.configure(builder);
    if let Some(dir) = out {
        builder = builder
            .output_dir(dir.join(&a.spec.id))
            .videos(!parsed.analysis.no_video)
            .title(&format!("Traffic-Net report: camera {}", a.spec.id))
            .report_line("video", &inputs.video_name);
        if let Some((plan, config, clock)) = counting {
            builder = builder.counting(plan, config, clock);
        }
    }
    Ok(builder.build()?)
}

fn aggregate(url: &str, a: AggregateArgs) -> Result<()> {
    let mut options = AggregateOptions::new(url);
    options.out = a.out;
    options.bin_s = super::run::parse_interval(&a.bin)?;
    if let Some(s) = a.idle_exit_s {
        if !(s.is_finite() && s > 0.0) {
            bail!("--idle-exit-s {s}: give seconds > 0");
        }
        options.idle_exit = Some(Duration::from_secs_f64(s));
    }
    if let Some(m) = a.city_cell_m {
        if !(m.is_finite() && m >= 0.05) {
            bail!("--city-cell-m {m}: give metres ≥ 0.05");
        }
        options.city_cell_m = Some(m);
    }
    let stop = super::run::stop_on_ctrl_c(None);
    let report = run_aggregate(&options, &stop)?;
    println!(
        "aggregate: {} counts messages, {} intervals written, {} seen before, {} write conflicts retried, {} ignored",
        report.messages, report.written, report.unchanged, report.conflicts, report.ignored
    );
    for f in &report.files {
        println!("wrote {}", f.display());
    }
    Ok(())
}
