//! SG-IPM: automatic calibration of a camera against a satellite image of the same place
//! [§Camera Auto-calibration].
//!
//! The pipeline is background extraction ([`extract_background`], eq. accsum) → histogram
//! matching ([`match_histogram_grey`], eq. histogram-eq), then two stages:
//!
//! 1. *Coarse*: ASIFT keypoints ([`asift`]) of the camera view downscaled to 640 px, over the
//!    8 simulated views that undo a roadside camera's vertical foreshortening (all 28 views at
//!    full resolution if that finds too little), against SIFT keypoints ([`sift`]) of the
//!    satellite image; ratio-test and mutual matching ([`match_features`]) → RANSAC → a first
//!    `G`, judged by the evidence gates ([`Gate::MinInliers`], [`Gate::InlierRatio`]).
//! 2. *Inverse perspective mapping*: the camera background is warped into the satellite frame
//!    with that `G`, so both images look nadir; SIFT on the warp is matched near `G`'s
//!    predictions, then every textured satellite cell is located in the warp by normalised
//!    cross-correlation; the matches map back through `G⁻¹` to camera pixels and RANSAC refits
//!    `G` on thousands of correspondences. The other quality gates ([`Gate`]) judge the result.
//!
//! [`auto_calibrate`] runs all of it; [`calibration_overlay`] draws the result for a person to
//! check. Pixel coordinates of `G` and of [`PointMatch`] are continuous: pixel (i, j) covers
//! [i, i+1) × [j, j+1) (SIFT [`Keypoint`]s put pixel centres at integers).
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
mod coarse;
mod error;
pub mod features;
mod gates;
mod guided;
mod ipm;
pub mod matching;
mod options;
mod overlay;
pub mod prepare;
mod refine;
#[cfg(feature = "xfeat")]
mod views;
#[cfg(feature = "xfeat")]
mod xfeat;

pub use calibrate::{
    AutoCalibration, AutoReport, CameraInput, PointMatch, auto_calibrate, auto_calibrate_detailed,
};
pub use error::{AutoCalibError, Gate};
pub use features::{AffineView, AsiftOptions, Features, Keypoint, SiftOptions, asift, sift};
pub use matching::{Match, MatchOptions, match_features};
pub use options::{
    AutoCalibOptions, AutoCalibOptionsBuilder, FeatureMethod, HistogramMatching, ManualPair,
    QualityGates, Rect, VIEW_HALF_ANGLE_DEG,
};
pub use overlay::calibration_overlay;
pub use prepare::{
    BackgroundMethod, BackgroundOptions, BackgroundOptionsBuilder, extract_background,
    match_histogram_grey, match_histogram_rgb, to_grey,
};
#[cfg(feature = "xfeat")]
pub use xfeat::{XFEAT_DESCRIPTOR_LEN, XFeat};
