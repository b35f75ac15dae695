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

pub mod demo;
pub mod output;
pub mod pipeline;
pub mod render;
pub mod report;
pub mod video;

pub use pipeline::{Pipeline, PipelineBuilder, PipelineError, RunOutcome, RunSummary};
