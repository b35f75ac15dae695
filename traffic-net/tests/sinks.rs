//! The pipeline's outputs as sinks: a sink of the caller's sees every frame in order with the
//! ground truth its frame carries, finishes once, and its lines reach the report; a failing sink
//! stops the run and leaves no output behind.

use std::path::Path;
use std::sync::Arc;
use std::sync::mpsc::{Sender, channel};
use traffic_detect::BBox;
use traffic_net::pipeline::{
    FrameAnalysis, OutputFiles, Pipeline, PipelineError, Progress, RunArtifacts, Sink, SinkOutput,
};

type TestResult = Result<(), Box<dyn std::error::Error>>;

mod support;
use support::{BoxClip, truth_detector};

/// A car crossing blank 96×64 frames, from the left every 30 frames.
fn car_box(frame: u64, _: f64) -> BBox {
    let x = 10.0 + 2.0 * (frame % 30) as f64;
    BBox::new(x, 20.0, x + 20.0, 35.0)
}

fn car_clip(frames: u64, fps: f64) -> BoxClip {
    BoxClip::new("car clip", [96, 64], fps, frames, car_box, 0.0)
}

/// Records the frames it saw and the box of the detection on each track.
struct Recorder {
    frames: Vec<u64>,
    linked: usize,
    finished: Sender<(Vec<u64>, usize, u64)>,
}

impl Sink for Recorder {
    fn frame(&mut self, a: &FrameAnalysis) -> Result<(), PipelineError> {
        self.frames.push(a.frame.index);
        let truth = a.frame.ground_truth_as::<BBox>().copied();
        // Every reported track was updated by this frame's detection, and says so.
        for t in &a.tracks {
            assert_eq!(t.detection.map(|d| d.bbox), truth);
            assert_eq!(t.detection_index, Some(0));
            self.linked += 1;
        }
        Ok(())
    }

    fn finish(&mut self, run: &RunArtifacts) -> Result<SinkOutput, PipelineError> {
        let _ = self.finished.send((
            std::mem::take(&mut self.frames),
            self.linked,
            run.summary.frames,
        ));
        Ok(SinkOutput::default().summary_line("recorded by", "a test sink"))
    }
}

#[test]
fn a_custom_sink_sees_every_frame_with_its_truth_and_adds_to_the_report() -> TestResult {
    let dir = tempfile::tempdir()?;
    let (tx, rx) = channel();
    let recorder = Recorder {
        frames: Vec::new(),
        linked: 0,
        finished: tx,
    };
    let summary = Pipeline::builder(Box::new(car_clip(12, 25.0)), truth_detector(None))
        .progress(Progress::Quiet)
        .output_dir(dir.path())
        .videos(false)
        .sink(Box::new(recorder))
        .build()?
        .run()?;
    let (frames, linked, run_frames) = rx.try_recv()?;
    assert_eq!(frames, (0..12).collect::<Vec<u64>>());
    assert_eq!(run_frames, 12);
    // SORT's early frames and min_hits: the car is reported in every frame.
    assert_eq!(linked, 12);
    assert_eq!(
        (summary.frames, summary.detections, summary.tracks),
        (12, 12, 1)
    );
    let report = std::fs::read_to_string(dir.path().join(OutputFiles::REPORT))?;
    assert!(report.contains("recorded by") && report.contains("a test sink"));
    // The report is the last file; the caller's sink wrote none.
    assert_eq!(
        summary.outputs.last().map(|p| p.file_name()),
        Some(Path::new(OutputFiles::REPORT).file_name())
    );
    Ok(())
}

/// Fails on its fifth frame.
struct Failing(u32);

impl Sink for Failing {
    fn frame(&mut self, _a: &FrameAnalysis) -> Result<(), PipelineError> {
        self.0 += 1;
        if self.0 == 5 {
            return Err(PipelineError::Sink {
                name: "failing".into(),
                source: "disk full".into(),
            });
        }
        Ok(())
    }
    fn finish(&mut self, _run: &RunArtifacts) -> Result<SinkOutput, PipelineError> {
        Ok(SinkOutput::default())
    }
}

#[test]
fn a_failing_sink_stops_the_run_and_leaves_no_files() -> TestResult {
    let dir = tempfile::tempdir()?;
    let err = Pipeline::builder(Box::new(car_clip(12, 25.0)), truth_detector(None))
        .progress(Progress::Quiet)
        .output_dir(dir.path())
        .videos(false)
        .sink(Box::new(Failing(0)))
        .build()?
        .run()
        .err()
        .ok_or("the run should fail")?;
    assert_eq!(err.to_string(), "output failing: disk full");
    let left: Vec<_> = std::fs::read_dir(dir.path())?.collect();
    assert!(left.is_empty(), "files left behind: {left:?}");
    Ok(())
}

#[test]
fn outputs_are_readable_by_others_like_any_file() -> TestResult {
    let dir = tempfile::tempdir()?;
    Pipeline::builder(Box::new(car_clip(4, 25.0)), truth_detector(None))
        .progress(Progress::Quiet)
        .output_dir(dir.path())
        .videos(false)
        .build()?
        .run()?;
    // The mode any program's new file gets under this process's umask (0644 under 022).
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let plain = dir.path().join("plain");
        std::fs::write(&plain, b"")?;
        let expected = std::fs::metadata(&plain)?.permissions().mode() & 0o777;
        for name in [OutputFiles::TRACKS, OutputFiles::MOT, OutputFiles::REPORT] {
            let mode = std::fs::metadata(dir.path().join(name))?
                .permissions()
                .mode();
            assert_eq!(mode & 0o777, expected, "{name}");
        }
    }
    Ok(())
}

#[test]
fn runs_longer_than_an_hour_are_charted_per_minute() -> TestResult {
    // One frame a second: 3700 frames are an hour and a bit of video.
    for (frames, per) in [(600u64, "per second"), (3700, "per minute")] {
        let dir = tempfile::tempdir()?;
        Pipeline::builder(Box::new(car_clip(frames, 1.0)), truth_detector(None))
            .progress(Progress::Quiet)
            .output_dir(dir.path())
            .videos(false)
            .build()?
            .run()?;
        let svg = std::fs::read_to_string(dir.path().join("counts.svg"))?;
        assert!(
            svg.contains(&format!("Road users {per}")),
            "{frames} frames"
        );
        // The CSV stays per second.
        let rows = std::fs::read_to_string(dir.path().join(OutputFiles::TIMESERIES))?
            .lines()
            .count();
        assert_eq!(rows as u64, frames + 1, "{frames} frames");
    }
    Ok(())
}

/// A run that ends by itself leaves the caller's stop flag alone: `serve` reuses its Ctrl-C flag
/// after the run (the next signal must be a stop, not the "second Ctrl-C" abort).
#[test]
fn a_finished_run_does_not_set_the_callers_stop_flag() -> TestResult {
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let summary = Pipeline::builder(Box::new(car_clip(5, 25.0)), truth_detector(None))
        .progress(Progress::Quiet)
        .stop_flag(Arc::clone(&stop))
        .build()?
        .run()?;
    assert_eq!(summary.frames, 5);
    assert!(!summary.interrupted);
    assert!(!stop.load(std::sync::atomic::Ordering::SeqCst));
    Ok(())
}
