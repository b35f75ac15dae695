//! The pipeline: decode → detect (batched) → track → BEV/motion/states → heat maps/time series →
//! sinks. Decoding, inference and rendering run on their own threads joined by bounded channels,
//! so the slowest stage sets the pace and the others overlap with it.

mod analytics;
mod checkpoint;
mod detector;
mod error;
mod road;
mod shared;
mod sink;
mod sinks;

pub use analytics::FrameAnalysis;
#[cfg(feature = "serve")]
pub(crate) use analytics::heat_samples;
pub use checkpoint::{CHECKPOINT_FILE, Checkpoint};
pub(crate) use checkpoint::{decode_state, encode_state};
#[cfg(feature = "onnx")]
pub use detector::OnnxFrameDetector;
pub use detector::{FnDetector, FrameDetector, PrecomputedDetector};
pub use error::{DetectorError, PipelineError};
pub use shared::{SharedDetector, SharedDetectorHandle, SharedDetectorStats};
pub use sink::{Figure, RunArtifacts, Sink, SinkOutput};
pub use sinks::OutputFiles;
pub(crate) use sinks::figure_png;
#[cfg(feature = "serve")]
pub(crate) use sinks::{RenderJob, Tails, bev_background, draw_bev, draw_camera};

use crate::video::{Frame, FrameSource, VideoError};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::time::{Duration, Instant};
use traffic_bev::{TrafficEvent, Transition};
use traffic_calib::Calibration;
use traffic_detect::Detection;
use traffic_track::Tracker;

/// How a run reports progress on standard error.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Progress {
    /// A progress bar (frames, fps, ETA) when standard error is a terminal.
    #[default]
    Bar,
    /// One JSON line per second of work (`{"frames":…,"fps":…}`), for scripts.
    Json,
    /// Nothing.
    Quiet,
}

/// What a finished (or interrupted) run did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RunSummary {
    /// Frames processed.
    pub frames: u64,
    /// Frame rate of the video (after frame skipping: source fps / step).
    pub fps: f64,
    /// Wall time of the run, seconds.
    pub wall_s: f64,
    /// End-to-end processing rate, frames per second.
    pub end_to_end_fps: f64,
    /// Time spent inside the detector, seconds.
    pub detector_s: f64,
    /// Frames the detector looked at (all but those between the frames of a detection
    /// stride).
    pub detected_frames: u64,
    /// Detector-only rate in the same run, frames per second.
    pub detector_fps: f64,
    /// Mean time of tracking + BEV + states + heat maps + time series per frame, ms (not counting
    /// output writing and drawing, which overlap on other threads or are counted separately).
    pub analytics_ms_per_frame: f64,
    /// Mean time of drawing the annotated and BEV frames per frame, ms.
    pub render_ms_per_frame: f64,
    /// Detections seen.
    pub detections: u64,
    /// Distinct confirmed track ids.
    pub tracks: u64,
    /// Traffic events (state entered / left).
    pub events: u64,
    /// Road segmentations from the trajectories (seeded region growing) during the run.
    pub road_segmentations: u32,
    /// Total time of those segmentations, ms (they run on a worker thread beside the
    /// analytics, so they are not in `analytics_ms_per_frame`).
    pub road_segmentation_ms: f64,
    /// Whether the run stopped early (Ctrl-C / stop flag).
    pub interrupted: bool,
    /// Why the run ended early when its live stream was lost for good (reconnect attempts
    /// used up): the outputs cover the frames read until then.
    pub stream_lost: Option<String>,
    /// Why the input ended before its stated length (a truncated or damaged file): the
    /// outputs cover the frames that could be decoded.
    pub input_ended_early: Option<String>,
    /// Files written.
    pub outputs: Vec<PathBuf>,
    /// What was not computed and why.
    pub notes: Vec<String>,
}

/// What [`Pipeline::run_full`] returns.
pub struct RunOutcome {
    /// What the run did.
    pub summary: RunSummary,
    /// The road mask in use at the end (none without a calibration, or without a satellite
    /// image and a given mask, or with too few trajectory points).
    pub road_mask: Option<traffic_bev::RoadMask>,
}

/// Configures a [`Pipeline`]; start with [`Pipeline::builder`].
pub struct PipelineBuilder {
    source: Box<dyn FrameSource>,
    detector: Box<dyn FrameDetector>,
    tracker: Option<Tracker>,
    calibration: Option<Calibration>,
    satellite: Option<image::RgbImage>,
    out_dir: Option<PathBuf>,
    videos: bool,
    progress: Progress,
    stop: Arc<AtomicBool>,
    speed_limit_kmh: Option<f64>,
    states: traffic_bev::StateConfig,
    size_priors: Option<traffic_bev::SizePriors>,
    road_mask: Option<traffic_bev::RoadMask>,
    road_segmentation: bool,
    step: u64,
    detect_every: u64,
    auto_stride: Option<u64>,
    sinks: Vec<Box<dyn Sink>>,
    title: String,
    extra_report: Vec<(String, String)>,
    calibration_overlay: Option<image::RgbImage>,
    counting: Option<(
        crate::counting::CountingPlan,
        traffic_bev::counting::CountingConfig,
        crate::counting::Clock,
    )>,
    checkpoint_every: Option<(u64, Vec<String>)>,
    resume: Option<Checkpoint>,
}

