//! Cameras per node: how many 25 fps camera streams one machine analyses in real time with the
//! ONNX detector, as one process per camera (each its own detector session) against one
//! process whose cameras share one detector session
//! ([`traffic_net::pipeline::SharedDetector`]), each at stride 1 (every frame detected) and at
//! the given detection stride, in the same run.
//!
//! ```text
//! cargo run --release -p benches --bin cameras_per_node -- \
//!     --video ../shared/data/video/street_pole_640x352.mp4 --model ../shared/models/yolox_nano.onnx \
//!     --stride 2 --repeats 2
//! ```
//!
//! Every camera plays the video (from its own start time, so the cameras see different
//! traffic) paced at 25 fps, as a live stream delivers it. A camera keeps real time when it
//! processes its frames at 25 fps or more from its first frame to its last (a pipeline that
//! falls behind delays its source, so the rate drops below 25). For each setup the number of
//! cameras grows until one camera falls behind; the figure is the largest number that kept up.
//! The load average is printed beside each trial: on a shared machine other work takes cores.

use std::io::Write as _;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Parser;
use traffic_net::pipeline::{FrameDetector, OnnxFrameDetector, Pipeline, Progress, SharedDetector};
use traffic_net::video::{self, Frame, FrameSource, VideoError, VideoInfo, VideoOptions};

#[derive(Debug, Parser)]
#[command(
    about = "Camera streams one machine analyses in real time: one process per camera \
    against one process with a shared detector and a detection stride"
)]
struct Args {
    /// The video every camera plays.
    #[arg(long)]
    video: String,
    /// ONNX detector model.
    #[arg(long)]
    model: PathBuf,
    /// Frame rate of the cameras (the video is played at this rate).
    #[arg(long, default_value_t = 25.0)]
    fps: f64,
    /// Frames per camera and trial.
    #[arg(long, default_value_t = 300)]
    frames: u64,
    /// Detection stride of the shared setup.
    #[arg(long, default_value_t = 3)]
    stride: u64,
    /// Also the shared setup with an automatic stride up to this many frames
    /// (`PipelineBuilder::auto_stride`).
    #[arg(long)]
    auto_stride: Option<u64>,
    /// Only the shared-detector setups (the per-process ones take most of a run).
    #[arg(long)]
    shared_only: bool,
    /// Most frames per inference call of the shared detector (and per camera). 1 by default:
    /// on the 2-core build machine a batch costs more per frame than single frames, and a
    /// detector that has fallen behind then slows down as its batches grow.
    #[arg(long, default_value_t = 1)]
    max_batch: usize,
    /// Most cameras tried per setup.
    #[arg(long, default_value_t = 16)]
    max_cameras: usize,
    /// Camera counts tried after the first that fell behind (their summed rate shows what a
    /// setup does with more cameras than it keeps up with: shares the machine or thrashes).
    #[arg(long, default_value_t = 1)]
    beyond: usize,
    /// Times the whole comparison is repeated.
    #[arg(long, default_value_t = 2)]
    repeats: usize,
    /// A camera keeps real time at this share of the frame rate or more (the last frame's
    /// latency costs a little of a short trial).
    #[arg(long, default_value_t = 0.98)]
    keep_up: f64,
    /// Internal: run one camera in this process and print its rate (one process per camera).
    #[arg(long, hide = true)]
    child_start_s: Option<f64>,
    /// Internal: the detection stride of that camera.
    #[arg(long, hide = true, default_value_t = 1)]
    child_stride: u64,
}

/// A source that hands out its frames no faster than a live camera at `fps` would.
struct Paced {
    inner: Box<dyn FrameSource>,
    fps: f64,
    delivered: u64,
    started: Arc<OnceLock<Instant>>,
}

impl FrameSource for Paced {
    fn info(&self) -> &VideoInfo {
        self.inner.info()
    }
    fn next_frame(&mut self) -> Result<Option<Frame>, VideoError> {
        let t0 = *self.started.get_or_init(Instant::now);
        let due = t0 + Duration::from_secs_f64(self.delivered as f64 / self.fps);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        self.delivered += 1;
        self.inner.next_frame()
    }
    fn name(&self) -> String {
        self.inner.name()
    }
}

