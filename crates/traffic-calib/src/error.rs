use thiserror::Error;

/// Everything that can go wrong while building or using a calibration.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum CalibError {
    /// A 3×3 matrix has a NaN or infinite entry.
    #[error("homography has non-finite entries: {0}")]
    NonFinite(String),
    /// The homography cannot be inverted (|det| too small relative to its scale).
    #[error("homography is singular (relative determinant {rel_det:.3e}); it does not map a plane onto a plane")]
    Singular {
        /// The determinant divided by the cube of the Frobenius norm.
        rel_det: f64,
    },
    /// The point lies on (or numerically next to) the homography's line at infinity, e.g. the
    /// horizon of the ground plane in the camera image.
    #[error("point ({x:.3}, {y:.3}) maps to infinity (it lies on or beyond the horizon of the ground plane)")]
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
    #[error("undoing the radial distortion did not converge at ({x:.3}, {y:.3}); the point is outside the model's valid range")]
    DistortionNotInvertible {
        /// x of the input point.
        x: f64,
        /// y of the input point.
        y: f64,
    },
}