impl PipelineBuilder {
    /// The tracker (default: MOMCT with the class vector, `Tracker::new()`, without recording
    /// trajectories). Trajectories a given tracker records are dropped as the run goes: the
    /// BEV stage keeps its own track memory, and a long run must not pile them up.
    pub fn tracker(mut self, tracker: Tracker) -> Self {
        self.tracker = Some(tracker);
        self
    }
    /// The camera calibration: enables metres, speed, heading, cuboids, states and heat maps.
    pub fn calibration(mut self, calibration: Calibration) -> Self {
        self.calibration = Some(calibration);
        self
    }
    /// The satellite image of the calibration: background of the BEV video and heat maps.
    pub fn satellite(mut self, satellite: image::RgbImage) -> Self {
        self.satellite = Some(satellite);
        self
    }
    /// Folder for the output files (none: analyse only, e.g. for the library or benchmarks).
    pub fn output_dir(mut self, dir: impl Into<PathBuf>) -> Self {
        self.out_dir = Some(dir.into());
        self
    }
    /// Whether to write `annotated.mp4` and `bev.mp4` (default true).
    pub fn videos(mut self, on: bool) -> Self {
        self.videos = on;
        self
    }
    /// Progress reporting (default: a bar on a terminal).
    pub fn progress(mut self, progress: Progress) -> Self {
        self.progress = progress;
        self
    }
    /// A flag that stops the run gracefully when set (e.g. by a Ctrl-C handler); what was
    /// processed so far is finalised.
    pub fn stop_flag(mut self, stop: Arc<AtomicBool>) -> Self {
        self.stop = stop;
        self
    }
    /// Speed limit for the speeding state, km/h (default: the BEV crate's, 30 mph); overrides
    /// the limit of [`PipelineBuilder::states`].
    pub fn speed_limit_kmh(mut self, limit_kmh: f64) -> Self {
        self.speed_limit_kmh = Some(limit_kmh);
        self
    }
    /// Thresholds of the traffic states (default: the BEV crate's, e.g. parked after 60 s).
    pub fn states(mut self, states: traffic_bev::StateConfig) -> Self {
        self.states = states;
        self
    }
    /// Typical sizes of each class (length, width, height in metres) for the 3D boxes and the
    /// ground point read from them (default: the BEV crate's European table). A fleet whose
    /// vehicles differ (US pickups, local buses) measures better with its own sizes.
    pub fn size_priors(mut self, priors: traffic_bev::SizePriors) -> Self {
        self.size_priors = Some(priors);
        self
    }
    /// A known road mask on the satellite image (e.g. a previous run's `road_mask.png`); the road
    /// is then not segmented from the trajectories.
    pub fn road_mask(mut self, mask: traffic_bev::RoadMask) -> Self {
        self.road_mask = Some(mask);
        self
    }
    /// Whether to segment the road from the trajectories by seeded region growing on the
    /// satellite image (default true; needs a calibration and a satellite image). The mask gives
    /// the parked state its road border and stationary vehicles their reference heading.
    pub fn road_segmentation(mut self, on: bool) -> Self {
        self.road_segmentation = on;
        self
    }
    /// The source's frame step (every n-th frame is delivered), so motion uses the right dt.
    pub fn frame_step(mut self, step: u64) -> Self {
        self.step = step.max(1);
        self
    }
    /// Runs the detector on every n-th frame only (default 1: every frame); on the frames in
    /// between the tracker predicts ([`Tracker::predict_only`]) and the BEV stage's motion
    /// filter predicts with the frame's true time step, so speeds and positions go on. A
    /// stride of 2–3 frees most of the detector's time for more cameras at a small accuracy
    /// cost (see the README's "Cameras per node"). The default tracker's `max_age` is at least
    /// two strides (8 frames, or 2 × the stride above 4), so one missed detection never ends a
    /// track; a tracker given with [`PipelineBuilder::tracker`] keeps its own, in frames.
    pub fn detect_every(mut self, frames: u64) -> Self {
        self.detect_every = frames.max(1);
        self
    }
    /// Chooses the detection stride as the run goes, from 1 up to `max` frames, to keep a live
    /// source (a camera stream, or a file paced at its frame rate) in real time: the stride
    /// goes up by one when the frames reach the detector more than 0.5 s later than their time
    /// and that delay still grows (looked at every second), and down by one when the detector
    /// would need at most 70 % of the video's time at the shorter stride (three 2 s windows in
    /// a row). A source read as fast as the machine allows is never behind its own time, so it
    /// keeps stride 1. Replaces
    /// [`PipelineBuilder::detect_every`]; `None` (the default) or `Some(1)` is a fixed stride.
    /// The changes are logged and listed in [`RunSummary::notes`]; the default tracker's
    /// `max_age` is that of the longest stride.
    pub fn auto_stride(mut self, max: Option<u64>) -> Self {
        self.auto_stride = max.filter(|&m| m > 1);
        self
    }
    /// An output of its own (a live view, a publisher, an evaluation against ground truth):
    /// it sees every frame's analysis and the run's artifacts, after the output folder's files
    /// and before the report, whose summary shows the lines it returns.
    pub fn sink(mut self, sink: Box<dyn Sink>) -> Self {
        self.sinks.push(sink);
        self
    }
    /// Title of the report.
    pub fn title(mut self, title: &str) -> Self {
        self.title = title.into();
        self
    }
    /// An extra line for the report's summary table.
    pub fn report_line(mut self, key: &str, value: &str) -> Self {
        self.extra_report.push((key.into(), value.into()));
        self
    }
    /// The calibration overlay image shown in the report (and written as `calibration_overlay.png`).
    pub fn calibration_overlay(mut self, overlay: image::RgbImage) -> Self {
        self.calibration_overlay = Some(overlay);
        self
    }

    /// Counts road users over the plan's lines and through its zones (from a
    /// [`crate::counting::ZonesFile`]), written as `counts.csv`, `od.csv`, `zones.csv`,
    /// `zone_events.jsonl`, `tracks.geojson` and `traffic_flow.jsonld` in the output folder.
    pub fn counting(
        mut self,
        plan: crate::counting::CountingPlan,
        config: traffic_bev::counting::CountingConfig,
        clock: crate::counting::Clock,
    ) -> Self {
        self.counting = Some((plan, config, clock));
        self
    }

