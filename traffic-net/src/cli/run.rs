//! `traffic-net run`: video + calibration (+ model) → the output folder.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};
use clap::Args;
use traffic_bev::counting::CountingConfig;
use traffic_calib::Calibration;
use traffic_detect::RoadUserClass;
use traffic_net::pipeline::{
    Checkpoint, FrameDetector, Pipeline, PipelineBuilder, PrecomputedDetector, Progress, RunSummary,
};
use traffic_net::video::{self, VideoOptions};

/// Environment variable naming the default model.
#[cfg(feature = "onnx")]
pub const MODEL_ENV: &str = "TRAFFIC_NET_MODEL";

/// Where to get a model, for the message when none is given.
#[cfg(feature = "onnx")]
pub const MODEL_HINT: &str = "give --model PATH or set TRAFFIC_NET_MODEL; a COCO YOLOX-Nano ONNX model is at \
https://github.com/Megvii-BaseDetection/YOLOX/releases (yolox_nano.onnx), and any YOLOv5/YOLOv8/YOLO11 ONNX export works too";

#[derive(Debug, Args)]
#[command(
    after_help = "Examples:\n  traffic-net run --video street.mp4 --calibration calib.json --satellite sat.png --model yolox_nano.onnx --out out/\n  traffic-net run --video rtsp://10.0.0.5/stream --calibration calib.json --out live/ --json\n  traffic-net run --video frames/ --fps 25 --detections det.txt --out out/ --no-video"
)]
pub struct RunArgs {
    /// Video file (anything ffmpeg reads), folder of numbered images, or RTSP/HTTP stream URL.
    #[arg(long, value_name = "VIDEO", required_unless_present = "resume")]
    video: Option<String>,
    /// Output folder.
    #[arg(long, value_name = "DIR", required_unless_present = "resume")]
    out: Option<PathBuf>,
    /// Write a checkpoint into the output folder every N frames, from which `--resume` goes
    /// on after a crash (kill -9, power loss, a reboot) with the same results as a run never
    /// interrupted. The videos are then written in segments, one per checkpoint, joined at
    /// the end. Not with --publish.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    checkpoint_every: Option<u64>,
    /// Go on with the interrupted run whose output folder is DIR from its last checkpoint,
    /// with the options (and from the working folder) it was started with; give no others
    /// but --quiet or --json.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["video", "out"])]
    resume: Option<PathBuf>,
    #[command(flatten)]
    analysis: AnalysisArgs,
    #[cfg(feature = "fleet")]
    #[command(flatten)]
    publish: super::fleet::PublishArgs,
    /// No progress output.
    #[arg(long)]
    quiet: bool,
    /// Progress and the final summary as JSON lines (for scripts).
    #[arg(long)]
    json: bool,
}

