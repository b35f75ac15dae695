//! A long run: 10⁶ frames of synthetic traffic (cars crossing one after another, a parked car,
//! pedestrians) through tracking, BEV, states, heat maps and time series, without video
//! encoding. Memory must stay bounded and the work per frame must not grow with the run's
//! length. Ignored in CI (minutes); run it with
//!
//! ```text
//! cargo test --release -p traffic-net --test long_run -- --ignored --nocapture
//! ```
//!
//! (`TRAFFIC_NET_LONG_FRAMES=200000` for a shorter one). It prints the resident memory and the
//! time per 10⁵ frames.

use std::sync::Arc;
use std::sync::mpsc::{Sender, channel};
use std::time::Instant;

use traffic_calib::Calibration;
use traffic_detect::{BBox, Detection, RoadUserClass};
use traffic_net::pipeline::{
    FnDetector, FrameAnalysis, Pipeline, PipelineError, Progress, RunArtifacts, Sink, SinkOutput,
};
use traffic_net::video::{Frame, FrameSource, VideoError, VideoInfo};

const CALIBRATION: &str = include_str!("data/street_pole_640x352.calib.json");

/// One blank 640×352 image shared by every frame: the test is about the analytics.
struct Traffic {
    info: VideoInfo,
    image: Arc<image::RgbImage>,
    next: u64,
}

impl FrameSource for Traffic {
    fn info(&self) -> &VideoInfo {
        &self.info
    }
    fn next_frame(&mut self) -> Result<Option<Frame>, VideoError> {
        if Some(self.next) == self.info.frame_count {
            return Ok(None);
        }
        let i = self.next;
        self.next += 1;
        Ok(Some(Frame::new(
            i,
            i as f64 / 25.0,
            Arc::clone(&self.image),
        )))
    }
    fn name(&self) -> String {
        "synthetic traffic".into()
    }
}

/// The road users of frame `i`: three lanes of cars driving down the street view (a new car
/// every 60 frames per lane, so new track ids all the time), a car parked for good, and a
/// pedestrian crossing every 200 frames.
fn road_users(i: u64) -> Vec<Detection> {
    let mut out = Vec::new();
    for lane in 0..3u64 {
        let t = (i + lane * 20) % 60;
        let y = 175.0 + 2.0 * t as f64;
        let x = 260.0 + 60.0 * lane as f64 + 0.3 * t as f64;
        let size = 30.0 + 0.8 * t as f64;
        out.push(Detection::new(
            BBox::new(x, y - size * 0.6, x + size, y),
            0.9,
            RoadUserClass::Car,
        ));
    }
    out.push(Detection::new(
        BBox::new(120.0, 260.0, 190.0, 310.0),
        0.85,
        RoadUserClass::Car,
    ));
    let p = i % 200;
    if p < 120 {
        let x = 200.0 + 3.0 * p as f64;
        out.push(Detection::new(
            BBox::new(x, 250.0, x + 12.0, 290.0),
            0.8,
            RoadUserClass::Pedestrian,
        ));
    }
    out
}

/// Resident memory of this process, kB (Linux).
fn rss_kb() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse().ok())
        })
        .unwrap_or(0)
}

/// Samples memory and time every `every` frames.
struct Meter {
    every: u64,
    seen: u64,
    block_start: Instant,
    samples: Vec<(u64, u64, f64)>,
    done: Sender<Vec<(u64, u64, f64)>>,
}

impl Sink for Meter {
    fn frame(&mut self, _a: &FrameAnalysis) -> Result<(), PipelineError> {
        self.seen += 1;
        if self.seen.is_multiple_of(self.every) {
            let ms_per_frame = self.block_start.elapsed().as_secs_f64() * 1e3 / self.every as f64;
            self.samples.push((self.seen, rss_kb(), ms_per_frame));
            eprintln!(
                "{:>8} frames: RSS {:>7} kB, {:.3} ms/frame",
                self.seen,
                rss_kb(),
                ms_per_frame
            );
            self.block_start = Instant::now();
        }
        Ok(())
    }
    fn finish(&mut self, _run: &RunArtifacts) -> Result<SinkOutput, PipelineError> {
        let _ = self.done.send(std::mem::take(&mut self.samples));
        Ok(SinkOutput::default())
    }
}

#[test]
#[ignore = "10^6 frames: minutes; see the module docs"]
fn a_million_frames_in_bounded_memory() -> Result<(), Box<dyn std::error::Error>> {
    let frames: u64 = std::env::var("TRAFFIC_NET_LONG_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1_000_000);
    let every = (frames / 10).max(1);
    let source = Traffic {
        info: VideoInfo {
            width: 640,
            height: 352,
            fps: 25.0,
            frame_count: Some(frames),
            duration_s: None,
        },
        image: Arc::new(image::RgbImage::new(640, 352)),
        next: 0,
    };
    let detector = FnDetector::new("synthetic traffic", |f: &Frame| Ok(road_users(f.index)));
    let (tx, rx) = channel();
    let summary = Pipeline::builder(Box::new(source), Box::new(detector))
        .calibration(Calibration::from_json_str(CALIBRATION)?)
        .progress(Progress::Quiet)
        .sink(Box::new(Meter {
            every,
            seen: 0,
            block_start: Instant::now(),
            samples: Vec::new(),
            done: tx,
        }))
        .build()?
        .run()?;
    assert_eq!(summary.frames, frames);
    let samples = rx.recv()?;
    assert_eq!(samples.len(), 10);
    // After the first fifth (tracks, tails and accumulators have reached their steady size),
    // memory grows by less than 12 MB to the end (measured: 6 MB over 8·10⁵ frames, the
    // per-second time series the CSV needs, ~180 bytes a second of video).
    let (_, steady, _) = samples[1];
    let (_, end, _) = samples[samples.len() - 1];
    assert!(
        end < steady + 12 * 1024,
        "memory grew from {steady} kB to {end} kB: {samples:?}"
    );
    eprintln!(
        "{} tracks, {} events, {:.3} ms/frame analytics",
        summary.tracks, summary.events, summary.analytics_ms_per_frame
    );
    Ok(())
}