    /// Writes a checkpoint into the output folder ([`CHECKPOINT_FILE`]) every `frames`
    /// frames, from which [`PipelineBuilder::resume`] goes on after a crash; `run` describes the
    /// run for whoever resumes it (the CLI stores its options there) and comes back from
    /// [`Checkpoint::run`]. Needs an output folder, and every sink must be
    /// [`Sink::resumable`]. The checkpoint is removed when the run finishes.
    pub fn checkpoint_every(mut self, frames: u64, run: Vec<String>) -> Self {
        self.checkpoint_every = Some((frames, run));
        self
    }

    /// Goes on from `checkpoint`, read from the output folder of an interrupted run of the same
    /// configuration: the source must start at the frame after [`Checkpoint::last_frame`] (for
    /// a file, open it from there), and the run continues every output as if it had never
    /// stopped.
    pub fn resume(mut self, checkpoint: Checkpoint) -> Self {
        self.resume = Some(checkpoint);
        self
    }

    /// Checks the configuration against the video and creates the output files (under temporary
    /// names), so every bad input fails here, before any work.
    pub fn build(self) -> Result<Pipeline, PipelineError> {
        let info = self.source.info().clone();
        if let Some(cal) = &self.calibration {
            if cal.camera_size != [info.width, info.height] {
                return Err(PipelineError::CameraSizeMismatch {
                    expected: cal.camera_size,
                    found: [info.width, info.height],
                    input: self.source.name(),
                });
            }
            if let Some(sat) = &self.satellite
                && cal.satellite_size != [sat.width(), sat.height()]
            {
                return Err(PipelineError::SatelliteSizeMismatch {
                    expected: cal.satellite_size,
                    found: [sat.width(), sat.height()],
                });
            }
        }
        let fps = info.fps / self.step as f64;
        let mut states = self.states;
        if let Some(limit) = self.speed_limit_kmh {
            if !(limit.is_finite() && limit > 0.0) {
                return Err(PipelineError::Config {
                    name: "speed-limit-kmh",
                    reason: format!("{limit} is not a speed > 0 km/h"),
                });
            }
            states.speed_limit_mps = limit / traffic_bev::MPS_TO_KMH;
        }
        let road = match (self.road_mask, &self.satellite) {
            (Some(mask), _) => road::RoadSource::Given(mask),
            (None, Some(sat)) if self.road_segmentation => road::RoadSource::Grow(sat.clone()),
            _ => road::RoadSource::None,
        };
        let mut analytics = analytics::Analytics::new(
            self.tracker.unwrap_or_else(|| {
                // `max_age` counts frames: at a stride above 4 the default 8 frames would end a
                // track at its first missed detection. It is made two strides there (one miss
                // survived); up to 4 it stays 8 (longer coasting measured no better there).
                let longest = self.auto_stride.unwrap_or(self.detect_every);
                let max_age = u32::try_from(
                    DEFAULT_MAX_AGE_FRAMES.max(MISSED_RUNS_SURVIVED_PLUS_ONE * longest),
                )
                .unwrap_or(u32::MAX);
                Tracker::builder()
                    .record_trajectories(false)
                    .max_age(max_age)
                    .build()
                    .unwrap_or_default()
            }),
            self.calibration.as_ref(),
            analytics::AnalyticsConfig {
                fps,
                states,
                size_priors: self.size_priors,
                camera_size: [info.width, info.height],
                road,
            },
        )?;
        if self.checkpoint_every.is_some() && self.out_dir.is_none() {
            return Err(PipelineError::Config {
                name: "checkpoint-every",
                reason: "checkpoints are written into the output folder: give one".into(),
            });
        }
        if let Some((0, _)) = self.checkpoint_every {
            return Err(PipelineError::Config {
                name: "checkpoint-every",
                reason: "give a number of frames ≥ 1".into(),
            });
        }
        // Locked before any file is created in it: a second run into the folder is refused.
        let lock = match &self.out_dir {
            Some(dir) => Some((crate::output::FolderLock::acquire(dir)?, dir.clone())),
            None => None,
        };
        if let (Some(dir), None) = (&self.out_dir, &self.resume) {
            // A fresh run: what a killed run left here (its checkpoint and unfinished files)
            // can no longer be resumed, and the lock says no run is writing them.
            let stale = dir.join(CHECKPOINT_FILE);
            if stale.exists() {
                let _ = std::fs::remove_file(&stale);
                crate::output::remove_partial_files(dir);
            }
        }
        // The output folder's files, then the caller's sinks, then the report (which shows
        // what the others added).
        let zone_overlay = self
            .counting
            .as_ref()
            .map(|(plan, _, _)| crate::counting::ZoneOverlay::new(plan, self.calibration.as_ref()));
        let mut sinks = match &self.out_dir {
            Some(dir) => sinks::OutputFolder {
                zones: zone_overlay.clone(),
                dir,
                camera_size: [info.width, info.height],
                fps,
                videos: self.videos,
                calibration: self.calibration.as_ref(),
                satellite: self.satellite.as_ref(),
                calibration_overlay: self.calibration_overlay,
            }
            .sinks()?,
            None => Vec::new(),
        };
        if let Some((plan, config, clock)) = self.counting {
            let Some(dir) = &self.out_dir else {
                return Err(PipelineError::Config {
                    name: "zones",
                    reason: "counting writes its tables into the output folder: give one".into(),
                });
            };
            if plan.space == crate::counting::CountSpace::Metres && self.calibration.is_none() {
                return Err(PipelineError::Config {
                    name: "zones",
                    reason: "the lines and zones are in metres but the run has no calibration"
                        .into(),
                });
            }
            let map = self.satellite.as_ref().zip(zone_overlay.as_ref());
            sinks.push(Box::new(crate::counting::CountsSink::create(
                dir, plan, config, clock, map,
            )?));
        }
        sinks.extend(self.sinks);
        if let Some(dir) = &self.out_dir {
            sinks.push(Box::new(sinks::ReportSink::new(
                dir,
                self.title,
                self.extra_report,
            )));
        }
        let checkpoints = match (self.checkpoint_every, &self.out_dir, &self.resume) {
            (Some((every, run)), Some(dir), _) => Some(checkpoint::CheckpointPlan {
                every,
                run,
                path: dir.join(CHECKPOINT_FILE),
            }),
            // Resumed without further checkpoints: the one resumed from still goes at the end.
            (None, Some(dir), Some(resumed)) => Some(checkpoint::CheckpointPlan {
                every: u64::MAX,
                run: resumed.run().to_vec(),
                path: dir.join(CHECKPOINT_FILE),
            }),
            _ => None,
        };
        if (checkpoints.is_some() || self.resume.is_some()) && sinks.iter().any(|s| !s.resumable())
        {
            return Err(PipelineError::Config {
                name: "checkpoint-every",
                reason: "an output of this run cannot be checkpointed (a publisher or a custom sink): leave it out or run without checkpoints".into(),
            });
        }
        let mut start_frames = 0;
        if let Some(checkpoint) = self.resume {
            start_frames = checkpoint.frames();
            let (path, state, sink_states) = checkpoint.into_parts();
            if sink_states.len() != sinks.len() {
                return Err(PipelineError::Checkpoint {
                    path,
                    reason: format!(
                        "it holds {} outputs, this run has {}: resume with the options the run was started with",
                        sink_states.len(),
                        sinks.len()
                    ),
                });
            }
            analytics.restore(state)?;
            for (sink, state) in sinks.iter_mut().zip(&sink_states) {
                sink.restore(state)?;
            }
        }
        Ok(Pipeline {
            source: self.source,
            detector: self.detector,
            stride: match self.auto_stride {
                Some(max) => StridePlan::Auto { max },
                None => StridePlan::Fixed(self.detect_every),
            },
            analytics,
            sinks,
            progress: self.progress,
            stop: self.stop,
            fps,
            out_dir: lock,
            checkpoints,
            start_frames,
        })
    }
}

