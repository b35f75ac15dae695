//! Per-track trajectories: the paper's moving-trajectory sets `M_v`, `M_p` [eq. traj].

use serde::{Deserialize, Serialize};
use traffic_detect::{BBox, RoadUserClass};

/// One observed position of a track.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryPoint {
    /// Frame number (1-based, as [`crate::Tracker::frame_count`]).
    pub frame: u64,
    /// Ground reference point `[x, y]` (bottom centre of the filtered box), pixels.
    pub ground_point: [f64; 2],
    /// The filtered box, pixels.
    pub bbox: BBox,
}

impl TrajectoryPoint {
    /// The point for `bbox` at `frame`.
    pub fn new(frame: u64, bbox: BBox) -> Self {
        Self {
            frame,
            ground_point: bbox.ground_point(),
            bbox,
        }
    }
}

/// The (part of a) trajectory of one track returned by [`crate::Tracker::drain_trajectories`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    /// The track id.
    pub id: u64,
    /// The track's class when the trajectory was taken.
    pub class: RoadUserClass,
    /// Points in frame order.
    pub points: Vec<TrajectoryPoint>,
    /// Whether the track has ended (no later points will come for this id).
    pub finished: bool,
}

impl Trajectory {
    /// Whether this is a vehicle trajectory (in `M_V`) rather than a pedestrian one (`M_P`).
    pub fn is_vehicle(&self) -> bool {
        self.class.is_vehicle()
    }
}