/// What `run` and `serve` share: the inputs besides the video, how it is read, and how it is
/// analysed.
#[derive(Debug, Args)]
pub struct AnalysisArgs {
    /// Camera calibration (from `traffic-net calibrate`); without it there are no metres,
    /// speeds, states or heat maps.
    #[arg(long, value_name = "CALIB_JSON")]
    pub calibration: Option<PathBuf>,
    /// The satellite image the calibration refers to (background of bev.mp4, the live map and
    /// the heat maps).
    #[arg(long, value_name = "IMAGE")]
    pub satellite: Option<PathBuf>,
    /// ONNX detector model; default: $TRAFFIC_NET_MODEL.
    #[arg(long, value_name = "MODEL")]
    pub model: Option<PathBuf>,
    /// Use these MOTChallenge detections instead of a model (frame 1 = first video frame).
    #[arg(long, value_name = "DET_TXT", conflicts_with = "model")]
    pub detections: Option<PathBuf>,
    /// Start this many seconds into the video.
    #[arg(long, default_value_t = 0.0, value_name = "SECONDS")]
    pub start: f64,
    /// Stop after this many frames.
    #[arg(long, value_name = "N")]
    pub max_frames: Option<u64>,
    /// Process every n-th frame.
    #[arg(long, default_value_t = 1, value_name = "N")]
    pub step: u64,
    /// Frame rate to use instead of the container's.
    #[arg(long, value_name = "FPS")]
    pub fps: Option<f64>,
    /// Reconnect attempts when a stream drops (with back-off from 0.5 s, doubling up to 30 s);
    /// once they are used up the run ends, writes its outputs and exits with an error.
    #[arg(long, default_value_t = 10, value_name = "N")]
    pub reconnects: u32,
    /// Frames per inference call.
    #[arg(long, default_value_t = 4, value_name = "N")]
    pub batch: usize,
    /// Run the detector on every n-th frame only; the tracker and the motion filter predict
    /// the frames in between. 2–3 lets one machine analyse 2–3 times the cameras at a small
    /// accuracy cost (README: "Cameras per node"); 1 detects every frame.
    #[arg(long, default_value_t = 1, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub detect_every: u64,
    /// Choose the detection stride as the run goes, from 1 up to MAX frames, to keep a live
    /// camera (or a file paced at its frame rate) in real time; a file read as fast as the
    /// machine goes keeps stride 1. Instead of --detect-every.
    #[arg(long, value_name = "MAX", conflicts_with = "detect_every",
          value_parser = clap::value_parser!(u64).range(2..=30))]
    pub auto_stride: Option<u64>,
    /// Detector score threshold.
    #[arg(long, default_value_t = 0.3, value_name = "SCORE")]
    pub score_threshold: f32,
    /// Speed limit for the speeding state, km/h (default 30 mph).
    #[arg(long, value_name = "KMH")]
    pub speed_limit_kmh: Option<f64>,
    /// Time at rest next to the road border before a vehicle counts as parked, seconds.
    #[arg(long, default_value_t = 60.0, value_name = "SECONDS")]
    pub parked_after_s: f64,
    /// Typical class sizes for the 3D boxes, JSON: `{"car": {"length_m": 4.6, "width_m": 1.85,
    /// "height_m": 1.5}, ...}` keyed by class name; classes left out keep the built-in sizes.
    #[arg(long, value_name = "JSON")]
    pub size_priors: Option<PathBuf>,
    /// A known road mask on the satellite image (PNG, white = road, e.g. a previous run's
    /// road_mask.png) instead of segmenting the road from the trajectories.
    #[arg(long, value_name = "PNG")]
    pub road_mask: Option<PathBuf>,
    /// Counting lines and zones (GeoJSON FeatureCollection: LineString = counting line,
    /// Polygon = zone; "units": satellite_px | bev_m | camera_px | wgs84): writes counts.csv,
    /// od.csv, zones.csv, zone_events.jsonl, tracks.geojson and traffic_flow.jsonld (and
    /// counts live in `serve`).
    #[arg(long, value_name = "GEOJSON")]
    pub zones: Option<PathBuf>,
    /// Length of the counting intervals: seconds, or with a unit (`15min`, `1h`, `30s`).
    #[arg(long, default_value = "15min", value_name = "DURATION")]
    pub interval: String,
    /// When the video's first frame was recorded (RFC 3339, e.g. 2026-05-04T07:30:00Z), for the
    /// date-times of the counts; default: the run's start.
    #[arg(long, value_name = "TIME")]
    pub recorded_at: Option<String>,
    /// Skip annotated.mp4 and bev.mp4.
    #[arg(long)]
    pub no_video: bool,
}

/// The inputs of [`AnalysisArgs`] read and checked (everything but the video and the detector).
pub struct Analysis {
    pub calibration: Option<Calibration>,
    pub satellite: Option<image::RgbImage>,
    pub road_mask: Option<traffic_bev::RoadMask>,
    pub states: traffic_bev::StateConfig,
    pub size_priors: Option<traffic_bev::SizePriors>,
    pub speed_limit_kmh: Option<f64>,
    pub counting: Option<Counting>,
}

/// The counting plan with the counter's settings and clock.
pub type Counting = (
    traffic_net::counting::CountingPlan,
    CountingConfig,
    traffic_net::counting::Clock,
);

