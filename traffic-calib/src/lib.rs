//! Camera calibration against a satellite image: the homography `G` that maps undistorted camera
//! pixels onto the ground plane as seen from above, plus the radial distortion of the lens, fitted
//! from hand-picked points, GPS points or automatically (RANSAC over feature matches).
//!
//! The automatic calibration against a satellite image (module `auto`, SG-IPM) and its image
//! stack (image, imageproc, kornia-imgproc, rayon) are behind the default feature `auto`; with
//! `default-features = false` the crate is the geometry alone.
//!
//! Fit a homography from four camera ↔ satellite pixel pairs and map a point:
//!
//! ```
//! use traffic_calib::{Homography, Point2};
//! let camera = [Point2::new(100.0, 400.0), Point2::new(540.0, 400.0),
//!               Point2::new(420.0, 250.0), Point2::new(220.0, 250.0)];
//! let satellite = [Point2::new(10.0, 90.0), Point2::new(60.0, 90.0),
//!                  Point2::new(60.0, 10.0), Point2::new(10.0, 10.0)];
//! let g = Homography::fit(&camera, &satellite)?;
//! let p = g.apply(Point2::new(540.0, 400.0))?;
//! assert!((p.x - 60.0).abs() < 1e-9 && (p.y - 90.0).abs() < 1e-9);
//! // Perspective: the image's halfway line is nearer than halfway along the ground.
//! let mid = g.apply(Point2::new(320.0, 325.0))?;
//! assert!(mid.y > 50.0);
//! # Ok::<(), traffic_calib::CalibError>(())
//! ```
//!
//! A [`Calibration`] adds the distortion and the scale ι and is what the rest of the pipeline
//! loads: it maps an observed camera pixel to metres and back.
//!
//! ```
//! use traffic_calib::{Calibration, CalibrationMethod, Homography, Point2, RadialDistortion};
//! let g = Homography::from_matrix(nalgebra::Matrix3::new(2.0, 0.0, 10.0, 0.0, 2.0, 5.0, 0.0, 0.0, 1.0))?;
//! let calib = Calibration::new(g, RadialDistortion::none(640, 480), 0.1, [640, 480], [1300, 980],
//!                              CalibrationMethod::Given)?;
//! let m = calib.camera_to_metres(Point2::new(100.0, 50.0))?;
//! assert!((m.x - 21.0).abs() < 1e-9 && (m.y - 10.5).abs() < 1e-9);
//! let json = calib.to_json_string()?;
//! let back = Calibration::from_json_str(&json)?;
//! assert_eq!(back.metres_per_pixel, 0.1);
//! # Ok::<(), traffic_calib::CalibError>(())
//! ```
//!
//! Robust fitting: RANSAC over noisy matches with outliers (deterministic for a seed), then
//! quality figures for the calibration file.
//!
//! ```
//! use traffic_calib::{Homography, Point2, RansacConfig, ransac_homography};
//! let g = Homography::from_matrix(nalgebra::Matrix3::new(1.1, 0.2, 30.0, -0.1, 0.9, 12.0, 1e-4, 5e-4, 1.0))?;
//! let src: Vec<Point2<f64>> = (0..60).map(|i| Point2::new((i % 10) as f64 * 60.0, (i / 10) as f64 * 70.0)).collect();
//! let mut dst: Vec<Point2<f64>> = src.iter().map(|p| g.apply(*p)).collect::<Result<_, _>>()?;
//! for i in (0..60).step_by(5) {
//!     dst[i] = Point2::new(500.0 - dst[i].y, dst[i].x); // 12 gross mismatches
//! }
//! let result = ransac_homography(&src, &dst, &RansacConfig::new().threshold(2.0).seed(7))?;
//! assert_eq!(result.inlier_count, 48);
//! assert!(result.rms_error < 1e-6);
//! assert_eq!(result.quality().inliers, 48);
//! # Ok::<(), traffic_calib::CalibError>(())
//! ```

#![deny(missing_docs)]

#[cfg(feature = "auto")]
pub mod auto;
mod calibration;
mod camera;
mod distortion;
mod distortion_fit;
mod error;
mod fit;
mod geo;
mod homography;
mod lines;
mod manual;
mod metric;
mod ransac;

pub use calibration::{
    CALIBRATION_VERSION, Calibration, CalibrationMethod, CalibrationQuality, DistortionSource,
};
pub use camera::CameraModel;
pub use distortion::RadialDistortion;
pub use distortion_fit::{DistortionFit, DistortionFitConfig, fit_radial_distortion};
pub use error::CalibError;
pub use geo::{GeoReference, LatLon, LocalFrame, Scale, WorldUnits};
pub use homography::Homography;
pub use lines::{KnownDistance, RoadLines};
pub use manual::{GpsTarget, ManualCalibration, ManualFit, leave_one_out_errors};
pub use metric::{DistanceSegment, GroundRectification, line_through, vanishing_point};
/// A 2D point in pixels (camera or satellite image, `f64`).
pub use nalgebra::Point2;
pub use ransac::{
    Estimator, HomographyEstimator, RansacConfig, RansacResult, ransac, ransac_homography,
};

/// The README's examples, compiled and run as doctests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