/// A configured run; [`Pipeline::run`] processes the whole source.
///
/// ```no_run
/// use traffic_net::pipeline::{FnDetector, Pipeline};
/// use traffic_net::video::{self, VideoOptions};
/// let source = video::open("street.mp4", &VideoOptions::default())?;
/// let detector = FnDetector::new("nothing", |_frame| Ok(Vec::new()));
/// let summary = Pipeline::builder(source, Box::new(detector)).output_dir("out").build()?.run()?;
/// println!("{} frames at {:.1} fps", summary.frames, summary.end_to_end_fps);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub struct Pipeline {
    source: Box<dyn FrameSource>,
    detector: Box<dyn FrameDetector>,
    stride: StridePlan,
    analytics: analytics::Analytics,
    sinks: Vec<Box<dyn Sink>>,
    progress: Progress,
    stop: Arc<AtomicBool>,
    fps: f64,
    /// The output folder, locked for the run.
    out_dir: Option<(crate::output::FolderLock, PathBuf)>,
    checkpoints: Option<checkpoint::CheckpointPlan>,
    /// Frames processed before this run (by the interrupted run it resumes).
    start_frames: u64,
}

enum Decoded {
    Frame(Frame),
    Failed(VideoError),
}

enum Detected {
    /// Consecutive frames, each with its detections (`None`: the detector skipped it), and
    /// the detector's time for them.
    Frames(Vec<(Frame, Option<Vec<Detection>>)>, Duration),
    VideoFailed(VideoError),
    DetectorFailed(DetectorError),
}

/// Frames held between two stages; small, so memory stays bounded and the stages stay in step.
const CHANNEL_FRAMES: usize = 8;
/// The default tracker's `max_age` at stride 1 (traffic-track's default), frames.
const DEFAULT_MAX_AGE_FRAMES: u64 = 8;
/// With a detection stride the default tracker keeps a track over at least this many
/// detector runs without a detection, minus one (2: one missed run survived).
const MISSED_RUNS_SURVIVED_PLUS_ONE: u64 = 2;

impl Pipeline {
    /// Starts configuring a run of `detector` over `source`.
    pub fn builder(
        source: Box<dyn FrameSource>,
        detector: Box<dyn FrameDetector>,
    ) -> PipelineBuilder {
        PipelineBuilder {
            source,
            detector,
            tracker: None,
            calibration: None,
            satellite: None,
            out_dir: None,
            videos: true,
            progress: Progress::default(),
            stop: Arc::new(AtomicBool::new(false)),
            speed_limit_kmh: None,
            states: traffic_bev::StateConfig::default(),
            size_priors: None,
            road_mask: None,
            road_segmentation: true,
            step: 1,
            detect_every: 1,
            auto_stride: None,
            sinks: Vec::new(),
            title: "Traffic-Net report".into(),
            extra_report: Vec::new(),
            calibration_overlay: None,
            counting: None,
            checkpoint_every: None,
            resume: None,
        }
    }

    /// Runs to the end of the source (or until the stop flag is set) and finalises the outputs.
    /// On error nothing is left under the final output names.
    pub fn run(self) -> Result<RunSummary, PipelineError> {
        self.run_full().map(|outcome| outcome.summary)
    }

