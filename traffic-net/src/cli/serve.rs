//! `traffic-net serve`: the pipeline running continuously behind a live view (HTTP), with the
//! files of `run` when `--out` is given.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;

use super::run::Analysis;
use traffic_bev::counting::CountingConfig;
use traffic_net::pipeline::{FrameDetector, Pipeline, Progress};
use traffic_net::serve::{LiveInfo, LiveView, ServerOptions};
use traffic_net::video::{self, FrameSource};

#[derive(Debug, Args)]
#[command(
    after_help = "Examples:\n  traffic-net serve --video rtsp://user:pass@10.0.0.5/stream --calibration calib.json --satellite sat.png --model yolox_nano.onnx --zones zones.geojson\n  traffic-net serve --demo-scene urban-straight --listen 127.0.0.1:8080\n  traffic-net serve --video street.mp4 --calibration calib.json --model m.onnx --listen 0.0.0.0:8080 --token-file token.txt --out live/\n\nEndpoints: / (page), /stream.mjpg, /bev.mjpg, /api/events (server-sent events), /api/status, /api/counts, /api/heatmap/<layer>.png, /metrics"
)]
pub struct ServeArgs {
    /// Video file, folder of numbered images, or RTSP/HTTP stream URL.
    #[arg(long, value_name = "VIDEO")]
    video: Option<String>,
    /// A simulated scene instead of a camera (simulated detector and calibration, no model),
    /// replayed without end.
    #[cfg(feature = "demo")]
    #[arg(long, value_enum, value_name = "SCENE", conflicts_with_all = ["video", "model", "detections", "calibration", "satellite", "zones", "size_priors", "road_mask", "parked_after_s"])]
    demo_scene: Option<super::demo::SceneArg>,
    /// Camera image width and height of the simulated scene, e.g. 640x360 (default the
    /// scene's).
    #[cfg(feature = "demo")]
    #[arg(long, value_name = "WxH", requires = "demo_scene")]
    demo_size: Option<String>,
    /// Also write the files of `run` into this folder (finished on Ctrl-C / SIGTERM).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Address to listen on (port 0: any free port, printed on standard error). Anything but
    /// a loopback address needs --token or --token-file.
    #[arg(long, default_value = "127.0.0.1:8080", value_name = "ADDR:PORT")]
    listen: SocketAddr,
    /// Access token every request must carry (`Authorization: Bearer TOKEN` or `?token=TOKEN`);
    /// at least 16 letters, digits or `-._~`. Prefer --token-file: a command line is visible
    /// to other users of the machine.
    #[arg(long, value_name = "TOKEN", conflicts_with = "token_file")]
    token: Option<String>,
    /// File holding the access token (surrounding whitespace ignored).
    #[arg(long, value_name = "FILE")]
    token_file: Option<PathBuf>,
    /// Connections served at once, streams included; more are answered 503.
    #[arg(long, default_value_t = ServerOptions::DEFAULT_MAX_CLIENTS as u32, value_name = "N",
          value_parser = clap::value_parser!(u32).range(1..=10_000))]
    max_clients: u32,
    /// Seconds a client has to send its request's headers; a slower one is disconnected.
    #[arg(long, default_value_t = ServerOptions::DEFAULT_HEADER_TIMEOUT.as_secs_f64(), value_name = "SECONDS")]
    header_timeout: f64,
    /// Deliver frames as fast as the machine allows instead of at the video's rate (files and
    /// simulated scenes; a camera stream comes at its own rate anyway).
    #[arg(long)]
    no_pace: bool,
    #[command(flatten)]
    analysis: super::run::AnalysisArgs,
}

/// Everything a run needs, from a camera or from a simulated scene.
struct Inputs {
    source: Box<dyn FrameSource>,
    detector: Box<dyn FrameDetector>,
    device: String,
    video_name: String,
    analysis: Analysis,
    /// Whether frames come faster than real time unless paced (files, simulations).
    pace: bool,
}

