//! One detector for several cameras: a [`SharedDetector`] runs one detector (one ONNX Runtime
//! session, one set of weights in memory) on a thread of its own and hands out
//! [`SharedDetectorHandle`]s, one per camera's [`super::Pipeline`]. Requests that wait while an
//! inference runs go into the next inference call together, so with many cameras the model
//! sees large batches without any camera waiting for the others.

use super::{DetectorError, FrameDetector};
use crate::video::Frame;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::time::Instant;
use traffic_detect::Detection;

/// One camera's frames waiting for detection, and where the answer goes.
struct Request {
    frames: Vec<Frame>,
    reply: SyncSender<Result<Vec<Vec<Detection>>, DetectorError>>,
}

/// What the detector thread did, for a benchmark's or a report's figures.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SharedDetectorStats {
    /// Inference calls made.
    pub calls: u64,
    /// Frames detected.
    pub frames: u64,
    /// Requests (one camera's batch each) served.
    pub requests: u64,
}

impl SharedDetectorStats {
    /// Mean frames per inference call.
    pub fn mean_batch(&self) -> f64 {
        self.frames as f64 / self.calls.max(1) as f64
    }
}

/// A detector served to several pipelines of one process, batching their frames across cameras.
///
/// ```
/// use traffic_net::pipeline::{FnDetector, FrameDetector, SharedDetector};
/// use traffic_net::video::Frame;
/// use std::sync::Arc;
/// let detector = FnDetector::new("nothing", |_frame: &Frame| Ok(Vec::new()));
/// let shared = SharedDetector::new(Box::new(detector), 8)?;
/// // One handle per camera, each a `FrameDetector` for `Pipeline::builder`.
/// let (mut cam_a, mut cam_b) = (shared.handle(), shared.handle());
/// let frame = Frame::new(0, 0.0, Arc::new(image::RgbImage::new(64, 48)));
/// assert_eq!(cam_a.detect_batch(&[frame.clone()])?.len(), 1);
/// assert_eq!(cam_b.detect_batch(&[frame])?.len(), 1);
/// # Ok::<(), traffic_net::pipeline::DetectorError>(())
/// ```
pub struct SharedDetector {
    requests: SyncSender<Request>,
    /// Nanoseconds the detector thread has spent in inference calls.
    busy_ns: Arc<AtomicU64>,
    name: String,
    camera_batch: usize,
    thread: Option<std::thread::JoinHandle<SharedDetectorStats>>,
}

impl SharedDetector {
    /// Starts the thread that owns `detector`; one inference call takes the frames of every
    /// request waiting, whole requests, up to `max_batch_frames` frames (at least one request).
    /// Each handle asks for `detector.batch_size()` frames of its camera at a time.
    ///
    /// # Errors
    /// [`DetectorError::Other`] when the thread cannot be started.
    pub fn new(
        detector: Box<dyn FrameDetector>,
        max_batch_frames: usize,
    ) -> Result<Self, DetectorError> {
        let name = detector.name();
        let camera_batch = detector.batch_size().max(1);
        // Room for one request per camera of a large node: a handle waits for its answer
        // anyway, so the queue never holds more than one request per camera.
        let (requests, rx) = sync_channel::<Request>(64);
        let max_batch_frames = max_batch_frames.max(1);
        let busy_ns = Arc::new(AtomicU64::new(0));
        let busy = Arc::clone(&busy_ns);
        let thread = std::thread::Builder::new()
            .name("shared-detect".into())
            .spawn(move || serve(detector, &rx, max_batch_frames, &busy))
            .map_err(DetectorError::other)?;
        Ok(Self {
            requests,
            busy_ns,
            name,
            camera_batch,
            thread: Some(thread),
        })
    }

    /// A detector for one more camera; any number may be taken, from any thread.
    pub fn handle(&self) -> SharedDetectorHandle {
        SharedDetectorHandle {
            requests: self.requests.clone(),
            name: format!("{} (shared)", self.name),
            batch_size: self.camera_batch,
            busy_ns: Arc::clone(&self.busy_ns),
            load_since: (Instant::now(), self.busy_ns.load(Ordering::Relaxed)),
        }
    }

    /// Waits until every handle is dropped (every pipeline using it finished) and returns what
    /// the detector thread did. Dropping the `SharedDetector` instead lets the thread end by
    /// itself with the last handle.
    pub fn finish(self) -> SharedDetectorStats {
        let Self {
            requests, thread, ..
        } = self;
        // The thread ends when the last sender is gone: ours now, the handles' when they drop.
        drop(requests);
        thread.and_then(|t| t.join().ok()).unwrap_or_default()
    }
}