/// One camera's run: frames processed per second from its first frame to its last.
fn run_camera(
    args: &Args,
    start_s: f64,
    detector: Box<dyn FrameDetector>,
    (stride, auto): (u64, Option<u64>),
) -> Result<f64> {
    let options = VideoOptions {
        start_s,
        max_frames: Some(args.frames),
        fps_override: Some(args.fps),
        ..VideoOptions::default()
    };
    let started = Arc::new(OnceLock::new());
    let source = Paced {
        inner: video::open(&args.video, &options)?,
        fps: args.fps,
        delivered: 0,
        started: Arc::clone(&started),
    };
    let summary = Pipeline::builder(Box::new(source), detector)
        .progress(Progress::Quiet)
        .detect_every(stride)
        .auto_stride(auto)
        .build()?
        .run()?;
    let t0 = started
        .get()
        .copied()
        .context("the camera delivered no frame")?;
    Ok(summary.frames as f64 / t0.elapsed().as_secs_f64())
}

fn onnx_detector(model: &std::path::Path, batch: usize) -> Result<OnnxFrameDetector> {
    let detector = traffic_detect::OnnxDetector::builder(model)
        .max_batch(batch)
        .build()
        .with_context(|| format!("loading {}", model.display()))?;
    Ok(OnnxFrameDetector::new(detector, "yolox", batch))
}

/// Start time of camera `k` in the video: spread over its first 25 s, so cameras differ.
fn start_of(k: usize, video_s: f64, trial_s: f64) -> f64 {
    let room = (video_s - trial_s - 0.5).max(0.0);
    if room == 0.0 {
        0.0
    } else {
        (k as f64 * 7.3) % room
    }
}

/// `n` cameras as `n` processes, each with its own detector.
fn per_process(args: &Args, n: usize, stride: u64, video_s: f64) -> Result<Vec<f64>> {
    let exe = std::env::current_exe().context("own executable")?;
    let trial_s = args.frames as f64 / args.fps;
    let children = (0..n)
        .map(|k| {
            Command::new(&exe)
                .arg("--video")
                .arg(&args.video)
                .arg("--model")
                .arg(&args.model)
                .arg("--fps")
                .arg(args.fps.to_string())
                .arg("--frames")
                .arg(args.frames.to_string())
                .arg("--child-start-s")
                .arg(start_of(k, video_s, trial_s).to_string())
                .arg("--child-stride")
                .arg(stride.to_string())
                .stdout(Stdio::piped())
                .spawn()
                .context("starting a camera process")
        })
        .collect::<Result<Vec<_>>>()?;
    children
        .into_iter()
        .map(|c| {
            let out = c.wait_with_output()?;
            if !out.status.success() {
                bail!("a camera process failed: {}", out.status);
            }
            let text = String::from_utf8_lossy(&out.stdout);
            text.trim()
                .parse::<f64>()
                .with_context(|| format!("camera process printed {text:?}"))
        })
        .collect()
}

/// `n` cameras in this process on one shared detector with a detection stride.
fn shared(
    args: &Args,
    n: usize,
    stride: (u64, Option<u64>),
    video_s: f64,
) -> Result<(Vec<f64>, f64)> {
    // Each camera asks for the frames it has (1–2 per call at 25 fps); the shared detector
    // batches across cameras up to `max_batch`.
    let shared = SharedDetector::new(
        Box::new(onnx_detector(&args.model, args.max_batch)?),
        args.max_batch,
    )?;
    let trial_s = args.frames as f64 / args.fps;
    let rates: Vec<f64> = std::thread::scope(|scope| {
        let threads: Vec<_> = (0..n)
            .map(|k| {
                let handle = shared.handle();
                scope.spawn(move || {
                    run_camera(
                        args,
                        start_of(k, video_s, trial_s),
                        Box::new(handle),
                        stride,
                    )
                })
            })
            .collect();
        threads
            .into_iter()
            .map(|t| {
                t.join()
                    .map_err(|_| anyhow::anyhow!("camera thread panicked"))?
            })
            .collect::<Result<Vec<_>>>()
    })?;
    let stats = shared.finish();
    Ok((rates, stats.mean_batch()))
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().map(str::to_string))
        .unwrap_or_else(|| "?".into())
}

