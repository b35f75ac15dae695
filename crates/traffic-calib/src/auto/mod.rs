//! SG-IPM: automatic calibration of a camera against a satellite image of the same place
//! [§Camera Auto-calibration].
//!
//! The pipeline is background extraction ([`extract_background`], eq. accsum) → histogram
//! matching ([`match_histogram_grey`], eq. histogram-eq) → ASIFT keypoints of the camera view
//! ([`asift`]) and SIFT keypoints of the satellite image ([`sift`]) → ratio-test and mutual
//! matching ([`match_features`]) → RANSAC → quality gates ([`Gate`]). [`auto_calibrate`] runs
//! all of it; [`calibration_overlay`] draws the result for a person to check.
//!
//! ```no_run
//! use traffic_calib::auto::{auto_calibrate, AutoCalibOptions, CameraInput};
//! let camera = image::open("background.png")?.to_rgb8();
//! let satellite = image::open("satellite.png")?.to_rgb8();
//! let options = AutoCalibOptions::builder().metres_per_pixel(0.15).build()?;
//! match auto_calibrate(CameraInput::Background(&camera), &satellite, &options) {
//!     Ok(calibration) => println!("G = {:?}", calibration.camera_to_satellite),
//!     // e.g. "quality gate `min_inliers` refused the calibration: 9 distinct inliers ..."
//!     Err(refused) => eprintln!("{refused}"),
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod calibrate;
mod error;
pub mod features;
mod ipm;
pub mod matching;
mod overlay;
pub mod prepare;

pub use calibrate::{
    AutoCalibOptions, AutoCalibOptionsBuilder, AutoCalibration, AutoReport, CameraInput,
    HistogramMatching, ManualPair, PointMatch, QualityGates, Rect, auto_calibrate,
    auto_calibrate_detailed,
};
pub use error::{AutoCalibError, Gate};
pub use features::{AffineView, AsiftOptions, Features, Keypoint, SiftOptions, asift, sift};
pub use matching::{Match, MatchOptions, match_features};
pub use overlay::calibration_overlay;
pub use prepare::{
    BackgroundMethod, BackgroundOptions, BackgroundOptionsBuilder, extract_background,
    match_histogram_grey, match_histogram_rgb, to_grey,
};
