//! Several cameras per node: a detection stride (the detector sees every n-th frame, the
//! tracker predicts the others) and one shared detector serving several pipelines at once.

use std::sync::mpsc::{Sender, channel};
use std::sync::{Arc, Mutex};
use traffic_detect::{BBox, Detection, RoadUserClass};
use traffic_net::pipeline::{
    DetectorError, FnDetector, FrameAnalysis, FrameDetector, Pipeline, PipelineError, Progress,
    RunArtifacts, SharedDetector, Sink, SinkOutput,
};
use traffic_net::video::Frame;

type TestResult = Result<(), Box<dyn std::error::Error>>;

mod support;
use support::{BoxClip, truth_detector};

/// A car crossing a blank 320×96 camera at `speed_px` pixels per frame.
fn car_box(frame: u64, speed_px: f64) -> BBox {
    let x = 5.0 + speed_px * frame as f64;
    BBox::new(x, 30.0, x + 24.0, 48.0)
}

fn camera(frames: u64, speed_px: f64) -> BoxClip {
    BoxClip::new("camera", [320, 96], 25.0, frames, car_box, speed_px)
}

/// One frame as a sink saw it: index, whether the detector ran, the reported tracks' ids and
/// boxes, and their frames since a detection.
type Seen = (u64, bool, Vec<(u64, [i64; 4], u32)>);

struct Recorder {
    frames: Vec<Seen>,
    done: Sender<Vec<Seen>>,
}

impl Sink for Recorder {
    fn frame(&mut self, a: &FrameAnalysis) -> Result<(), PipelineError> {
        // Boxes to 1/1000 px, so two runs compare exactly without float noise in the assert.
        let tracks = a
            .tracks
            .iter()
            .map(|t| {
                let b = t.bbox;
                let q = |v: f64| (v * 1000.0).round() as i64;
                (
                    t.id,
                    [q(b.x1), q(b.y1), q(b.x2), q(b.y2)],
                    t.time_since_update,
                )
            })
            .collect();
        self.frames.push((a.frame.index, a.detector_ran, tracks));
        Ok(())
    }
    fn finish(&mut self, _: &RunArtifacts) -> Result<SinkOutput, PipelineError> {
        let _ = self.done.send(std::mem::take(&mut self.frames));
        Ok(SinkOutput::default())
    }
}

/// Runs one camera to the end with `detector`; returns what its sink saw.
fn run(
    camera: BoxClip,
    detector: Box<dyn FrameDetector>,
    detect_every: u64,
) -> Result<Vec<Seen>, Box<dyn std::error::Error + Send + Sync>> {
    let (tx, rx) = channel();
    Pipeline::builder(Box::new(camera), detector)
        .progress(Progress::Quiet)
        .detect_every(detect_every)
        .sink(Box::new(Recorder {
            frames: Vec::new(),
            done: tx,
        }))
        .build()?
        .run()?;
    Ok(rx.recv()?)
}

#[test]
fn with_a_stride_the_detector_sees_every_nth_frame_and_tracks_go_on_between() -> TestResult {
    let seen = Arc::new(Mutex::new(Vec::new()));
    let frames = run(camera(30, 4.0), truth_detector(Some(Arc::clone(&seen))), 3)
        .map_err(|e| e.to_string())?;
    let detected: Vec<u64> = seen.lock().map_err(|e| e.to_string())?.clone();
    assert_eq!(detected, (0..30).step_by(3).collect::<Vec<u64>>());
    assert_eq!(frames.len(), 30);
    for (index, ran, tracks) in &frames {
        assert_eq!(*ran, index % 3 == 0, "frame {index}");
        // One car, one id, reported on every frame: detected, or predicted 1–2 frames on.
        assert_eq!(tracks.len(), 1, "frame {index}");
        let (id, bbox, since) = tracks[0];
        assert_eq!((id, u64::from(since)), (1, index % 3), "frame {index}");
        // From the 4th detection on the filter has the car's velocity: a predicted box is
        // within a pixel of where the car truly is.
        if *index >= 10 {
            let truth = car_box(*index, 4.0);
            assert!(
                (bbox[0] as f64 / 1000.0 - truth.x1).abs() < 1.0,
                "frame {index}: {bbox:?} vs {truth:?}"
            );
        }
    }
    Ok(())
}

/// At a stride longer than the tracker's default `max_age` (8 frames), one missed detection
/// must not end a track: the default tracker keeps it for two strides.
#[test]
fn at_a_long_stride_a_track_survives_one_missed_detection() -> TestResult {
    let detector = Box::new(FnDetector::new(
        "truth, missing frame 30",
        |frame: &Frame| {
            let b = frame
                .ground_truth_as::<BBox>()
                .ok_or_else(|| DetectorError::other("no truth"))?;
            Ok(if frame.index == 30 {
                Vec::new()
            } else {
                vec![Detection::new(*b, 0.9, RoadUserClass::Car)]
            })
        },
    ));
    let frames = run(camera(60, 2.0), detector, 10).map_err(|e| e.to_string())?;
    let ids: std::collections::BTreeSet<u64> = frames
        .iter()
        .filter(|(index, _, _)| *index >= 20)
        .flat_map(|(_, _, tracks)| tracks.iter().map(|t| t.0))
        .collect();
    assert_eq!(ids, [1].into(), "{frames:?}");
    // Detected again at frame 40, 20 frames after its last detection, as the same road user.
    let (_, ran, at_40) = &frames[40];
    assert!(*ran);
    assert_eq!(
        at_40.iter().map(|t| (t.0, t.2)).collect::<Vec<_>>(),
        [(1, 0)]
    );
    Ok(())
}