    /// [`Pipeline::run`] that also hands back the road mask the run ended with (given, or grown
    /// from the trajectories), e.g. to score it against ground truth.
    pub fn run_full(self) -> Result<RunOutcome, PipelineError> {
        let Pipeline {
            mut source,
            mut detector,
            stride,
            mut analytics,
            mut sinks,
            progress,
            stop,
            fps,
            out_dir,
            checkpoints,
            start_frames,
        } = self;
        let started = Instant::now();
        let info = source.info().clone();
        let detector_name = detector.name();
        let expected = info.frame_count;
        let bar = ProgressReporter::new(progress, expected);

        let (frame_tx, frame_rx) = sync_channel::<Decoded>(CHANNEL_FRAMES);
        let (det_tx, det_rx) = sync_channel::<Detected>(2);
        // The caller's flag asks the run to stop; the run's own end stops the decoder through a
        // flag of its own, so a caller that reuses its flag (e.g. a Ctrl-C handler that counts
        // signals) does not find it set by a run that ended by itself.
        let finished = Arc::new(AtomicBool::new(false));
        let (decode_stop, decode_finished) = (Arc::clone(&stop), Arc::clone(&finished));
        let decoder = std::thread::Builder::new()
            .name("decode".into())
            .spawn(move || {
                decode_loop(
                    source.as_mut(),
                    &frame_tx,
                    &[&decode_stop, &decode_finished],
                )
            })
            .map_err(|e| PipelineError::Stage {
                stage: "decode thread",
                reason: e.to_string(),
            })?;
        let detect_thread = std::thread::Builder::new()
            .name("detect".into())
            .spawn(move || {
                detect_loop(
                    detector.as_mut(),
                    (stride, start_frames),
                    &frame_rx,
                    &det_tx,
                )
            })
            .map_err(|e| PipelineError::Stage {
                stage: "detect thread",
                reason: e.to_string(),
            })?;

        let mut result: Result<(), PipelineError> = Ok(());
        let mut stream_lost = None;
        // Frames of the whole run, with those of the interrupted run this one resumes.
        let mut frames = start_frames;
        let mut detector_time = Duration::ZERO;
        let mut analytics_time = Duration::ZERO;
        let mut detected_frames = 0u64;
        for msg in det_rx.iter() {
            match msg {
                // A live stream lost for good after frames were processed ends the run like
                // Ctrl-C does: hours of traffic are not thrown away for the camera going dark.
                Detected::VideoFailed(e @ VideoError::StreamLost { .. }) if frames > 0 => {
                    stream_lost = Some(e.to_string());
                    break;
                }
                Detected::VideoFailed(e) => {
                    result = Err(PipelineError::Video(e));
                    break;
                }
                Detected::DetectorFailed(source) => {
                    result = Err(PipelineError::Detector {
                        name: detector_name.clone(),
                        source,
                    });
                    break;
                }
                Detected::Frames(batch, took) => {
                    detector_time += took;
                    for (frame, detections) in batch {
                        detected_frames += u64::from(detections.is_some());
                        let t0 = Instant::now();
                        let analysis = analytics.process(frame, detections);
                        analytics_time += t0.elapsed();
                        if let Err(e) = sinks.iter_mut().try_for_each(|s| s.frame(&analysis)) {
                            result = Err(e);
                            break;
                        }
                        frames += 1;
                        if let Some(plan) = &checkpoints
                            && frames.is_multiple_of(plan.every)
                        {
                            let last = (analysis.frame.index, analysis.frame.time_s);
                            let t0 = Instant::now();
                            let written = analytics.checkpoint().and_then(|state| {
                                let sink_states = sinks
                                    .iter_mut()
                                    .map(|s| s.checkpoint())
                                    .collect::<Result<Vec<_>, _>>()?;
                                plan.write(frames, last, state, sink_states)
                            });
                            analytics_time += t0.elapsed();
                            if let Err(e) = written {
                                result = Err(e);
                                break;
                            }
                        }
                        bar.tick(frames, started.elapsed());
                    }
                    if result.is_err() {
                        break;
                    }
                }
            }
        }
        // Stop the producers (they see the closed channel or the flag) and wait for them.
        let interrupted = stop.load(Ordering::SeqCst);
        finished.store(true, Ordering::SeqCst);
        drop(det_rx);
        let decode_result = decoder.join();
        let stride_changes = detect_thread.join().unwrap_or_default();
        bar.finish(frames, started.elapsed());
        let mut input_ended_early = None;
        match decode_result {
            Ok(Err(e)) if result.is_ok() => result = Err(PipelineError::Video(e)),
            Ok(Ok(early)) => input_ended_early = early,
            _ => {}
        }
        if let Some(plan) = &checkpoints
            && result.is_err()
        {
            // The unfinished files go with the error: nothing is left to resume.
            plan.discard();
        }
        result?;
        if frames == 0 {
            return Err(PipelineError::Video(VideoError::NoFrames {
                input: info_name(&info),
                hint: String::new(),
            }));
        }

        // Rates over this run's own frames (a resumed run did not time the earlier ones).
        let frames_here = frames - start_frames;
        let wall_s = started.elapsed().as_secs_f64();
        let detector_s = detector_time.as_secs_f64();
        let render_time: Duration = sinks.iter().map(|s| s.background_time()).sum();
        let summary = RunSummary {
            frames,
            fps,
            wall_s,
            end_to_end_fps: frames_here as f64 / wall_s.max(1e-9),
            detector_s,
            detected_frames,
            detector_fps: if detector_s > 0.0 {
                frames_here as f64 / detector_s
            } else {
                f64::INFINITY
            },
            analytics_ms_per_frame: analytics_time.as_secs_f64() * 1e3 / frames_here.max(1) as f64,
            render_ms_per_frame: render_time.as_secs_f64() * 1e3 / frames_here.max(1) as f64,
            // The counts and notes are the analytics stage's, filled in by `finish`.
            detections: 0,
            tracks: 0,
            events: 0,
            road_segmentations: 0,
            road_segmentation_ms: 0.0,
            interrupted,
            stream_lost,
            input_ended_early,
            outputs: Vec::new(),
            notes: stride_note(&stride_changes).into_iter().collect(),
        };
        // The last road segmentation uses every trajectory point of the run.
        let mut artifacts = analytics.finish(summary, detector_name);
        for sink in &mut sinks {
            let out = match sink.finish(&artifacts) {
                Ok(out) => out,
                Err(e) => {
                    if let Some(plan) = &checkpoints {
                        plan.discard();
                    }
                    return Err(e);
                }
            };
            artifacts.contributed.files.extend(out.files);
            artifacts.contributed.figures.extend(out.figures);
            artifacts.contributed.summary.extend(out.summary);
        }
        let RunArtifacts {
            mut summary,
            road_mask,
            contributed,
            ..
        } = artifacts;
        summary.outputs = contributed.files;
        if let Some(plan) = &checkpoints {
            // Finished: every output is in place, there is nothing left to resume.
            let _ = std::fs::remove_file(&plan.path);
        }
        if let Some((_lock, dir)) = &out_dir {
            let removed = crate::output::replace_earlier_outputs(dir, &summary.outputs)?;
            if !removed.is_empty() {
                summary.notes.push(format!(
                    "removed what an earlier run wrote into {} and this one did not: {}",
                    dir.display(),
                    removed.join(", ")
                ));
            }
        }
        Ok(RunOutcome { summary, road_mask })
    }
}