pub fn run(args: ServeArgs) -> Result<()> {
    let token = match (&args.token, &args.token_file) {
        (Some(t), _) => Some(t.clone()),
        (None, Some(path)) => Some(
            std::fs::read_to_string(path)
                .with_context(|| format!("--token-file {}", path.display()))?
                .trim()
                .to_string(),
        ),
        (None, None) => None,
    };
    if !(args.header_timeout.is_finite()
        && args.header_timeout > 0.0
        && args.header_timeout <= 3600.0)
    {
        bail!(
            "--header-timeout {}: give seconds between 0 and 3600",
            args.header_timeout
        );
    }
    let options = ServerOptions {
        listen: args.listen,
        token,
        max_clients: args.max_clients as usize,
        header_timeout: Duration::from_secs_f64(args.header_timeout),
    };
    let inputs = inputs(&args)?;
    let signal = super::run::stop_on_ctrl_c(args.out.clone());
    // The pipeline raises its own flag when it ends (to stop its threads), so it gets a flag of
    // its own, raised from the signal's: the signal's flag stays the signal's, and the first
    // Ctrl-C after a video ended is a stop, not the abort of a second one.
    let stop = Arc::new(AtomicBool::new(false));
    {
        let (signal, stop) = (Arc::clone(&signal), Arc::clone(&stop));
        std::thread::spawn(move || {
            while !signal.load(Ordering::SeqCst) {
                std::thread::sleep(Duration::from_millis(50));
            }
            stop.store(true, Ordering::SeqCst);
        });
    }
    let info = LiveInfo {
        video: inputs.video_name.clone(),
        detector: inputs.detector.name(),
        device: inputs.device.clone(),
        camera_size: [inputs.source.info().width, inputs.source.info().height],
        fps: inputs.source.info().fps / args.analysis.step.max(1) as f64,
        calibration: inputs.analysis.calibration.clone(),
        satellite: inputs.analysis.satellite.clone(),
        counting: inputs
            .analysis
            .counting
            .as_ref()
            .map(|(plan, config, _)| (plan.clone(), config.clone())),
    };
    let (view, sink) = LiveView::new(info)?;
    let source = view.watch_source(inputs.source, inputs.pace && !args.no_pace);
    let detector = view.watch_detector(inputs.detector);
    let builder = Pipeline::builder(source, detector)
        .progress(Progress::Quiet)
        .frame_step(args.analysis.step)
        .stop_flag(Arc::clone(&stop))
        .sink(sink);
    let (mut builder, counting) = inputs.analysis.configure(builder);
    if let Some(out) = &args.out {
        builder = builder
            .output_dir(out)
            .videos(!args.analysis.no_video)
            .title(&format!("Traffic-Net report: {}", inputs.video_name))
            .report_line("video", &inputs.video_name);
        // The counting files need the folder; the live counts are the view's own.
        if let Some((plan, config, clock)) = counting {
            builder = builder.counting(plan, config, clock);
        }
    }
    // Every input is checked before the server listens.
    let pipeline = builder.build()?;
    let server = view.serve(&options)?;
    eprintln!(
        "traffic-net serve: listening on http://{}/",
        server.local_addr()
    );
    let result = pipeline.run();
    if matches!(&result, Ok(s) if !s.interrupted) {
        eprintln!("traffic-net serve: the video ended; its last state stays on view until Ctrl-C");
        while !signal.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(200));
        }
    }
    server.shutdown();
    drop(view);
    let summary = result?;
    if args.out.is_some() {
        super::run::print_summary(&summary, false)?;
    }
    if let Some(e) = &summary.stream_lost {
        bail!("{e}");
    }
    // A video that ran to its end is a complete run, however long it stayed on view after.
    if summary.interrupted {
        return Err(super::Interrupted::Finalised {
            frames: summary.frames,
        }
        .into());
    }
    Ok(())
}

fn inputs(args: &ServeArgs) -> Result<Inputs> {
    #[cfg(feature = "demo")]
    if let Some(scene) = args.demo_scene {
        return demo_inputs(args, scene);
    }
    let Some(video_arg) = &args.video else {
        bail!("give --video (or --demo-scene for a simulated scene)");
    };
    let a = &args.analysis;
    let source = video::open(video_arg, &a.video_options())?;
    // The page, the API and the logs name the camera without its password.
    let video_name = video::redact_credentials(video_arg);
    let analysis = a.load()?;
    let (detector, device) = a.detector()?;
    Ok(Inputs {
        source,
        detector,
        device,
        pace: !video::is_stream_url(video_arg),
        video_name,
        analysis,
    })
}

#[cfg(feature = "demo")]
fn demo_inputs(args: &ServeArgs, scene: super::demo::SceneArg) -> Result<Inputs> {
    use traffic_net::demo::{DemoOptions, live_demo};
    let image_size = match &args.demo_size {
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
        ..DemoOptions::default()
    })?;
    let mut source = demo.source;
    if let Some(n) = args.analysis.max_frames {
        source = Box::new(FirstFrames {
            inner: source,
            left: n,
        });
    }
    let interval = super::run::parse_interval(&args.analysis.interval)?;
    let clock = super::run::parse_clock(args.analysis.recorded_at.as_deref())?;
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
            speed_limit_kmh: args.analysis.speed_limit_kmh,
            counting: Some((
                demo.counting_plan,
                CountingConfig::default().with_interval_s(interval),
                clock,
            )),
        },
        pace: true,
    })
}

/// `--max-frames` for the endless simulated scene.
#[cfg(feature = "demo")]
struct FirstFrames {
    inner: Box<dyn FrameSource>,
    left: u64,
}

#[cfg(feature = "demo")]
impl FrameSource for FirstFrames {
    fn info(&self) -> &video::VideoInfo {
        self.inner.info()
    }

    fn next_frame(&mut self) -> Result<Option<video::Frame>, video::VideoError> {
        if self.left == 0 {
            return Ok(None);
        }
        self.left -= 1;
        self.inner.next_frame()
    }

    fn name(&self) -> String {
        self.inner.name()
    }
}