impl Analysis {
    /// Gives `builder` everything but the counting, which is returned (`serve` counts into
    /// files only with an output folder).
    pub fn configure(self, builder: PipelineBuilder) -> (PipelineBuilder, Option<Counting>) {
        let mut builder = builder.states(self.states);
        if let Some(c) = self.calibration {
            builder = builder.calibration(c);
        }
        if let Some(s) = self.satellite {
            builder = builder.satellite(s);
        }
        if let Some(m) = self.road_mask {
            builder = builder.road_mask(m);
        }
        if let Some(l) = self.speed_limit_kmh {
            builder = builder.speed_limit_kmh(l);
        }
        if let Some(p) = self.size_priors {
            builder = builder.size_priors(p);
        }
        (builder, self.counting)
    }
}

impl AnalysisArgs {
    /// How the video is read.
    pub fn video_options(&self) -> VideoOptions {
        VideoOptions {
            start_s: self.start,
            max_frames: self.max_frames,
            step: self.step,
            fps_override: self.fps,
            max_reconnects: self.reconnects,
            ..Default::default()
        }
    }

    /// The detector: the detections file, or the model (and the device it runs on).
    pub fn detector(&self) -> Result<(Box<dyn FrameDetector>, String)> {
        match &self.detections {
            Some(det) => Ok((
                Box::new(
                    PrecomputedDetector::from_mot_file(det, RoadUserClass::Car)
                        .map_err(anyhow::Error::msg)?,
                ),
                "precomputed".into(),
            )),
            None => model_detector_on_device(self.model.clone(), self.score_threshold, self.batch),
        }
    }

    /// Reads and checks every file and value given (before any output is touched).
    pub fn load(&self) -> Result<Analysis> {
        let calibration = match &self.calibration {
            Some(p) => {
                Some(Calibration::load(p).with_context(|| format!("calibration {}", p.display()))?)
            }
            None => None,
        };
        let satellite = match &self.satellite {
            Some(p) => Some(super::open_image(p, "satellite image")?),
            None => None,
        };
        let road_mask = match &self.road_mask {
            Some(p) => {
                let grey =
                    image::DynamicImage::ImageRgb8(super::open_image(p, "road mask")?).to_luma8();
                Some(
                    traffic_bev::RoadMask::from_image(&grey)
                        .with_context(|| format!("road mask {}", p.display()))?,
                )
            }
            None => None,
        };
        if !(self.parked_after_s.is_finite() && self.parked_after_s >= 0.0) {
            bail!(
                "--parked-after-s {}: give a time ≥ 0 seconds",
                self.parked_after_s
            );
        }
        let states = traffic_bev::StateConfig {
            parked_after_s: self.parked_after_s,
            ..traffic_bev::StateConfig::default()
        };
        let size_priors = match &self.size_priors {
            Some(p) => Some(load_size_priors(p)?),
            None => None,
        };
        let counting = match &self.zones {
            Some(path) => Some(load_counting(
                path,
                &self.interval,
                self.recorded_at.as_deref(),
                calibration.as_ref(),
            )?),
            None => None,
        };
        Ok(Analysis {
            calibration,
            satellite,
            road_mask,
            states,
            size_priors,
            speed_limit_kmh: self.speed_limit_kmh,
            counting,
        })
    }
}

/// Everything a run needs, from a camera or from a simulated scene.
#[cfg(any(feature = "serve", feature = "fleet"))]
pub struct Inputs {
    pub source: Box<dyn video::FrameSource>,
    pub detector: Box<dyn FrameDetector>,
    pub device: String,
    pub video_name: String,
    pub analysis: Analysis,
    /// Whether frames come faster than real time unless paced (files, simulations).
    pub pace: bool,
}

/// The inputs of a camera (or video file): the source, the detector (`detector`, or the one
/// the options name), the analysis inputs.
#[cfg(any(feature = "serve", feature = "fleet"))]
pub fn camera_inputs(
    video_arg: &str,
    a: &AnalysisArgs,
    detector: Option<(Box<dyn FrameDetector>, String)>,
) -> Result<Inputs> {
    let source = video::open(video_arg, &a.video_options())?;
    // The page, the API, the bus and the logs name the camera without its password.
    let video_name = video::redact_credentials(video_arg);
    let mut analysis = a.load()?;
    align_live_intervals(&mut analysis, video_arg);
    let (detector, device) = match detector {
        Some(d) => d,
        None => a.detector()?,
    };
    Ok(Inputs {
        source,
        detector,
        device,
        pace: !video::is_stream_url(video_arg),
        video_name,
        analysis,
    })
}

