use std::path::PathBuf;

use thiserror::Error;

/// Everything that can go wrong while building or using a calibration.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum CalibError {
    /// A 3×3 matrix has a NaN or infinite entry.
    #[error("homography has non-finite entries: {0}")]
    NonFinite(String),
    /// The homography cannot be inverted (|det| too small relative to its scale).
    #[error(
        "homography is singular (relative determinant {rel_det:.3e}); it does not map a plane onto a plane"
    )]
    Singular {
        /// The determinant divided by the cube of the Frobenius norm.
        rel_det: f64,
    },
    /// The point lies on (or numerically next to) the homography's line at infinity, e.g. the
    /// horizon of the ground plane in the camera image.
    #[error(
        "point ({x:.3}, {y:.3}) maps to infinity (it lies on or beyond the horizon of the ground plane)"
    )]
    PointAtInfinity {
        /// x of the input point.
        x: f64,
        /// y of the input point.
        y: f64,
    },
    /// A distortion parameter or image size is invalid.
    #[error("invalid radial distortion: {0}")]
    InvalidDistortion(String),
    /// The iterative inverse of the distortion did not converge at this point.
    #[error(
        "undoing the radial distortion did not converge at ({x:.3}, {y:.3}); the point is outside the model's valid range"
    )]
    DistortionNotInvertible {
        /// x of the input point.
        x: f64,
        /// y of the input point.
        y: f64,
    },
    /// Fewer correspondences (or trajectories) than the estimator needs.
    #[error("{what}: need at least {needed}, got {got}")]
    TooFewPoints {
        /// What was counted, e.g. "point correspondences".
        what: &'static str,
        /// The minimum.
        needed: usize,
        /// What was given.
        got: usize,
    },
    /// Two inputs that must pair up element by element have different lengths.
    #[error("{what}: {left} vs {right} entries; every source point needs exactly one target point")]
    LengthMismatch {
        /// What the two inputs are.
        what: &'static str,
        /// Length of the first input.
        left: usize,
        /// Length of the second input.
        right: usize,
    },
    /// An input coordinate is NaN or infinite.
    #[error("{what} #{index} is not finite ({x}, {y})")]
    NonFinitePoint {
        /// Which input.
        what: &'static str,
        /// Index of the offending entry.
        index: usize,
        /// x (or first coordinate).
        x: f64,
        /// y (or second coordinate).
        y: f64,
    },
    /// The points are (nearly) collinear, so no unique homography exists.
    #[error(
        "{what} are (nearly) collinear (spread ratio {ratio:.2e}); pick points that span an area, not a line"
    )]
    Collinear {
        /// Which point set.
        what: &'static str,
        /// Smallest over largest singular value of the (normalised) configuration.
        ratio: f64,
    },
    /// The fitted map flips the orientation of some points relative to others: the points lie on
    /// both sides of the horizon, so they cannot be views of one plane seen from one side.
    #[error(
        "the correspondences are inconsistent: the fitted homography puts {flipped} of {total} points on the other side of the horizon (orientation flip); check for swapped or wrong pairs"
    )]
    OrientationFlip {
        /// Points on the minority side.
        flipped: usize,
        /// All points.
        total: usize,
    },
    /// The ground homography is not the ground plane of a pinhole camera that can be recovered
    /// (see `CameraModel::from_ground_homography`).
    #[error("no pinhole camera behind the ground homography: {reason}")]
    NotACamera {
        /// What is wrong with `G`, and what it would take.
        reason: String,
    },
    /// A point to project lies behind the camera, so it has no image.
    #[error(
        "point ({x}, {y}, {z}) m is behind the camera; only points in front of it have an image"
    )]
    BehindCamera {
        /// x of the point, ground metres.
        x: f64,
        /// y of the point, ground metres.
        y: f64,
        /// Height of the point above the ground, metres.
        z: f64,
    },
    /// An iterative estimator could not produce a model.
    #[error("{0}")]
    EstimationFailed(String),
    /// A configuration or input value is outside its valid range.
    #[error("invalid {what}: {message}")]
    InvalidInput {
        /// Which parameter.
        what: &'static str,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// A calibration (file or value) is inconsistent.
    #[error("invalid calibration{}: {message}", source_name.as_deref().map(|s| format!(" in {s}")).unwrap_or_default())]
    InvalidCalibration {
        /// The file (or other source) it came from, when known.
        source_name: Option<String>,
        /// What is wrong.
        message: String,
    },
    /// A calibration file was written by a newer version of this library.
    #[error("calibration{} has format version {found}, but this build reads up to version {supported}; upgrade traffic-calib or re-create the calibration", source_name.as_deref().map(|s| format!(" in {s}")).unwrap_or_default())]
    UnsupportedVersion {
        /// The file (or other source) it came from, when known.
        source_name: Option<String>,
        /// Version in the file.
        found: u64,
        /// Newest version this build understands.
        supported: u32,
    },
    /// Reading or writing a file failed. The I/O error is the `source` (not repeated in the
    /// message, so an error-chain printer shows it once).
    #[error("{action} {} failed", path.display())]
    Io {
        /// "reading" or "writing".
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
}
