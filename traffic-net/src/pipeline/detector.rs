//! The detection stage: anything that turns a batch of frames into detections.

use super::DetectorError;
use crate::video::Frame;
use std::collections::HashMap;
use std::path::Path;
use traffic_detect::{Detection, RoadUserClass};

/// A detector the pipeline can drive: called with batches of consecutive frames.
pub trait FrameDetector: Send {
    /// Detections for each frame of `frames`, in order (one `Vec` per frame).
    fn detect_batch(&mut self, frames: &[Frame]) -> Result<Vec<Vec<Detection>>, DetectorError>;
    /// How many frames to hand over at once (1 = no batching).
    fn batch_size(&self) -> usize {
        1
    }
    /// A name for the report (model file, "simulated", …).
    fn name(&self) -> String;
    /// When other pipelines use the same detector too: the share of the wall time it has
    /// been busy since the last call (a [`super::SharedDetectorHandle`] answers for the whole
    /// session), so a pipeline choosing its stride ([`super::PipelineBuilder::auto_stride`])
    /// knows the others' demand. `None` (the default): this pipeline is its only user.
    fn shared_load(&mut self) -> Option<f64> {
        None
    }
}

/// Detections read from a MOTChallenge `det.txt` (frames counted from 1 = source frame 0), for
/// re-running the analytics without a model.
pub struct PrecomputedDetector {
    name: String,
    by_frame: HashMap<u64, Vec<Detection>>,
}

impl PrecomputedDetector {
    /// Reads `path`; every box gets class `class` (det.txt carries no class) and its confidence
    /// as the score (boxes with a negative confidence get 1).
    pub fn from_mot_file(path: &Path, class: RoadUserClass) -> Result<Self, DetectorError> {
        let seq = traffic_track::MotSequence::read_detections(path)?;
        let mut by_frame: HashMap<u64, Vec<Detection>> = HashMap::new();
        for row in seq.rows() {
            let frame = u64::from(row.frame.max(1)) - 1;
            by_frame
                .entry(frame)
                .or_default()
                .push(row.to_detection(class));
        }
        Ok(Self {
            name: format!("detections from {}", path.display()),
            by_frame,
        })
    }
}

impl FrameDetector for PrecomputedDetector {
    fn detect_batch(&mut self, frames: &[Frame]) -> Result<Vec<Vec<Detection>>, DetectorError> {
        Ok(frames
            .iter()
            .map(|f| self.by_frame.remove(&f.index).unwrap_or_default())
            .collect())
    }

    fn name(&self) -> String {
        self.name.clone()
    }
}

/// A detector from a closure (tests, simulated detectors).
pub struct FnDetector<F> {
    name: String,
    detect: F,
}

impl<F> FnDetector<F>
where
    F: FnMut(&Frame) -> Result<Vec<Detection>, DetectorError> + Send,
{
    /// Wraps `detect`, called once per frame.
    pub fn new(name: &str, detect: F) -> Self {
        Self {
            name: name.into(),
            detect,
        }
    }
}

impl<F> FrameDetector for FnDetector<F>
where
    F: FnMut(&Frame) -> Result<Vec<Detection>, DetectorError> + Send,
{
    fn detect_batch(&mut self, frames: &[Frame]) -> Result<Vec<Vec<Detection>>, DetectorError> {
        frames.iter().map(|f| (self.detect)(f)).collect()
    }

    fn name(&self) -> String {
        self.name.clone()
    }
}

/// The ONNX Runtime detector of `traffic-detect`, fed batches of frames.
#[cfg(feature = "onnx")]
pub struct OnnxFrameDetector {
    detector: traffic_detect::OnnxDetector,
    name: String,
    batch_size: usize,
}

#[cfg(feature = "onnx")]
impl OnnxFrameDetector {
    /// Wraps `detector`; `batch_size` frames go into one inference call (the detector splits
    /// batches its model cannot take).
    pub fn new(detector: traffic_detect::OnnxDetector, name: &str, batch_size: usize) -> Self {
        Self {
            detector,
            name: name.into(),
            batch_size: batch_size.max(1),
        }
    }
}

#[cfg(feature = "onnx")]
impl FrameDetector for OnnxFrameDetector {
    fn detect_batch(&mut self, frames: &[Frame]) -> Result<Vec<Vec<Detection>>, DetectorError> {
        let images: Vec<&image::RgbImage> = frames.iter().map(|f| f.image.as_ref()).collect();
        Ok(self.detector.detect_batch(&images)?)
    }

    fn batch_size(&self) -> usize {
        self.batch_size
    }

    fn name(&self) -> String {
        self.name.clone()
    }
}