/// The inputs of a simulated scene (`serve --demo-scene`, fleet cameras `sim:<scene>`):
/// its frames without end, its simulated detector, calibration and counting plan.
#[cfg(all(feature = "demo", any(feature = "serve", feature = "fleet")))]
pub fn scene_inputs(
    scene: super::demo::SceneArg,
    size: Option<&str>,
    render: bool,
    a: &AnalysisArgs,
) -> Result<Inputs> {
    use traffic_net::demo::{DemoOptions, live_demo};
    let image_size = match size {
        Some(text) => {
            let parsed = text
                .split_once(['x', 'X'])
                .and_then(|(w, h)| Some([w.trim().parse().ok()?, h.trim().parse().ok()?]));
            match parsed {
                Some([w, h]) if (16..=4096).contains(&w) && (16..=4096).contains(&h) => {
                    Some([w, h])
                }
                _ => bail!("--demo-size {text}: give WIDTHxHEIGHT, e.g. 640x360 (16 to 4096 px)"),
            }
        }
        None => None,
    };
    let demo = live_demo(&DemoOptions {
        scene: scene.scene(),
        image_size,
        render,
        videos: render,
        ..DemoOptions::default()
    })?;
    let mut source = demo.source;
    if let Some(n) = a.max_frames {
        source = video::first_frames(source, n);
    }
    let interval = parse_interval(&a.interval)?;
    let clock = parse_clock(a.recorded_at.as_deref())?;
    Ok(Inputs {
        source,
        detector: demo.detector,
        device: "simulated".into(),
        video_name: format!("simulated scene {}", demo.name),
        analysis: Analysis {
            calibration: Some(demo.calibration),
            satellite: Some(demo.satellite),
            road_mask: None,
            states: demo.states,
            size_priors: Some(demo.size_priors),
            speed_limit_kmh: a.speed_limit_kmh,
            counting: Some((
                demo.counting_plan,
                CountingConfig::default().with_interval_s(interval),
                clock,
            )),
        },
        pace: true,
    })
}

/// Installs the handler of Ctrl-C and of SIGTERM / SIGHUP (what systemd, Docker and
/// Kubernetes send): the first sets the returned flag, so the run stops reading frames and
/// finalises its outputs; the second leaves at once, exit 130, after deleting the unfinished
/// files (`.name.XXXXXX.partial`) in `out_dir`. Once per process.
pub fn stop_on_ctrl_c(out_dir: Option<PathBuf>) -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    if let Err(e) = ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            // Second signal: the user wants out now. The run's folder is locked, so every
            // partial file in it is this run's.
            // Said first, so nothing runs between the clean-up and the exit.
            eprintln!("traffic-net: aborted; unfinished outputs deleted");
            if let Some(dir) = &out_dir {
                traffic_net::output::remove_partial_files(dir);
                let _ = std::fs::remove_file(dir.join(traffic_net::pipeline::CHECKPOINT_FILE));
            }
            abort_now();
        }
        eprintln!(
            "traffic-net: interrupted; finishing the outputs of the frames so far (Ctrl-C again to abort)"
        );
    }) {
        log::warn!("no Ctrl-C handler: {e}");
    }
    stop
}

/// Ends the process with 130 without unwinding or exit handlers: the other threads may be
/// inside the detector, whose library must not be torn down under them (that printed a
/// spurious detector error and left partial files).
fn abort_now() -> ! {
    #[cfg(unix)]
    // SAFETY: `_exit` takes a plain status and never returns; skipping destructors and
    // `atexit` handlers is the point.
    unsafe {
        libc::_exit(130)
    }
    #[cfg(not(unix))]
    std::process::exit(130)
}

