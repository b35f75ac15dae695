use std::fmt;

use thiserror::Error;

use crate::CalibError;

/// A quality gate of [`auto_calibrate`](super::auto_calibrate): each one can refuse a result.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Gate {
    /// Too few RANSAC inliers (distinct point pairs).
    MinInliers,
    /// Too small a share of the tentative matches agrees with the homography.
    InlierRatio,
    /// The inliers cover too little of the camera image (convex-hull area fraction).
    Spread,
    /// The homography mirrors the image: a camera above the ground never sees it mirrored.
    Orientation,
    /// The horizon of the homography crosses the inliers: the ground plane would be folded.
    Folded,
    /// The inliers' reprojection error is too large.
    Reprojection,
    /// The result disagrees with the manual pairs given as a hint.
    ManualPairs,
}

impl Gate {
    /// The gate's name as used in messages and options (`min_inliers`, `inlier_ratio`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Gate::MinInliers => "min_inliers",
            Gate::InlierRatio => "inlier_ratio",
            Gate::Spread => "spread",
            Gate::Orientation => "orientation",
            Gate::Folded => "folded",
            Gate::Reprojection => "reprojection",
            Gate::ManualPairs => "manual_pairs",
        }
    }
}

impl fmt::Display for Gate {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Everything that can go wrong in the automatic calibration (SG-IPM).
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum AutoCalibError {
    /// The learned-feature model (XFeat) cannot be used.
    #[error("feature model {}: {reason}", path.display())]
    FeatureModel {
        /// The model file.
        path: std::path::PathBuf,
        /// What is wrong and what to do.
        reason: String,
    },
    /// No frames were given to extract a background from.
    #[error("no camera frames given: background extraction needs at least one frame")]
    NoFrames,
    /// Frames of a sequence differ in size.
    #[error(
        "frame {index} is {got_width}×{got_height} but frame 0 is {width}×{height}; all frames of a sequence must have one size"
    )]
    FrameSizeMismatch {
        /// Index of the offending frame.
        index: usize,
        /// Its width.
        got_width: u32,
        /// Its height.
        got_height: u32,
        /// Width of frame 0.
        width: u32,
        /// Height of frame 0.
        height: u32,
    },
    /// An image is too small to find features in.
    #[error(
        "the {what} is only {width}×{height} pixels; it needs at least {min}×{min} to calibrate from"
    )]
    ImageTooSmall {
        /// Which image ("camera background", "satellite image").
        what: &'static str,
        /// Its width.
        width: u32,
        /// Its height.
        height: u32,
        /// The minimum side length.
        min: u32,
    },
    /// An image is blank or uniform: nothing to match.
    #[error(
        "the {what} has no texture (grey-level standard deviation {std_dev:.2}, need at least {min:.2}); is it blank, uniform or over-exposed?"
    )]
    NoTexture {
        /// Which image.
        what: &'static str,
        /// Its grey-level standard deviation (0..255 scale).
        std_dev: f64,
        /// The minimum required.
        min: f64,
    },
    /// Too few keypoints were found in an image.
    #[error(
        "only {found} keypoints found in the {what} (need at least {min}); the image has too little structure"
    )]
    TooFewFeatures {
        /// Which image.
        what: &'static str,
        /// Keypoints found.
        found: usize,
        /// Minimum required.
        min: usize,
    },
    /// Too few tentative matches to fit a homography at all.
    #[error(
        "only {found} tentative feature matches between camera and satellite image (need at least {min}); do they show the same place?"
    )]
    TooFewMatches {
        /// Matches found.
        found: usize,
        /// Minimum required.
        min: usize,
    },
    /// A quality gate refused the fitted homography.
    #[error("quality gate `{gate}` refused the calibration: {detail}")]
    GateFailed {
        /// The gate that failed.
        gate: Gate,
        /// The measured value.
        measured: f64,
        /// The threshold it had to meet.
        required: f64,
        /// A sentence with the numbers and what to try.
        detail: String,
    },
    /// An option or hint is out of range.
    #[error("invalid option: {0}")]
    InvalidOption(String),
    /// The SIFT detector rejected its input.
    #[error("SIFT failed on the {what}: {message}")]
    Sift {
        /// Which image.
        what: &'static str,
        /// The detector's message.
        message: String,
    },
    /// A geometric step (homography fit, RANSAC, distortion) failed.
    #[error(transparent)]
    Geometry(#[from] CalibError),
}