/// `entered` / `left`.
pub(crate) fn transition_name(e: &TrafficEvent) -> &'static str {
    match e.transition {
        Transition::Entered => "entered",
        Transition::Left => "left",
    }
}

fn info_name(info: &crate::video::VideoInfo) -> String {
    format!("{}×{} video", info.width, info.height)
}

fn decode_loop(
    source: &mut dyn FrameSource,
    tx: &SyncSender<Decoded>,
    stop: &[&AtomicBool],
) -> Result<Option<String>, VideoError> {
    while !stop.iter().any(|s| s.load(Ordering::SeqCst)) {
        match source.next_frame() {
            Ok(Some(frame)) => {
                if tx.send(Decoded::Frame(frame)).is_err() {
                    break;
                }
            }
            Ok(None) => return Ok(source.ended_early()),
            Err(e) => {
                let _ = tx.send(Decoded::Failed(e));
                break;
            }
        }
    }
    Ok(None)
}

/// Feeds the detector batches of up to `batch_size` frames to detect, those the stride picks
/// (a fixed stride: the `n`-th frames of the source, counted from its first delivered frame);
/// the frames in between travel with them undetected. Returns the changes of an automatic
/// stride.
/// `stride`: (the plan, frames delivered before this run, where a resumed run goes on
/// counting).
fn detect_loop(
    detector: &mut dyn FrameDetector,
    (plan, start_position): (StridePlan, u64),
    rx: &Receiver<Decoded>,
    tx: &SyncSender<Detected>,
) -> Vec<StrideChange> {
    let batch_size = detector.batch_size().max(1);
    let mut pending_error: Option<VideoError> = None;
    let mut position = start_position;
    let mut picker = match plan {
        StridePlan::Fixed(n) => Picker::Every(n.max(1)),
        StridePlan::Auto { max } => Picker::Auto(AutoStride::new(max, start_position)),
    };
    loop {
        // Block for the first frame of a batch, then take what is already decoded.
        let first = match rx.recv() {
            Ok(Decoded::Frame(f)) => f,
            Ok(Decoded::Failed(e)) => {
                pending_error = Some(e);
                break;
            }
            Err(_) => break,
        };
        let first_time_s = first.time_s;
        // (frame, whether the detector looks at it)
        let mut batch = vec![(first, picker.picks(position))];
        position += 1;
        let mut to_detect = usize::from(batch[0].1);
        while to_detect < batch_size {
            match rx.try_recv() {
                Ok(Decoded::Frame(f)) => {
                    let detect = picker.picks(position);
                    position += 1;
                    to_detect += usize::from(detect);
                    batch.push((f, detect));
                }
                Ok(Decoded::Failed(e)) => {
                    pending_error = Some(e);
                    break;
                }
                Err(_) => break,
            }
        }
        let frames: Vec<Frame> = batch
            .iter()
            .filter(|(_, detect)| *detect)
            .map(|(f, _)| f.clone())
            .collect();
        let t0 = Instant::now();
        let result = if frames.is_empty() {
            Ok(Vec::new())
        } else {
            detector.detect_batch(&frames)
        };
        let took = t0.elapsed();
        if let Picker::Auto(auto) = &mut picker {
            auto.observe(first_time_s, t0, took, || detector.shared_load(), position);
        }
        match result {
            Ok(dets) if dets.len() == frames.len() => {
                let mut dets = dets.into_iter();
                let out = batch
                    .into_iter()
                    .map(|(f, detect)| {
                        let d = if detect { dets.next() } else { None };
                        (f, d)
                    })
                    .collect();
                if tx.send(Detected::Frames(out, took)).is_err() {
                    break;
                }
            }
            Ok(dets) => {
                let _ = tx.send(Detected::DetectorFailed(DetectorError::ResultCount {
                    results: dets.len(),
                    frames: frames.len(),
                }));
                break;
            }
            Err(e) => {
                let _ = tx.send(Detected::DetectorFailed(e));
                break;
            }
        }
        if pending_error.is_some() {
            break;
        }
    }
    if let Some(e) = pending_error {
        let _ = tx.send(Detected::VideoFailed(e));
    }
    match picker {
        Picker::Auto(auto) => auto.changes,
        Picker::Every(_) => Vec::new(),
    }
}

/// The detect loop's choice of frames, as it goes.
enum Picker {
    /// The `n`-th frames of the source.
    Every(u64),
    Auto(AutoStride),
}

impl Picker {
    /// Whether the frame at `position` is one to detect.
    fn picks(&mut self, position: u64) -> bool {
        match self {
            Picker::Every(n) => position.is_multiple_of(*n),
            Picker::Auto(auto) => auto.picks(position),
        }
    }
}

/// How the detect loop picks the frames the detector looks at.
#[derive(Debug, Clone, Copy)]
enum StridePlan {
    /// Every `n`-th frame of the source.
    Fixed(u64),
    /// A stride from 1 to `max`, chosen as the run goes ([`AutoStride`]).
    Auto { max: u64 },
}

