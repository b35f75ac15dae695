//! The one error type of the test kit: which stage refused its input, with that stage's error.

use thiserror::Error;

/// Why a test world or chain could not be built or run.
#[derive(Debug, Error)]
pub enum TestkitError {
    /// The simulator refused the scene, the camera pose or a frame.
    #[error("traffic-sim: {0} (check the scene or camera pose the test builds)")]
    Sim(#[from] traffic_sim::SimError),
    /// traffic-bev refused the mapper, the analyser settings or the size priors.
    #[error("traffic-bev: {0} (check the analyser settings the test passes)")]
    Bev(#[from] traffic_bev::BevError),
    /// The tracker refused its settings.
    #[error("traffic-track: {0} (check the tracker settings the test passes)")]
    Track(#[from] traffic_track::TrackError),
    /// Shared test data is missing or malformed.
    #[error("shared test data: {0}")]
    Data(String),
    /// A rendering request that cannot be met.
    #[error("{0}")]
    InvalidRequest(String),
}
