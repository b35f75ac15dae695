//! `traffic-net serve`: the pipeline running continuously behind a live view (HTTP), with the
//! files of `run` when `--out` is given.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;

use super::run::Inputs;
use traffic_net::pipeline::{Pipeline, Progress};
use traffic_net::serve::{LiveInfo, LiveView, ServerOptions};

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
    #[cfg(feature = "fleet")]
    #[command(flatten)]
    publish: super::fleet::PublishArgs,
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
        .detect_every(args.analysis.detect_every)
        .auto_stride(args.analysis.auto_stride)
        .stop_flag(Arc::clone(&stop))
        .sink(sink);
    let (builder, counting) = inputs.analysis.configure(builder);
    #[cfg(feature = "fleet")]
    let (builder, published) = args.publish.add_to(builder, counting.as_ref())?;
    let mut builder = builder;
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
    #[cfg(feature = "fleet")]
    args.publish.report(published);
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
        return super::run::scene_inputs(scene, args.demo_size.as_deref(), true, &args.analysis);
    }
    let Some(video_arg) = &args.video else {
        bail!("give --video (or --demo-scene for a simulated scene)");
    };
    super::run::camera_inputs(video_arg, &args.analysis, None)
}
