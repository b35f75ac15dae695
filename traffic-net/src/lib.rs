//! Traffic-Net: video from a fixed traffic camera in, metric traffic information out (facade and CLI).
//! This crate wires the library crates (detection, tracking, calibration, BEV analytics, heat maps)
//! into one pipeline, reads video, and writes the files a traffic engineer uses.
//!
//! Reading a video (any file `ffmpeg` reads, a folder of numbered images, or an RTSP/HTTP stream):
//!
//! ```no_run
//! use traffic_net::video::{self, VideoOptions};
//! let options = VideoOptions { max_frames: Some(10), step: 2, ..Default::default() };
//! let mut source = video::open("street.mp4", &options)?;
//! println!("{}×{} at {} fps", source.info().width, source.info().height, source.info().fps);
//! while let Some(frame) = source.next_frame()? {
//!     println!("frame {} at {:.2} s", frame.index, frame.time_s);
//! }
//! # Ok::<(), traffic_net::video::VideoError>(())
//! ```
//!
//! Writing an output file atomically (temporary name, then rename):
//!
//! ```
//! let dir = tempfile::tempdir()?;
//! let path = dir.path().join("summary.txt");
//! traffic_net::output::write_atomic(&path, b"42 vehicles\n")?;
//! assert_eq!(std::fs::read_to_string(&path)?, "42 vehicles\n");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

//! The pipeline as a library: any [`video::FrameSource`] and any [`pipeline::FrameDetector`]
//! (here three blank frames and a detector that always sees the same car), tracked and counted:
//!
//! ```
//! use std::sync::Arc;
//! use traffic_detect::{BBox, Detection, RoadUserClass};
//! use traffic_net::pipeline::{FnDetector, Pipeline, Progress};
//! use traffic_net::video::{Frame, FrameSource, VideoError, VideoInfo};
//!
//! struct Blank { info: VideoInfo, next: u64 }
//! impl FrameSource for Blank {
//!     fn info(&self) -> &VideoInfo { &self.info }
//!     fn next_frame(&mut self) -> Result<Option<Frame>, VideoError> {
//!         if self.next == 5 { return Ok(None); }
//!         self.next += 1;
//!         let image = Arc::new(image::RgbImage::new(self.info.width, self.info.height));
//!         Ok(Some(Frame::new(self.next - 1, (self.next - 1) as f64 / 25.0, image)))
//!     }
//!     fn name(&self) -> String { "blank".into() }
//! }
//!
//! let info = VideoInfo { width: 64, height: 48, fps: 25.0, frame_count: Some(5), duration_s: None };
//! let car = Detection::new(BBox::new(10.0, 10.0, 30.0, 25.0), 0.9, RoadUserClass::Car);
//! let detector = FnDetector::new("fixed", move |_frame| Ok(vec![car.clone()]));
//! let summary = Pipeline::builder(Box::new(Blank { info, next: 0 }), Box::new(detector))
//!     .progress(Progress::Quiet)
//!     .build()?
//!     .run()?;
//! assert_eq!((summary.frames, summary.detections, summary.tracks), (5, 5, 1));
//! # Ok::<(), traffic_net::PipelineError>(())
//! ```

#![deny(missing_docs)]

pub mod counting;
#[cfg(feature = "demo")]
pub mod demo;
#[cfg(feature = "fleet")]
pub mod fleet;
pub mod messages;
pub mod output;
pub mod pipeline;
pub mod render;
pub mod report;
#[cfg(feature = "serve")]
pub mod serve;
pub mod video;

pub use pipeline::{Pipeline, PipelineBuilder, PipelineError, RunOutcome, RunSummary};

/// The README's examples, compiled and run as doctests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