#[derive(Clone, Copy, PartialEq)]
enum Setup {
    PerProcess(u64),
    Shared(u64),
    SharedAuto(u64),
}

impl Setup {
    fn name(self) -> String {
        match self {
            Setup::PerProcess(s) => format!("one process per camera, stride {s}"),
            Setup::Shared(s) => format!("one process, shared detector, stride {s}"),
            Setup::SharedAuto(m) => {
                format!("one process, shared detector, automatic stride up to {m}")
            }
        }
    }
}

fn main() -> Result<()> {
    let args = Args::parse();
    if let Some(start_s) = args.child_start_s {
        // A camera process of the per-process setup: its own session, up to 4 frames per call
        // as `traffic-net run` (--batch 4) takes them when it has fallen behind.
        let detector = Box::new(onnx_detector(&args.model, 4)?);
        let rate = run_camera(&args, start_s, detector, (args.child_stride, None))?;
        println!("{rate:.3}");
        return Ok(());
    }
    if args.stride == 0 {
        bail!("--stride 0: give a stride of at least 1");
    }
    let info = video::open(&args.video, &VideoOptions::default())?
        .info()
        .clone();
    let video_s = info
        .duration_s
        .or(info.frame_count.map(|n| n as f64 / info.fps))
        .unwrap_or(0.0);
    let need = args.fps * args.keep_up;
    let mut setups = vec![Setup::PerProcess(1), Setup::Shared(1)];
    if args.stride > 1 {
        setups.extend([Setup::PerProcess(args.stride), Setup::Shared(args.stride)]);
    }
    if let Some(max) = args.auto_stride {
        setups.push(Setup::SharedAuto(max));
    }
    if args.shared_only {
        setups.retain(|s| !matches!(s, Setup::PerProcess(_)));
    }
    println!(
        "{} frames per camera at {} fps; a camera keeps real time at >= {need:.2} fps; {} cores",
        args.frames,
        args.fps,
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    let mut best: Vec<Vec<usize>> = vec![Vec::new(); setups.len()];
    for repeat in 1..=args.repeats {
        for (i, &setup) in setups.iter().enumerate() {
            let mut kept = 0;
            let mut behind = 0;
            for n in 1..=args.max_cameras {
                let load_before = load_average();
                let (rates, batch) = match setup {
                    Setup::PerProcess(stride) => (per_process(&args, n, stride, video_s)?, None),
                    Setup::Shared(stride) => {
                        let (rates, batch) = shared(&args, n, (stride, None), video_s)?;
                        (rates, Some(batch))
                    }
                    Setup::SharedAuto(max) => {
                        let (rates, batch) = shared(&args, n, (1, Some(max)), video_s)?;
                        (rates, Some(batch))
                    }
                };
                let batch = batch.map_or("-".into(), |b| format!("{b:.1}"));
                let slowest = rates.iter().copied().fold(f64::INFINITY, f64::min);
                let ok = slowest >= need;
                let total: f64 = rates.iter().sum();
                println!(
                    "repeat {repeat} | {} | {n} cameras | slowest {slowest:.1} fps, mean {:.1}, \
                     sum {total:.1} ({:.2} cameras' worth) | mean batch {batch} | load {load_before} -> {} | {}",
                    setup.name(),
                    total / rates.len() as f64,
                    total / args.fps,
                    load_average(),
                    if ok { "real time" } else { "behind" }
                );
                std::io::stdout().flush()?;
                if ok && behind == 0 {
                    kept = n;
                } else {
                    behind += 1;
                    if behind > args.beyond {
                        break;
                    }
                }
            }
            best[i].push(kept);
        }
    }
    println!("\nCameras kept in real time (per repeat):");
    for (setup, kept) in setups.iter().zip(&best) {
        println!("  {}: {kept:?}", setup.name());
    }
    Ok(())
}