/// A change of the automatic stride: from this frame position on, every `stride`-th frame,
/// because the frames reached the detector `lag_s` after their time.
#[derive(Debug, Clone, Copy, PartialEq)]
struct StrideChange {
    position: u64,
    stride: u64,
    lag_s: f64,
}

/// Seconds of video between two looks at the delay and the detector's load: long enough for
/// a stride change to show (a backlog drains or grows over a few seconds), short enough that
/// a camera is not behind for long.
const STRIDE_WINDOW_S: f64 = 2.0;
/// Frames reaching the detector this much later than their time are behind real time.
const STRIDE_BEHIND_S: f64 = 0.5;
/// The stride goes down only if the detector then needs at most this share of the video's
/// time: room for the tracker, the BEV stage and the frames' own jitter, and far enough below
/// 1 that a stride just lowered is not raised again at once.
const STRIDE_LOWER_LOAD: f64 = 0.7;
/// ... and only after this many windows in a row with that room: cameras sharing a detector
/// each judge its room on their own, and all lowering at once would overload it again.
const STRIDE_LOWER_AFTER_WINDOWS: u32 = 3;

/// The automatic stride: up when the frames come later and later, down when the detector has
/// room for the shorter stride. The delay is the wall time since the first frame less the
/// video time since it, so a source read faster than real time is never behind.
struct AutoStride {
    max: u64,
    stride: u64,
    /// Position of the next frame to detect.
    next: u64,
    /// The first frame's arrival and video time.
    first: Option<(Instant, f64)>,
    /// Video time the current window started at, and the delay then.
    window: Option<(f64, f64)>,
    /// Detector time in the current window.
    busy: Duration,
    /// Windows in a row on time with room for a shorter stride.
    room: u32,
    changes: Vec<StrideChange>,
}

impl AutoStride {
    fn new(max: u64, start_position: u64) -> Self {
        Self {
            max: max.max(1),
            stride: 1,
            next: start_position,
            first: None,
            window: None,
            busy: Duration::ZERO,
            room: 0,
            changes: Vec::new(),
        }
    }

    /// Whether the frame at `position` is one to detect.
    fn picks(&mut self, position: u64) -> bool {
        let pick = position >= self.next;
        if pick {
            self.next = position + self.stride;
        }
        pick
    }

    /// A batch whose first frame has video time `time_s` went to the detector at `sent` and
    /// took `took`; `shared_load` gives the detector's whole load since it was last asked
    /// when other pipelines use it too (asked once per window judged, so it covers the
    /// window); `position` is the next frame's.
    fn observe(
        &mut self,
        time_s: f64,
        sent: Instant,
        took: Duration,
        shared_load: impl FnOnce() -> Option<f64>,
        position: u64,
    ) {
        if !time_s.is_finite() {
            return;
        }
        let (t0, v0) = *self.first.get_or_insert((sent, time_s));
        let lag = sent.saturating_duration_since(t0).as_secs_f64() - (time_s - v0);
        self.busy += took;
        let (start, lag_before) = *self.window.get_or_insert((time_s, lag));
        let span = time_s - start;
        let behind = lag > STRIDE_BEHIND_S && lag > lag_before && self.stride < self.max;
        // Falling behind is acted on after half a window (a camera starting on a busy node
        // would otherwise be a second late before its first step), room only after a whole one.
        let full = span >= STRIDE_WINDOW_S;
        if !(full || behind && span >= STRIDE_WINDOW_S / 2.0) {
            return;
        }
        // Detector seconds per second of video at this stride (this camera's calls, waits for
        // the others' included).
        let load = self.busy.as_secs_f64() / span;
        let s = self.stride as f64;
        // The detector's load at the shorter stride: this camera's part grows by s / (s − 1);
        // a shared detector's other cameras keep theirs.
        let load_then = match shared_load() {
            Some(all) => all.max(load) + load * (s / (s - 1.0) - 1.0),
            None => load * s / (s - 1.0),
        };
        let room = full
            && self.stride > 1
            && lag < STRIDE_BEHIND_S / 2.0
            && load_then <= STRIDE_LOWER_LOAD;
        self.room = if room { self.room + 1 } else { 0 };
        let new = if behind {
            self.stride + 1
        } else if self.room >= STRIDE_LOWER_AFTER_WINDOWS {
            self.stride - 1
        } else {
            self.stride
        };
        if new != self.stride {
            log::info!(
                "detection stride {} -> {new} at frame {position}: frames {lag:.2} s behind their time, detector load {load:.2}",
                self.stride
            );
            self.stride = new;
            self.room = 0;
            self.next = self.next.min(position + new);
            self.changes.push(StrideChange {
                position,
                stride: new,
                lag_s: lag,
            });
        }
        self.window = Some((time_s, lag));
        self.busy = Duration::ZERO;
    }
}

/// The summary's line on an automatic stride's changes.
fn stride_note(changes: &[StrideChange]) -> Option<String> {
    let last = changes.last()?;
    let steps: Vec<String> = changes
        .iter()
        .map(|c| {
            format!(
                "{} from frame {} ({:.1} s behind)",
                c.stride, c.position, c.lag_s
            )
        })
        .collect();
    Some(format!(
        "detection stride chosen to keep real time: {}; {} at the end",
        steps.join(", "),
        last.stride
    ))
}

struct ProgressReporter {
    mode: Progress,
    bar: Option<indicatif::ProgressBar>,
    last_json: std::cell::Cell<Duration>,
}

impl ProgressReporter {
    fn new(mode: Progress, total: Option<u64>) -> Self {
        let bar = (mode == Progress::Bar).then(|| {
            let bar = match total {
                Some(n) => indicatif::ProgressBar::new(n),
                None => indicatif::ProgressBar::new_spinner(),
            };
            let style = indicatif::ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {wide_bar} {pos}/{len} frames {per_sec} ETA {eta}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
            bar.set_style(style);
            bar
        });
        Self {
            mode,
            bar,
            last_json: std::cell::Cell::new(Duration::ZERO),
        }
    }