/// Prints what a run did, as text or JSON.
pub fn print_summary(summary: &RunSummary, json: bool) -> Result<()> {
    if json {
        println!(
            "{}",
            serde_json::json!({"event": "summary", "summary": summary})
        );
        return Ok(());
    }
    println!(
        "{} frames in {:.1} s: {:.1} fps end to end (detector alone {:.1} fps, analytics {:.2} ms/frame, drawing {:.2} ms/frame)",
        summary.frames,
        summary.wall_s,
        summary.end_to_end_fps,
        summary.detector_fps,
        summary.analytics_ms_per_frame,
        summary.render_ms_per_frame
    );
    println!(
        "{} detections, {} tracks, {} events{}",
        summary.detections,
        summary.tracks,
        summary.events,
        if summary.interrupted {
            " (interrupted)"
        } else {
            ""
        }
    );
    if summary.road_segmentations > 0 {
        println!(
            "road region segmented {} times from the trajectories ({:.0} ms in all)",
            summary.road_segmentations, summary.road_segmentation_ms
        );
    }
    for n in &summary.notes {
        println!("note: {n}");
    }
    for p in &summary.outputs {
        println!("wrote {}", p.display());
    }
    Ok(())
}

pub fn run(args: RunArgs) -> Result<()> {
    match &args.resume {
        Some(dir) => resume(dir.clone(), args.quiet, args.json),
        None => run_from(args, None),
    }
}

/// The options of `run` alone, to read a checkpoint's back.
#[derive(clap::Parser)]
#[command(name = "traffic-net run")]
struct RunOnly {
    #[command(flatten)]
    args: RunArgs,
}

/// `run --resume DIR`: the checkpoint's run, from the checkpoint on.
fn resume(dir: PathBuf, quiet: bool, json: bool) -> Result<()> {
    // Only --resume and the progress options: the run's own options come from its checkpoint.
    let given: Vec<String> = std::env::args_os()
        .skip_while(|a| a != "run")
        .skip(1)
        .map(|a| a.to_string_lossy().into_owned())
        .collect();
    let mut rest = given.iter().peekable();
    while let Some(a) = rest.next() {
        match a.as_str() {
            "--quiet" | "--json" => {}
            "--resume" => {
                rest.next();
            }
            _ if a.starts_with("--resume=") => {}
            other => bail!(
                "--resume goes on with the options the run was started with; {other:?} cannot be given with it"
            ),
        }
    }
    let checkpoint = Checkpoint::load(&dir)?;
    let Some((cwd, original)) = checkpoint.run().split_first() else {
        bail!(
            "checkpoint {}: it names no run (it was not written by `traffic-net run`)",
            checkpoint.path().display()
        );
    };
    let dir_abs = dir
        .canonicalize()
        .with_context(|| format!("output folder {}", dir.display()))?;
    std::env::set_current_dir(cwd)
        .with_context(|| format!("the run was started in {cwd}, which cannot be entered now"))?;
    let mut args = <RunOnly as clap::Parser>::try_parse_from(
        std::iter::once("traffic-net run".to_string()).chain(original.iter().cloned()),
    )
    .map_err(|e| anyhow::anyhow!("the checkpoint's options no longer parse: {e}"))?
    .args;
    let out = args.out.clone().unwrap_or_default();
    if out.canonicalize().ok().as_ref() != Some(&dir_abs) {
        bail!(
            "checkpoint {}: it belongs to a run into {}, not {}",
            checkpoint.path().display(),
            out.display(),
            dir.display()
        );
    }
    args.quiet = quiet;
    args.json = json;
    run_from(args, Some(checkpoint))
}