/// The detector thread: block for one request, add every request already waiting, run them
/// as one batch, answer each with its share.
fn serve(
    mut detector: Box<dyn FrameDetector>,
    rx: &Receiver<Request>,
    max_batch_frames: usize,
    busy_ns: &AtomicU64,
) -> SharedDetectorStats {
    let mut stats = SharedDetectorStats::default();
    let mut carried: Option<Request> = None;
    loop {
        let first = match carried.take() {
            Some(r) => r,
            None => match rx.recv() {
                Ok(r) => r,
                Err(_) => return stats,
            },
        };
        let mut batch = vec![first];
        let mut frames: usize = batch[0].frames.len();
        while frames < max_batch_frames {
            match rx.try_recv() {
                Ok(r) if frames + r.frames.len() <= max_batch_frames => {
                    frames += r.frames.len();
                    batch.push(r);
                }
                Ok(r) => {
                    carried = Some(r);
                    break;
                }
                Err(_) => break,
            }
        }
        let all: Vec<Frame> = batch
            .iter()
            .flat_map(|r| r.frames.iter().cloned())
            .collect();
        stats.calls += 1;
        stats.frames += all.len() as u64;
        stats.requests += batch.len() as u64;
        let t0 = Instant::now();
        let result = detector.detect_batch(&all);
        busy_ns.fetch_add(
            u64::try_from(t0.elapsed().as_nanos()).unwrap_or(u64::MAX),
            Ordering::Relaxed,
        );
        match result {
            Ok(dets) if dets.len() == all.len() => {
                let mut dets = dets.into_iter();
                for r in batch {
                    let share: Vec<Vec<Detection>> = dets.by_ref().take(r.frames.len()).collect();
                    // A camera that stopped waiting (its pipeline failed) needs no answer.
                    let _ = r.reply.send(Ok(share));
                }
            }
            Ok(dets) => {
                for r in batch {
                    let _ = r.reply.send(Err(DetectorError::ResultCount {
                        results: dets.len(),
                        frames: all.len(),
                    }));
                }
            }
            Err(e) => {
                // The error is one value; every camera of the batch learns what it said.
                let text = e.to_string();
                let mut first = Some(e);
                for r in batch {
                    let err = first
                        .take()
                        .unwrap_or_else(|| DetectorError::other(text.clone()));
                    let _ = r.reply.send(Err(err));
                }
            }
        }
    }
}

/// One camera's access to a [`SharedDetector`]: a [`FrameDetector`] for
/// [`super::Pipeline::builder`].
pub struct SharedDetectorHandle {
    requests: SyncSender<Request>,
    name: String,
    batch_size: usize,
    busy_ns: Arc<AtomicU64>,
    /// When [`FrameDetector::shared_load`] was last asked, and the busy time then.
    load_since: (Instant, u64),
}

impl Clone for SharedDetectorHandle {
    fn clone(&self) -> Self {
        Self {
            requests: self.requests.clone(),
            name: self.name.clone(),
            batch_size: self.batch_size,
            busy_ns: Arc::clone(&self.busy_ns),
            load_since: (Instant::now(), self.busy_ns.load(Ordering::Relaxed)),
        }
    }
}

impl FrameDetector for SharedDetectorHandle {
    fn detect_batch(&mut self, frames: &[Frame]) -> Result<Vec<Vec<Detection>>, DetectorError> {
        if frames.is_empty() {
            return Ok(Vec::new());
        }
        let (reply, answer) = sync_channel(1);
        let gone = || DetectorError::other("the shared detector's thread has ended");
        self.requests
            .send(Request {
                frames: frames.to_vec(),
                reply,
            })
            .map_err(|_| gone())?;
        answer.recv().map_err(|_| gone())?
    }

    fn batch_size(&self) -> usize {
        self.batch_size
    }

    fn name(&self) -> String {
        self.name.clone()
    }