    fn tick(&self, frames: u64, elapsed: Duration) {
        match self.mode {
            Progress::Bar => {
                if let Some(bar) = &self.bar {
                    if bar.length().is_some_and(|n| frames > n) {
                        bar.set_length(frames);
                    }
                    bar.set_position(frames);
                }
            }
            Progress::Json => {
                if elapsed >= self.last_json.get() + Duration::from_secs(1) {
                    self.last_json.set(elapsed);
                    eprintln!(
                        "{}",
                        serde_json::json!({
                            "event": "progress",
                            "frames": frames,
                            "elapsed_s": elapsed.as_secs_f64(),
                            "fps": frames as f64 / elapsed.as_secs_f64().max(1e-9),
                        })
                    );
                }
            }
            Progress::Quiet => {}
        }
    }

    fn finish(&self, frames: u64, elapsed: Duration) {
        if let Some(bar) = &self.bar {
            bar.set_length(frames);
            bar.finish_and_clear();
        }
        if self.mode == Progress::Json {
            eprintln!(
                "{}",
                serde_json::json!({
                    "event": "done",
                    "frames": frames,
                    "elapsed_s": elapsed.as_secs_f64(),
                    "fps": frames as f64 / elapsed.as_secs_f64().max(1e-9),
                })
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Feeds `frames` frames at 25 fps to `auto`, frame `k` arriving at `arrive(k)` seconds
    /// after the first and taking `took` in the detector when picked, the detector's load
    /// being `shared` where other cameras use it; returns the stride after each frame.
    fn drive(
        auto: &mut AutoStride,
        start: Instant,
        frames: std::ops::Range<u64>,
        arrive: impl Fn(u64) -> f64,
        took: Duration,
        shared: Option<f64>,
    ) -> Vec<u64> {
        frames
            .map(|k| {
                if auto.picks(k) {
                    let sent = start + Duration::from_secs_f64(arrive(k));
                    auto.observe(k as f64 / 25.0, sent, took, || shared, k + 1);
                }
                auto.stride
            })
            .collect()
    }

    #[test]
    fn the_automatic_stride_rises_while_frames_come_later_and_falls_when_there_is_room() {
        let start = Instant::now();
        let mut auto = AutoStride::new(4, 0);
        // A detector that needs 60 ms a frame behind a 25 fps camera: each detected frame
        // comes 20 ms later than the one before, so after 1 s of video (half a window) it is
        // more than 0.5 s behind.
        let behind = |k: u64| k as f64 * 0.06;
        // (The arrivals stay this late whatever the stride: a later window would raise again.)
        let strides = drive(
            &mut auto,
            start,
            0..40,
            behind,
            Duration::from_millis(60),
            None,
        );
        assert_eq!(strides[..26], [1; 26], "no change before 0.5 s behind");
        assert_eq!(auto.stride, 2, "{:?}", auto.changes);
        assert_eq!(auto.changes.len(), 1);
        assert!(auto.changes[0].lag_s > 0.5, "{:?}", auto.changes);
        assert_eq!(auto.changes[0].position, 27, "{:?}", auto.changes);
        // From now on every second frame is detected.
        let picked: Vec<u64> = (40..50).filter(|&k| auto.picks(k)).collect();
        assert_eq!(picked.len(), 5, "{picked:?}");

        // Caught up (frames on time) with a detector needing 10 ms a frame: at stride 2 it
        // uses an eighth of the video's time, a quarter at stride 1: the stride comes down,
        // a step after three 2 s windows with room each.
        let mut auto = AutoStride::new(4, 0);
        auto.stride = 3;
        let on_time = |k: u64| k as f64 / 25.0;
        let strides = drive(
            &mut auto,
            start,
            0..400,
            on_time,
            Duration::from_millis(10),
            None,
        );
        assert_eq!(auto.stride, 1, "{:?}", auto.changes);
        assert_eq!(
            auto.changes.iter().map(|c| c.stride).collect::<Vec<_>>(),
            [2, 1]
        );
        assert_eq!(
            strides[140], 3,
            "not lowered before 6 s: {:?}",
            auto.changes
        );

        // A detector needing 35 ms a frame keeps up at stride 2 (0.44 of the time) but would
        // need 0.875 at stride 1: the stride stays at 2.
        let mut auto = AutoStride::new(4, 0);
        auto.stride = 2;
        drive(
            &mut auto,
            start,
            0..400,
            on_time,
            Duration::from_millis(35),
            None,
        );
        assert_eq!(auto.stride, 2, "{:?}", auto.changes);
        assert!(auto.changes.is_empty());

        // The same camera on a detector that other cameras keep busy 60 % of the time: at
        // stride 1 its part would take the whole to 0.725, so it stays at 2; with the others
        // at 30 % it comes down.
        for (others, stride) in [(0.6, 2), (0.3, 1)] {
            let mut auto = AutoStride::new(4, 0);
            auto.stride = 2;
            let ms10 = Duration::from_millis(10);
            drive(&mut auto, start, 0..400, on_time, ms10, Some(others));
            assert_eq!(auto.stride, stride, "others {others}: {:?}", auto.changes);
        }

        // Read faster than real time (a file unpaced): never behind, never above 1.
        let mut auto = AutoStride::new(4, 0);
        let fast = |k: u64| k as f64 * 0.001;
        drive(
            &mut auto,
            start,
            0..400,
            fast,
            Duration::from_millis(60),
            None,
        );
        assert_eq!(auto.stride, 1);

        // Further and further behind: up to the maximum, not beyond.
        let mut auto = AutoStride::new(2, 0);
        drive(
            &mut auto,
            start,
            0..400,
            behind,
            Duration::from_millis(60),
            None,
        );
        assert_eq!(auto.stride, 2, "the maximum holds: {:?}", auto.changes);
    }
}
