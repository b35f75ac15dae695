//! Bird's-eye-view analytics for one calibrated traffic camera: every tracked road user is mapped
//! to metres on the ground plane, where a constant-acceleration Kalman filter gives its speed, an
//! angle bounce filter its heading, class size priors its 3D box, and thresholds with hysteresis
//! its traffic states (parked, speeding, collision risk, congested).
//! The road region comes from seeded region growing on the satellite image (paper §3D
//! Environment Modelling and Traffic Analysis).
//! [`counting`] turns the road users into traffic counts: crossings of counting lines per lane and
//! direction, turning movements between zones, dwell, occupancy and queues, per interval.
//!
//! Beyond the paper: when `G` is the ground plane of a pinhole camera (square pixels, principal
//! point at the image centre), traffic-calib's [`CameraModel`](traffic_calib::CameraModel)
//! recovers that camera, and the analyser reads each 2D box as the projection of its class's
//! cuboid ([`BevCamera::fit_box`]) so the motion filter
//! runs on footprint centres rather than on the box's bottom centre, which drifts over a tall or
//! long vehicle's footprint as the perspective changes. Give it the boxes of the detections
//! (`TrackObservation::from(&track)` takes the box of the detection that updated the track), not
//! the tracker's smoothed ones.
//!
//! Map one camera pixel to metres (`G` = undistorted camera px → satellite px, ι = 0.05 m/px):
//!
//! ```
//! use traffic_bev::BevMapper;
//! use traffic_calib::{Homography, Point2, RadialDistortion};
//! let g = Homography::from_matrix(nalgebra::Matrix3::new(
//!     2.0, 0.0, 10.0, 0.0, 2.0, 5.0, 0.0, 0.0, 1.0))?;
//! let mapper = BevMapper::new(g, RadialDistortion::none(640, 480), 0.05)?;
//! let m = mapper.camera_to_metres(Point2::new(100.0, 50.0))?;
//! assert!((m.x - 10.5).abs() < 1e-9 && (m.y - 5.25).abs() < 1e-9);
//! # Ok::<(), traffic_bev::BevError>(())
//! ```
//!
//! Run the per-frame stage on a car driving right at 10 m/s (the camera here is a plain top view
//! with 0.05 m per pixel, 25 fps):
//!
//! ```
//! use traffic_bev::{BevAnalyser, BevMapper, StateConfig, TrackObservation};
//! use traffic_calib::{Homography, RadialDistortion};
//! use traffic_detect::{BBox, RoadUserClass};
//! let mapper = BevMapper::new(Homography::identity(), RadialDistortion::none(2000, 1000), 0.05)?;
//! let mut bev = BevAnalyser::builder(mapper)
//!     .fps(25.0)
//!     .states(StateConfig::default().with_speed_limit_kmh(30.0)?)
//!     .build()?;
//! let mut last = Vec::new();
//! for k in 0..50 {
//!     let x = 100.0 + 8.0 * k as f64; // 8 px/frame = 0.4 m/frame = 10 m/s
//!     let bbox = BBox::new(x - 40.0, 400.0, x + 40.0, 440.0);
//!     last = bev.update(&[TrackObservation::new(1, RoadUserClass::Car, bbox)]);
//! }
//! let speed = last[0].speed.unwrap();
//! assert!((speed.kmh() - 36.0).abs() < 0.5);
//! assert!(last[0].heading_deg.unwrap().abs() < 1.0); // east
//! assert!(last[0].states.speeding);
//! let events = bev.drain_events();
//! assert_eq!(events[0].state, traffic_bev::TrafficState::Speeding);
//! # Ok::<(), traffic_bev::BevError>(())
//! ```
//!
//! Segment the road from trajectory seeds and take a stationary vehicle's reference heading from
//! the nearest road border:
//!
//! ```
//! use image::{Rgb, RgbImage};
//! use traffic_bev::RoadSegmenter;
//! use traffic_calib::Point2;
//! // A grey diagonal band (the road) on green.
//! let sat = RgbImage::from_fn(100, 100, |x, y| {
//!     if (x as i32 - y as i32).abs() < 15 { Rgb([90, 90, 95]) } else { Rgb([60, 120, 50]) }
//! });
//! let seeds: Vec<_> = (10..90).map(|t| Point2::new(t as f64, t as f64)).collect();
//! let road = RoadSegmenter::builder().local_threshold(10.0).build()?.segment(&sat, &seeds)?;
//! let tangent = road.boundary_tangent_deg(Point2::new(50.0, 45.0), 4.0).unwrap();
//! assert!((tangent + 45.0).abs() < 5.0); // the band runs down-right: −45°
//! # Ok::<(), traffic_bev::BevError>(())
//! ```

#![deny(missing_docs)]

mod analyser;
mod box_fit;
pub mod counting;
mod cuboid;
mod error;
mod heading;
mod mapper;
mod motion;
mod road;
mod states;

pub use analyser::{
    BevAnalyser, BevAnalyserBuilder, HeadingSource, RoadUserState, TrackObservation,
};
pub use box_fit::{BevCamera, BoxFit, BoxFitRequest};
pub use cuboid::{ClassSize, Cuboid, CuboidBuilder, SizePriors, floor_corners_m};
pub use error::BevError;
pub use heading::{AngleBounceFilter, abf_weight, heading_deg, heading_direction, wrap_deg};
pub use mapper::BevMapper;
pub use motion::{MPS_TO_KMH, MPS_TO_MPH, MotionConfig, MotionFilter, Speed};
pub use road::{RoadMask, RoadSegmenter, RoadSegmenterBuilder, median_filter};
pub use states::{
    Episode, StateConfig, StateFlags, TrafficEvent, TrafficState, Transition, episodes,
};

/// The README's examples, compiled and run as doctests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
