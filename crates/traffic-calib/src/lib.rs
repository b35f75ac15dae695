//! Camera calibration against a satellite image: the homography `G` that maps undistorted camera
//! pixels onto the ground plane as seen from above, the radial distortion model, and (as they land)
//! RANSAC, manual/GPS calibration and the automatic SG-IPM method.
//!
//! ```
//! use traffic_calib::{Homography, Point2};
//! let g = Homography::from_matrix(nalgebra::Matrix3::new(2.0, 0.0, 10.0, 0.0, 2.0, 5.0, 0.0, 0.0, 1.0))?;
//! let p = g.apply(Point2::new(1.0, 1.0))?;
//! assert!((p.x - 12.0).abs() < 1e-12 && (p.y - 7.0).abs() < 1e-12);
//! let back = g.apply_inverse(p)?;
//! assert!((back.x - 1.0).abs() < 1e-12);
//! # Ok::<(), traffic_calib::CalibError>(())
//! ```

mod distortion;
mod error;
mod homography;

pub use distortion::RadialDistortion;
pub use error::CalibError;
pub use homography::Homography;
/// A 2D point in pixels (camera or satellite image, `f64`).
pub use nalgebra::Point2;