fn run_from(args: RunArgs, checkpoint: Option<Checkpoint>) -> Result<()> {
    let (Some(video_arg), Some(out)) = (args.video.as_deref(), args.out.as_ref()) else {
        bail!("give --video and --out (or --resume DIR)");
    };
    // A resumed run would publish again what was published after its checkpoint.
    #[cfg(feature = "fleet")]
    if args.checkpoint_every.is_some() && args.publish.publish.is_some() {
        bail!(
            "--checkpoint-every cannot go with --publish: a resumed run would publish the messages \
             after the checkpoint a second time; publish from a run without checkpoints"
        );
    }
    let a = &args.analysis;
    let run_description = match args.checkpoint_every {
        Some(_) if checkpoint.is_none() => Some(describe_run()?),
        _ => None,
    };
    // Every input is checked before the output folder is touched.
    let source = match &checkpoint {
        None => video::open(video_arg, &a.video_options())?,
        Some(c) => resumed_source(video_arg, a, c)?,
    };
    // The report names the video without the password a camera URL may carry.
    let video_name = video::redact_credentials(video_arg);
    let mut analysis = a.load()?;
    align_live_intervals(&mut analysis, video_arg);
    let (detector, _) = a.detector()?;
    let progress = if args.quiet {
        Progress::Quiet
    } else if args.json {
        Progress::Json
    } else {
        Progress::Bar
    };
    let builder = Pipeline::builder(source, detector)
        .output_dir(out)
        .videos(!a.no_video)
        .progress(progress)
        .frame_step(a.step)
        .detect_every(a.detect_every)
        .auto_stride(a.auto_stride)
        .stop_flag(stop_on_ctrl_c(Some(out.clone())))
        .title(&format!("Traffic-Net report: {video_name}"))
        .report_line("video", &video_name);
    let (builder, counting) = analysis.configure(builder);
    #[cfg(feature = "fleet")]
    let (builder, published) = args.publish.add_to(builder, counting.as_ref())?;
    let mut builder = builder;
    if let Some((plan, config, clock)) = counting {
        builder = builder.counting(plan, config, clock);
    }
    match (checkpoint, args.checkpoint_every) {
        (Some(c), every) => {
            let run = c.run().to_vec();
            if let Some(every) = every {
                builder = builder.checkpoint_every(every, run);
            }
            builder = builder.resume(c);
        }
        (None, Some(every)) => {
            builder = builder.checkpoint_every(every, run_description.unwrap_or_default());
        }
        (None, None) => {}
    }
    let summary = builder.build()?.run()?;
    print_summary(&summary, args.json)?;
    #[cfg(feature = "fleet")]
    args.publish.report(published);
    if let Some(e) = &summary.input_ended_early {
        eprintln!(
            "traffic-net: warning: {video_name}: the input ended early: {e}; the outputs cover the {} frames decoded",
            summary.frames
        );
    }
    // The outputs are written, but the run did not reach the end of its input: say so, exit ≠ 0.
    if let Some(e) = &summary.stream_lost {
        bail!(
            "{e}; the outputs of the {} frames before were written",
            summary.frames
        );
    }
    if summary.interrupted {
        return Err(super::Interrupted::Finalised {
            frames: summary.frames,
        }
        .into());
    }
    Ok(())
}

/// What a checkpoint says the run is: the working folder, then the arguments after `run`.
fn describe_run() -> Result<Vec<String>> {
    let cwd = std::env::current_dir().context("the working folder")?;
    let mut run = vec![
        cwd.to_str()
            .context("--checkpoint-every: the working folder's name is not UTF-8")?
            .to_string(),
    ];
    for a in std::env::args_os().skip_while(|a| a != "run").skip(1) {
        run.push(
            a.into_string().map_err(|a| {
                anyhow::anyhow!("--checkpoint-every: the argument {a:?} is not UTF-8")
            })?,
        );
    }
    Ok(run)
}

/// The video of a resumed run, from the frame after the checkpoint's: a file (or image folder)
/// opened there, a live stream taken up where it is now and numbered on.
fn resumed_source(
    video_arg: &str,
    a: &AnalysisArgs,
    checkpoint: &Checkpoint,
) -> Result<Box<dyn video::FrameSource>> {
    let (last_index, last_time_s) = checkpoint.last_frame();
    let mut options = a.video_options();
    options.max_frames = options
        .max_frames
        .map(|m| m.saturating_sub(checkpoint.frames()));
    if video::is_stream_url(video_arg) {
        let source = video::open(video_arg, &options)?;
        let dt = a.step as f64 / source.info().fps;
        return Ok(video::continued(
            source,
            last_index + a.step,
            last_time_s + dt,
        ));
    }
    options.start_frame = Some(last_index + a.step);
    let nothing_left = options.max_frames == Some(0);
    match video::open(video_arg, &options) {
        Ok(source) if !nothing_left => Ok(source),
        // The checkpoint was at the last frame: nothing left to read, the outputs are
        // finished from the checkpoint alone.
        Ok(_) | Err(video::VideoError::NoFrames { .. }) => {
            let probe = VideoOptions {
                max_frames: Some(1),
                ..VideoOptions::default()
            };
            let info = video::open(video_arg, &probe)?.info().clone();
            Ok(video::empty(info, video::redact_credentials(video_arg)))
        }
        Err(e) => Err(e.into()),
    }
}