    fn shared_load(&mut self) -> Option<f64> {
        let (then, busy_then) = self.load_since;
        let now = (Instant::now(), self.busy_ns.load(Ordering::Relaxed));
        self.load_since = now;
        let wall = now.0.saturating_duration_since(then).as_secs_f64();
        (wall > 0.0).then(|| now.1.saturating_sub(busy_then) as f64 * 1e-9 / wall)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::FnDetector;
    use std::sync::{Arc, Mutex};
    use traffic_detect::{BBox, RoadUserClass};

    /// Detections that depend only on the frame: its index and the image's first pixel (the
    /// camera), so every answer can be checked against the detector run alone.
    fn expected(frame: &Frame) -> Vec<Detection> {
        let camera = f64::from(frame.image.get_pixel(0, 0).0[0]);
        (0..(frame.index % 3))
            .map(|k| {
                let x = 10.0 * frame.index as f64 + camera + k as f64;
                Detection::new(
                    BBox::new(x, camera, x + 5.0, camera + 9.0),
                    0.5,
                    RoadUserClass::Car,
                )
            })
            .collect()
    }

    fn frame(camera: u8, index: u64) -> Frame {
        let image = image::RgbImage::from_pixel(8, 8, image::Rgb([camera, 0, 0]));
        Frame::new(index, index as f64 / 25.0, Arc::new(image))
    }

    /// Records the size of every inference call.
    struct Counting<D>(D, Arc<Mutex<Vec<usize>>>);

    impl<D: FrameDetector> FrameDetector for Counting<D> {
        fn detect_batch(&mut self, f: &[Frame]) -> Result<Vec<Vec<Detection>>, DetectorError> {
            if let Ok(mut c) = self.1.lock() {
                c.push(f.len());
            }
            self.0.detect_batch(f)
        }
        fn batch_size(&self) -> usize {
            2
        }
        fn name(&self) -> String {
            self.0.name()
        }
    }

    #[test]
    fn waiting_requests_of_several_cameras_go_into_one_call() {
        // Six cameras' requests of 2 frames queued before the detector thread looks: with at
        // most 8 frames per call, 4 requests go into the first call and 2 into the second.
        let calls = Arc::new(Mutex::new(Vec::new()));
        let detector = Counting(
            FnDetector::new("deterministic", |f: &Frame| Ok(expected(f))),
            Arc::clone(&calls),
        );
        let (tx, rx) = sync_channel(16);
        let answers: Vec<_> = (1..=6u8)
            .map(|camera| {
                let frames = vec![frame(camera, 4), frame(camera, 5)];
                let want: Vec<_> = frames.iter().map(expected).collect();
                let (reply, answer) = sync_channel(1);
                tx.send(Request { frames, reply }).unwrap();
                (answer, want)
            })
            .collect();
        drop(tx);
        let stats = serve(Box::new(detector), &rx, 8, &AtomicU64::new(0));
        assert_eq!(*calls.lock().unwrap(), vec![8, 4]);
        assert_eq!(
            stats,
            SharedDetectorStats {
                calls: 2,
                frames: 12,
                requests: 6
            }
        );
        for (answer, want) in answers {
            assert_eq!(answer.recv().unwrap().unwrap(), want);
        }
    }

    #[test]
    fn every_camera_gets_the_detections_it_would_get_alone() {
        let calls = Arc::new(Mutex::new(Vec::new()));
        let detector = Counting(
            FnDetector::new("deterministic", |f: &Frame| Ok(expected(f))),
            Arc::clone(&calls),
        );
        let shared = SharedDetector::new(Box::new(detector), 16).unwrap();
        let workers: Vec<_> = (1..=6u8)
            .map(|camera| {
                let mut handle = shared.handle();
                std::thread::spawn(move || {
                    assert_eq!(handle.batch_size(), 2);
                    let mut mismatches = 0;
                    for start in (0..60).step_by(2) {
                        let frames = [frame(camera, start), frame(camera, start + 1)];
                        let got = handle.detect_batch(&frames).unwrap();
                        let want: Vec<_> = frames.iter().map(expected).collect();
                        mismatches += usize::from(got != want);
                    }
                    mismatches
                })
            })
            .collect();
        let mismatches: usize = workers.into_iter().map(|w| w.join().unwrap()).sum();
        assert_eq!(mismatches, 0);
        let stats = shared.finish();
        assert_eq!((stats.frames, stats.requests), (6 * 60, 6 * 30));
        let sizes = calls.lock().unwrap().clone();
        assert_eq!(sizes.len() as u64, stats.calls);
        // Whole requests only, never over the limit.
        assert!(sizes.iter().all(|&n| n <= 16 && n % 2 == 0), "{sizes:?}");
    }

    #[test]
    fn a_failed_call_fails_every_camera_in_it_and_the_detector_goes_on() {
        let detector = FnDetector::new("fails on frame 13", |f: &Frame| {
            if f.index == 13 {
                Err(DetectorError::other("frame 13 is unreadable"))
            } else {
                Ok(expected(f))
            }
        });
        let shared = SharedDetector::new(Box::new(detector), 4).unwrap();
        let mut h = shared.handle();
        let err = h.detect_batch(&[frame(1, 12), frame(1, 13)]).unwrap_err();
        assert_eq!(err.to_string(), "frame 13 is unreadable");
        assert_eq!(
            h.detect_batch(&[frame(1, 14)]).unwrap(),
            vec![expected(&frame(1, 14))]
        );
        assert_eq!(h.name(), "fails on frame 13 (shared)");
        drop(h);
        assert_eq!(shared.finish().calls, 2);
    }

    #[test]
    fn every_handle_sees_the_whole_sessions_load() -> Result<(), DetectorError> {
        // A detector busy 20 ms a call; one camera keeps it busy, the other only asks.
        let slow = FnDetector::new("slow", |_f: &Frame| {
            std::thread::sleep(std::time::Duration::from_millis(20));
            Ok(Vec::new())
        });
        let shared = SharedDetector::new(Box::new(slow), 1)?;
        let (mut busy, mut watching) = (shared.handle(), shared.handle());
        watching.shared_load();
        for k in 0..10 {
            busy.detect_batch(&[frame(0, k)])?;
        }
        let while_busy = watching.shared_load().unwrap_or(0.0);
        std::thread::sleep(std::time::Duration::from_millis(300));
        let idle = watching.shared_load().unwrap_or(1.0);
        assert!(while_busy > 0.5, "{while_busy}");
        assert!(idle < 0.1, "{idle}");
        // A detector used by one pipeline alone has no shared load.
        let mut alone = FnDetector::new("alone", |_f: &Frame| Ok(Vec::new()));
        assert_eq!(alone.shared_load(), None);
        Ok(())
    }
}