#[test]
fn a_stride_of_one_is_the_plain_pipeline() -> TestResult {
    let (a, b) = (Arc::default(), Arc::default());
    let plain = run(camera(20, 3.0), truth_detector(Some(a)), 1).map_err(|e| e.to_string())?;
    let default = {
        let (tx, rx) = channel();
        Pipeline::builder(Box::new(camera(20, 3.0)), truth_detector(Some(b)))
            .progress(Progress::Quiet)
            .sink(Box::new(Recorder {
                frames: Vec::new(),
                done: tx,
            }))
            .build()?
            .run()?;
        rx.recv()?
    };
    assert_eq!(plain, default);
    assert!(plain.iter().all(|(_, ran, t)| *ran && t.len() == 1));
    Ok(())
}

#[test]
fn cameras_on_one_shared_detector_see_what_they_would_see_alone() -> TestResult {
    // Four cameras with cars of different speeds, each alone on its own detector, then all
    // at once on one shared detector (in threads, so their requests meet in batches).
    let speeds = [2.0, 3.0, 5.0, 7.0];
    let alone: Vec<Vec<Seen>> = speeds
        .iter()
        .map(|&v| run(camera(40, v), truth_detector(Some(Arc::default())), 2))
        .collect::<Result<_, _>>()
        .map_err(|e| e.to_string())?;
    let calls = Arc::new(Mutex::new(Vec::new()));
    let shared = SharedDetector::new(truth_detector(Some(Arc::clone(&calls))), 8)?;
    let threads: Vec<_> = speeds
        .iter()
        .map(|&v| {
            let handle = shared.handle();
            std::thread::spawn(move || run(camera(40, v), Box::new(handle), 2))
        })
        .collect();
    let together: Vec<Vec<Seen>> = threads
        .into_iter()
        .map(|t| t.join().map_err(|_| "camera thread panicked")?)
        .collect::<Result<_, _>>()
        .map_err(|e| e.to_string())?;
    assert_eq!(together, alone);
    let stats = shared.finish();
    // 4 cameras × 20 detected frames (stride 2 of 40), in whatever batches they met.
    assert_eq!(stats.frames, 80);
    assert_eq!(calls.lock().map_err(|e| e.to_string())?.len(), 80);
    Ok(())
}

/// A live camera (the clip paced at its 25 fps) with `detector` and an automatic stride up to
/// 4: the run's summary and what its sink saw.
fn live_auto_stride(
    detector: Box<dyn FrameDetector>,
) -> Result<(traffic_net::RunSummary, Vec<Seen>), Box<dyn std::error::Error + Send + Sync>> {
    let (tx, rx) = channel();
    let source = traffic_net::video::paced(Box::new(camera(110, 2.0)));
    let summary = Pipeline::builder(source, detector)
        .progress(Progress::Quiet)
        .auto_stride(Some(4))
        .sink(Box::new(Recorder {
            frames: Vec::new(),
            done: tx,
        }))
        .build()?
        .run()?;
    Ok((summary, rx.recv()?))
}

#[test]
fn an_automatic_stride_keeps_a_camera_on_a_slow_detector_in_real_time() -> TestResult {
    // 60 ms a frame behind a 25 fps camera (40 ms a frame): at stride 1 the frames come later
    // and later; at stride 2 the detector needs 30 ms a frame and keeps up. The same camera on
    // a detector with time to spare keeps stride 1. Both run at once (4.4 s of video each).
    let slow = std::thread::spawn(|| {
        let truth = truth_detector(None);
        let truth = Mutex::new(truth);
        let detector = FnDetector::new("slow truth", move |frame: &Frame| {
            std::thread::sleep(std::time::Duration::from_millis(60));
            let mut d = truth.lock().map_err(|_| DetectorError::other("poisoned"))?;
            Ok(d.detect_batch(std::slice::from_ref(frame))?.remove(0))
        });
        live_auto_stride(Box::new(detector)).map_err(|e| e.to_string())
    });
    let (fast, fast_seen) = live_auto_stride(truth_detector(None)).map_err(|e| e.to_string())?;
    let (slow, slow_seen) = slow.join().map_err(|_| "slow camera panicked")??;

    assert_eq!((fast.frames, fast.detected_frames), (110, 110));
    assert!(
        !fast.notes.iter().any(|n| n.contains("detection stride")),
        "{:?}",
        fast.notes
    );
    assert!(fast_seen.iter().all(|(_, ran, _)| *ran));

    assert_eq!(slow.frames, 110);
    let note = slow
        .notes
        .iter()
        .find(|n| n.contains("detection stride chosen to keep real time"))
        .ok_or_else(|| format!("no stride note in {:?}", slow.notes))?;
    // Raised once 0.5 s behind, which takes 26 frames (20 ms later each): frames 0–26 or so
    // detected, then every second of the rest (42) at most.
    assert!(
        slow.detected_frames <= 28 + 42 && slow.detected_frames >= 110 / 4,
        "{} frames detected; {note}",
        slow.detected_frames
    );
    // Every frame reported the car, under one id: the tracker predicts across the stride.
    assert_eq!(slow_seen.len(), 110);
    for (index, _, tracks) in slow_seen.iter().skip(3) {
        assert_eq!(
            tracks.iter().map(|t| t.0).collect::<Vec<_>>(),
            [1],
            "frame {index}"
        );
    }
    Ok(())
}
