use thiserror::Error;

/// Everything that can go wrong in the bird's-eye-view stage.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum BevError {
    /// The calibration could not map a point (behind the horizon, distortion not invertible, …).
    #[error("calibration cannot map this point: {0}")]
    Calibration(#[from] traffic_calib::CalibError),
    /// A configuration value is out of its valid range.
    #[error("invalid configuration: {name} = {value} ({reason})")]
    InvalidConfig {
        /// The option's name, as the builder spells it.
        name: &'static str,
        /// The value that was given.
        value: f64,
        /// What the value must satisfy.
        reason: &'static str,
    },
    /// An input point has a NaN or infinite coordinate.
    #[error("{what} has a non-finite coordinate ({x}, {y}); pass finite pixel coordinates")]
    NonFinitePoint {
        /// Which input it was.
        what: &'static str,
        /// x of the input.
        x: f64,
        /// y of the input.
        y: f64,
    },
    /// Two images (or an image and a mask) do not have the sizes an operation needs.
    #[error("size mismatch: {what} is {got_w}×{got_h}, expected {want_w}×{want_h}")]
    SizeMismatch {
        /// Which input it was.
        what: &'static str,
        /// Width that was given.
        got_w: u32,
        /// Height that was given.
        got_h: u32,
        /// Width that was expected.
        want_w: u32,
        /// Height that was expected.
        want_h: u32,
    },
    /// Region growing got no seed inside the image.
    #[error(
        "road segmentation needs at least one seed inside the {width}×{height} satellite image; none of the {given} seeds was inside"
    )]
    NoSeeds {
        /// Number of seeds that were given.
        given: usize,
        /// Image width.
        width: u32,
        /// Image height.
        height: u32,
    },
    /// The calibration is not the ground plane of a pinhole camera this crate can recover.
    #[error("no camera model: {0}")]
    NotACamera(String),
    /// A counting line or zone cannot be used.
    #[error("counting line or zone \"{name}\": {reason}")]
    InvalidZone {
        /// The line's or zone's name.
        name: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A fit did not have enough data.
    #[error("{0}")]
    NotEnoughData(String),
}

pub(crate) fn check_positive(name: &'static str, value: f64) -> Result<(), BevError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(BevError::InvalidConfig {
            name,
            value,
            reason: "must be finite and > 0",
        })
    }
}

pub(crate) fn check_non_negative(name: &'static str, value: f64) -> Result<(), BevError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(BevError::InvalidConfig {
            name,
            value,
            reason: "must be finite and ≥ 0",
        })
    }
}
