//! MOMCT, the multi-object multi-class tracker of Traffic-Net: SORT's Kalman box tracker with
//! the road user's one-hot class vector in the filter state, so that detector class flicker
//! neither breaks a track nor flips its class. The crate also reads and writes MOTChallenge
//! files and computes MOT metrics with py-motmetrics' definitions.
//!
//! # Examples
//!
//! Minimal: track detections frame by frame.
//!
//! ```
//! use traffic_detect::{BBox, Detection, RoadUserClass};
//! use traffic_track::Tracker;
//!
//! let mut tracker = Tracker::new();
//! for frame in 0..5 {
//!     let x = 100.0 + 4.0 * frame as f64;
//!     let car = Detection::new(BBox::new(x, 50.0, x + 60.0, 90.0), 0.9, RoadUserClass::Car);
//!     let tracks = tracker.update(&[car]);
//!     assert_eq!(tracks.len(), 1);
//!     assert_eq!(tracks[0].id, 1);
//!     assert_eq!(tracks[0].class, RoadUserClass::Car);
//! }
//! ```
//!
//! Configured: a builder with MOMCT's options, and the class vector smoothing a detector that
//! calls the same car a pickup truck on every third frame.
//!
//! ```
//! use traffic_detect::{BBox, Detection, RoadUserClass};
//! use traffic_track::Tracker;
//!
//! let mut tracker = Tracker::builder()
//!     .max_age(5)
//!     .min_hits(2)
//!     .iou_threshold(0.3)
//!     .class_vector(true)
//!     .build()?;
//! let mut ids = Vec::new();
//! for frame in 0..12 {
//!     let x = 100.0 + 3.0 * frame as f64;
//!     let class = if frame % 3 == 2 { RoadUserClass::PickupTruck } else { RoadUserClass::Car };
//!     for t in tracker.update(&[Detection::new(BBox::new(x, 50.0, x + 60.0, 90.0), 0.8, class)]) {
//!         assert_eq!(t.class, RoadUserClass::Car);
//!         ids.push(t.id);
//!     }
//! }
//! assert!(ids.iter().all(|&id| id == 1));
//! # Ok::<(), traffic_track::TrackError>(())
//! ```
//!
//! Advanced: run the SORT-compatible tracker on a MOTChallenge `det.txt`, write the results
//! atomically and score them against ground truth.
//!
//! ```
//! use traffic_detect::RoadUserClass;
//! use traffic_track::{metrics, mot::{self, MotSequence}, Tracker};
//!
//! let dir = tempfile::tempdir()?;
//! let det = MotSequence::parse_detections(
//!     "1,-1,10,10,20,40,0.9,-1,-1,-1\n2,-1,12,10,20,40,0.9,-1,-1,-1\n3,-1,14,10,20,40,0.8,-1,-1,-1\n",
//!     "det.txt",
//! )?;
//! let results = mot::track_sequence(&mut Tracker::sort_compatible(), &det, RoadUserClass::Pedestrian);
//! results.write(dir.path().join("result.txt"))?;
//! let gt = MotSequence::parse_with_ids(
//!     "1,1,10,10,20,40,1\n2,1,12,10,20,40,1\n3,1,14,10,20,40,1\n",
//!     "gt.txt",
//! )?;
//! let m = metrics::evaluate(&gt, &MotSequence::read_results(dir.path().join("result.txt"))?);
//! assert_eq!(m.mota, 1.0);
//! assert_eq!(m.idf1, 1.0);
//! let json = serde_json::to_string(&m)?; // py-motmetrics key names
//! assert!(json.contains("\"num_switches\":0"));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![deny(missing_docs)]

pub mod assignment;
mod error;
pub mod kalman;
pub mod metrics;
pub mod mot;
mod tracker;
mod trajectory;

pub use error::{Result, TrackError};
pub use metrics::{MotAccumulator, MotMetrics};
pub use mot::{MotRow, MotSequence, MotWriter};
pub use tracker::{Track, Tracker, TrackerBuilder};
pub use trajectory::{Trajectory, TrajectoryPoint};

/// The README's examples, compiled and run as doctests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
