//! What several pipeline tests share: a clip of blank frames that carry where a box "truly"
//! is, and a detector that sees exactly that.
// Each test binary compiles this module and uses part of it.
#![allow(dead_code)]

use std::sync::{Arc, Mutex};
use traffic_detect::{BBox, Detection, RoadUserClass};
use traffic_net::pipeline::{DetectorError, FnDetector, FrameDetector};
use traffic_net::video::{Frame, FrameSource, VideoError, VideoInfo};

/// Blank `width`×`height` frames, frame `i` carrying `truth(i)` as its ground truth.
pub struct BoxClip {
    info: VideoInfo,
    next: u64,
    truth: fn(u64, f64) -> BBox,
    speed_px: f64,
    name: &'static str,
}

impl BoxClip {
    /// `frames` frames at `fps`; frame `i`'s box is `truth(i, speed_px)`.
    pub fn new(
        name: &'static str,
        [width, height]: [u32; 2],
        fps: f64,
        frames: u64,
        truth: fn(u64, f64) -> BBox,
        speed_px: f64,
    ) -> Self {
        let info = VideoInfo {
            width,
            height,
            fps,
            frame_count: Some(frames),
            duration_s: None,
        };
        Self {
            info,
            next: 0,
            truth,
            speed_px,
            name,
        }
    }
}

impl FrameSource for BoxClip {
    fn info(&self) -> &VideoInfo {
        &self.info
    }
    fn next_frame(&mut self) -> Result<Option<Frame>, VideoError> {
        if Some(self.next) == self.info.frame_count {
            return Ok(None);
        }
        let i = self.next;
        self.next += 1;
        let image = Arc::new(image::RgbImage::new(self.info.width, self.info.height));
        Ok(Some(
            Frame::new(i, i as f64 / self.info.fps, image).with_ground_truth(Arc::new((self
                .truth)(
                i,
                self.speed_px,
            ))),
        ))
    }
    fn name(&self) -> String {
        self.name.into()
    }
}

/// Detects the frame's true box as a car; records the frames it was asked about in `seen`.
pub fn truth_detector(seen: Option<Arc<Mutex<Vec<u64>>>>) -> Box<dyn FrameDetector> {
    Box::new(FnDetector::new("truth", move |frame: &Frame| {
        if let Some(Ok(mut s)) = seen.as_ref().map(|s| s.lock()) {
            s.push(frame.index);
        }
        let b = frame
            .ground_truth_as::<BBox>()
            .ok_or_else(|| DetectorError::other("no truth"))?;
        Ok(vec![Detection::new(*b, 0.9, RoadUserClass::Car)])
    }))
}
