//! Synthetic traffic scenes with exact ground truth: a procedural satellite image, a fixed
//! camera with known K, pose and radial distortion, and road users of every class moving along
//! lanes and crossings at known speeds. Every frame comes with the truth a traffic-analysis
//! pipeline is measured against: boxes, occlusion, ids, BEV positions, speeds, headings, 3D
//! cuboids, the exact homography `G` and the scripted events.
//!
//! Minimal: a preset scene, one frame and its truth.
//!
//! ```
//! use traffic_sim::{SceneConfig, Simulation};
//! let mut scene = SceneConfig::urban_straight();
//! scene.camera.image_size = [320, 180]; // small, to keep the example quick
//! scene.metres_per_pixel = 0.25;
//! let sim = Simulation::new(scene, 7)?;
//! let frame = sim.frame(30)?;
//! assert_eq!(frame.camera_image.dimensions(), (320, 180));
//! for o in &frame.truth.objects {
//!     assert!(o.speed_mps >= 0.0 && o.occlusion >= 0.0 && o.occlusion <= 1.0);
//! }
//! # Ok::<(), traffic_sim::SimError>(())
//! ```
//!
//! The camera model: a ground point through `G⁻¹` and the lens lands where the camera sees it.
//!
//! ```
//! use traffic_sim::{Camera, CameraConfig};
//! use traffic_calib::Point2;
//! let cam = Camera::new(&CameraConfig { position_m: [20.0, 50.0], pan_deg: 20.0, ..CameraConfig::default() }, 0.1)?;
//! let ground_m = [40.0, 45.0];
//! let observed = cam.project([ground_m[0], ground_m[1], 0.0]).unwrap();
//! let undistorted = cam.distortion().undistort(observed);
//! let sat_px = cam.camera_to_satellite().apply(undistorted)?;
//! assert!((sat_px.x * 0.1 - 40.0).abs() < 1e-6 && (sat_px.y * 0.1 - 45.0).abs() < 1e-6);
//! # Ok::<(), traffic_sim::SimError>(())
//! ```
//!
//! Scripted traffic and a simulated detector:
//!
//! ```
//! use traffic_sim::{ActorConfig, Route, SceneConfig, Simulation, SimulatedDetector, SpeedProfile};
//! use traffic_detect::RoadUserClass;
//! let mut scene = SceneConfig::urban_straight();
//! scene.camera.image_size = [320, 180];
//! scene.metres_per_pixel = 0.25;
//! scene.traffic.vehicles_per_minute_per_lane = 0.0; // only the scripted bus
//! scene.traffic.pedestrians_per_minute = 0.0;
//! scene.traffic.actors.push(ActorConfig {
//!     class: RoadUserClass::Bus,
//!     route: Route::Lane { road: 0, forward: true, lane: 0 },
//!     profile: SpeedProfile::Brake { from_mps: 12.0, to_mps: 4.0, decel_mps2: 2.0, after_s: 1.0 },
//!     start_time_s: 0.0,
//!     start_m: 100.0, // x = 20 m, just before the camera's view
//! });
//! let sim = Simulation::new(scene, 1)?;
//! let truth = sim.truth(90)?; // t = 3 s: 2 s into braking
//! let bus = truth.objects.iter().find(|o| o.class == RoadUserClass::Bus).unwrap();
//! assert!((bus.speed_mps - 8.0).abs() < 1e-9);
//! let mut detector = SimulatedDetector::builder().miss_rate(0.0).false_positives_per_frame(0.0).seed(3).build();
//! let detections = detector.detect(&truth);
//! assert!(detections.iter().any(|d| d.bbox.iou(&bus.bbox) > 0.8));
//! # Ok::<(), traffic_sim::SimError>(())
//! ```

#![deny(missing_docs)]

mod camera;
mod counting;
mod detector;
mod error;
mod geometry;
mod noise;
mod render;
mod scene;
mod sim;
mod texture;
mod traffic;
mod truth;
mod world;

pub use camera::{Camera, CameraConfig};
pub use counting::{CrossSection, TruthCrossing, TruthVisit};
pub use detector::{SimulatedDetector, SimulatedDetectorBuilder};
pub use error::SimError;
pub use scene::{
    CentreLine, CrossingConfig, LightingConfig, RenderConfig, RoadConfig, SceneConfig,
    SceneryConfig,
};
pub use sim::Simulation;
pub use traffic::{
    ActorConfig, ClassShare, Route, SpeedProfile, TrafficConfig, class_dimensions_m,
};
pub use truth::{
    CloseEncounter, Frame, FrameTruth, ObjectTruth, ParkedEvent, RoadUserState, SceneEvents,
    SpeedingEvent,
};

/// The README's examples, compiled and run as doctests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