/// `--zones`, `--interval` and `--recorded-at`: the counting plan with the counter's settings
/// and clock.
pub fn load_counting(
    zones: &Path,
    interval: &str,
    recorded_at: Option<&str>,
    calibration: Option<&Calibration>,
) -> Result<Counting> {
    let plan = traffic_net::counting::ZonesFile::load(zones)?.resolve(calibration)?;
    let interval = parse_interval(interval)?;
    let config = match plan.space {
        traffic_net::counting::CountSpace::Metres => CountingConfig::default(),
        traffic_net::counting::CountSpace::CameraPixels => CountingConfig::camera_pixels(),
    }
    .with_interval_s(interval);
    let clock = parse_clock(recorded_at)?;
    // A known recording time puts the intervals on the clock's quarter hours (or whatever the
    // interval divides); without one the intervals start at the first frame.
    let config = if recorded_at.is_some() {
        config.with_interval_origin_s(clock.interval_origin_s(interval))
    } else {
        config
    };
    Ok((plan, config, clock))
}

/// A live stream's frames are seen as they are recorded: the run's start is their clock, so
/// the counting intervals go on its quarter hours (or whatever the interval divides), the same
/// for every camera of a fleet, however they were started.
fn align_live_intervals(analysis: &mut Analysis, video_arg: &str) {
    if !video::is_stream_url(video_arg) {
        return;
    }
    if let Some((_, config, clock)) = &mut analysis.counting {
        let origin = clock.interval_origin_s(config.interval_s);
        *config = config.clone().with_interval_origin_s(origin);
    }
}

/// `--interval`: `900`, `900s`, `15min`, `1h`.
pub fn parse_interval(text: &str) -> Result<f64> {
    let t = text.trim();
    let (number, unit) = t
        .find(|c: char| c.is_ascii_alphabetic())
        .map_or((t, ""), |i| (&t[..i], &t[i..]));
    let scale = match unit.trim() {
        "" | "s" => 1.0,
        "min" | "m" => 60.0,
        "h" => 3600.0,
        other => bail!("--interval {text}: unknown unit `{other}`; use s, min or h (e.g. 15min)"),
    };
    let value: f64 = number.trim().parse().map_err(|_| {
        anyhow::anyhow!("--interval {text}: give a duration such as 15min, 30s or 900")
    })?;
    let seconds = value * scale;
    if !(seconds.is_finite() && (1.0..=86_400.0).contains(&seconds)) {
        bail!("--interval {text}: give an interval from 1 s to 24 h");
    }
    Ok(seconds)
}

/// `--recorded-at`: the camera's clock at the first frame, or the run's start.
pub fn parse_clock(text: Option<&str>) -> Result<traffic_net::counting::Clock> {
    Ok(match text {
        Some(t) => traffic_net::counting::Clock::recorded_at(t.parse().map_err(|e| {
            anyhow::anyhow!(
                "--recorded-at {t}: {e}; give an RFC 3339 time such as 2026-05-04T07:30:00Z"
            )
        })?),
        None => traffic_net::counting::Clock::run_start(),
    })
}

/// The size table of `--size-priors`: the built-in one with the classes the file names replaced.
fn load_size_priors(path: &Path) -> Result<traffic_bev::SizePriors> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("size priors {}", path.display()))?;
    parse_size_priors(&text, path)
}

