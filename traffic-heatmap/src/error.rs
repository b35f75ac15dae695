use std::path::PathBuf;

use thiserror::Error;

/// Everything that can go wrong while building, filling, storing or drawing a heat map or a
/// time series.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum HeatMapError {
    /// A configuration value is out of its valid range.
    #[error("invalid heat-map configuration: {0}")]
    InvalidConfig(String),
    /// A sample was given in metres but the heat map was built without `metres_per_pixel`.
    #[error(
        "a sample is given in metres but the heat map has no scale; build it with \
         `HeatMap::builder(..).metres_per_pixel(ι)` or pass satellite-pixel positions"
    )]
    NoMetricScale,
    /// Two heat maps (or a heat map and an image) do not describe the same grid.
    #[error("grid mismatch: {0}")]
    GridMismatch(String),
    /// An image has a size that does not fit what it is combined with.
    #[error("image size mismatch: {0}")]
    ImageSize(String),
    /// Reading or writing a file failed.
    #[error("{action} {path}: {source}")]
    Io {
        /// What was being done ("cannot write", "cannot read", ...).
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// A file is not a valid heat-map file (wrong magic, version, header, size or checksum).
    #[error("{path} is not a valid heat-map file: {reason}")]
    BadFile {
        /// The file.
        path: PathBuf,
        /// What is wrong with it and, where it helps, what to do.
        reason: String,
    },
    /// A camera geometry could not be used (e.g. the homography is singular).
    #[error("camera geometry: {0}")]
    Calib(#[from] traffic_calib::CalibError),
}