/// [`load_size_priors`] of the file's text.
fn parse_size_priors(text: &str, path: &Path) -> Result<traffic_bev::SizePriors> {
    let sizes: std::collections::BTreeMap<String, traffic_bev::ClassSize> =
        serde_json::from_str(text).with_context(|| {
            format!(
                "size priors {}: expected {{\"car\": {{\"length_m\": 4.6, \"width_m\": 1.85, \"height_m\": 1.5}}, ...}}",
                path.display()
            )
        })?;
    let mut priors = traffic_bev::SizePriors::default();
    for (name, size) in sizes {
        let class: RoadUserClass = name.parse().map_err(|_| {
            anyhow::anyhow!(
                "size priors {}: unknown class `{name}`; the classes are {}",
                path.display(),
                RoadUserClass::ALL.map(|c| c.name()).join(", ")
            )
        })?;
        priors = priors
            .with(class, size)
            .with_context(|| format!("size priors {}: class {name}", path.display()))?;
    }
    Ok(priors)
}

/// The ONNX detector of `--model` (or $TRAFFIC_NET_MODEL) and the device it runs on.
#[cfg(feature = "onnx")]
pub fn model_detector_on_device(
    model: Option<PathBuf>,
    score_threshold: f32,
    batch: usize,
) -> Result<(Box<dyn FrameDetector>, String)> {
    let Some(model) = model.or_else(|| std::env::var_os(MODEL_ENV).map(PathBuf::from)) else {
        bail!("no detector model: {MODEL_HINT}");
    };
    if !model.exists() {
        bail!("model {}: no such file ({MODEL_HINT})", model.display());
    }
    let detector = traffic_detect::OnnxDetector::builder(&model)
        .score_threshold(score_threshold)
        .max_batch(batch.max(1))
        .build()
        .with_context(|| format!("loading model {}", model.display()))?;
    let name = model
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let device = format!("{:?}", detector.device()).to_lowercase();
    Ok((
        Box::new(traffic_net::pipeline::OnnxFrameDetector::new(
            detector, &name, batch,
        )),
        device,
    ))
}

/// Without the `onnx` feature there is no model detector.
#[cfg(not(feature = "onnx"))]
pub fn model_detector_on_device(
    _model: Option<PathBuf>,
    _score_threshold: f32,
    _batch: usize,
) -> Result<(Box<dyn FrameDetector>, String)> {
    bail!(
        "this build has no ONNX detector (built without the `onnx` feature); use --detections det.txt"
    )
}

#[cfg(test)]
mod tests {
    use super::parse_size_priors;
    use proptest::prelude::*;
    use std::path::Path;

    const PRIORS: &str = r#"{"car": {"length_m": 4.6, "width_m": 1.85, "height_m": 1.5}, "bus": {"length_m": 12, "width_m": 2.55, "height_m": 3.2}}"#;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]

        /// Any text, and the valid file with any byte replaced or any number made extreme:
        /// never a panic, and an accepted table holds only finite, positive sizes.
        #[test]
        fn size_priors_of_any_text(
            bytes in prop::collection::vec(any::<u8>(), 0..200),
            at in any::<usize>(),
            with in prop::sample::select(vec!["1e308", "-1", "0", "NaN", "1e-320", "x", "", "}", "9e999"]),
        ) {
            let check = |text: &str| {
                if let Ok(priors) = parse_size_priors(text, Path::new("fuzz.json")) {
                    for class in traffic_detect::RoadUserClass::ALL {
                        let s = priors.get(class);
                        for v in [s.length_m, s.width_m, s.height_m] {
                            assert!(v.is_finite() && v > 0.0, "{text}: {class:?} {v}");
                        }
                    }
                }
            };
            check(&String::from_utf8_lossy(&bytes));
            let at = at % PRIORS.len();
            if PRIORS.is_char_boundary(at) {
                let mut text = PRIORS.to_string();
                let end = text[at..].find(|c: char| !c.is_ascii_digit() && c != '.').map_or(text.len(), |e| at + e);
                text.replace_range(at..end, with);
                check(&text);
            }
        }
    }

    #[test]
    fn the_valid_size_priors_are_read() -> anyhow::Result<()> {
        let p = parse_size_priors(PRIORS, Path::new("priors.json"))?;
        assert_eq!(p.get(traffic_detect::RoadUserClass::Bus).length_m, 12.0);
        Ok(())
    }
}
