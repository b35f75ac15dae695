//! Ground truth: per-frame objects as a detector would see them, everyone's BEV state, and the
//! scripted traffic events.

use image::RgbImage;
use serde::{Deserialize, Serialize};
use traffic_detect::{BBox, RoadUserClass};

/// One road user as seen in one camera frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectTruth {
    /// Stable id over the clip (ids start at 1).
    pub id: u64,
    /// Class.
    pub class: RoadUserClass,
    /// The box a perfect detector would draw: extent of the visible (unoccluded) pixels, in
    /// pixel-edge coordinates (a pixel `i` spans `[i, i+1)`). When the object is fully occluded
    /// this is `full_bbox` clipped to the image.
    pub bbox: BBox,
    /// Extent of the whole projected cuboid (through the lens), unoccluded and unclipped.
    pub full_bbox: BBox,
    /// Fraction of its in-image silhouette hidden by other road users, 0..=1.
    pub occlusion: f64,
    /// Fraction of `full_bbox`'s area outside the image, 0..=1.
    pub truncation: f64,
    /// Number of pixels where it is the nearest surface.
    pub visible_pixels: u32,
    /// Centre of its ground footprint, satellite metres (x right, y down).
    pub position_m: [f64; 2],
    /// Speed, m/s.
    pub speed_mps: f64,
    /// Where the bottom centre of `bbox` (the pipeline's reference point) meets the ground
    /// through the exact calibration, satellite metres; it lies on the footprint's near edge
    /// rather than at `position_m`. `None` if that pixel sees no ground.
    pub bbox_ground_point_m: Option<[f64; 2]>,
    /// Signed acceleration along the path, m/s².
    pub acceleration_mps2: f64,
    /// Heading in degrees: 0° = +x, counter-clockwise positive on the satellite image, (−180, 180].
    pub heading_deg: f64,
    /// Length, width, height, metres.
    pub dimensions_m: [f64; 3],
    /// The cuboid's corners in the (observed) image: floor front-left, front-right, rear-right,
    /// rear-left, then the roof in the same order.
    pub cuboid_image: [[f64; 2]; 8],
    /// True while it is parked (a parked / parking vehicle at rest).
    pub parked: bool,
}

/// Everything true about one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameTruth {
    /// Frame index from 0.
    pub frame: u64,
    /// `frame / fps`, seconds.
    pub time_s: f64,
    /// Road users whose silhouette touches the image (including fully occluded ones, with
    /// `occlusion = 1`), nearest to the camera first.
    pub objects: Vec<ObjectTruth>,
}

/// A rendered camera frame with its truth.
#[derive(Debug, Clone)]
pub struct Frame {
    /// The camera image (distorted, noisy, as a camera records it).
    pub camera_image: RgbImage,
    /// Its ground truth.
    pub truth: FrameTruth,
}

/// The BEV state of a road user, whether or not the camera sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoadUserState {
    /// Stable id.
    pub id: u64,
    /// Class.
    pub class: RoadUserClass,
    /// Footprint centre, satellite metres.
    pub position_m: [f64; 2],
    /// Speed, m/s.
    pub speed_mps: f64,
    /// Heading, degrees (workspace convention).
    pub heading_deg: f64,
    /// Length, width, height, metres.
    pub dimensions_m: [f64; 3],
    /// Whether the footprint centre projects into the camera image.
    pub in_view: bool,
    /// True while parked.
    pub parked: bool,
}

/// A vehicle that parks: at rest in a parking lane from `since_s` to the end of the clip.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParkedEvent {
    /// Road-user id.
    pub id: u64,
    /// Class.
    pub class: RoadUserClass,
    /// Time it came to rest, seconds (negative: parked before the clip starts).
    pub since_s: f64,
    /// First frame at rest (0 if parked from the start).
    pub since_frame: u64,
    /// Where, satellite metres.
    pub position_m: [f64; 2],
    /// Whether it drives in during the clip (otherwise parked throughout).
    pub drives_in: bool,
    /// Whether its position projects into the camera image.
    pub in_view: bool,
}

/// A vehicle above the speed limit, over a run of frames in view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpeedingEvent {
    /// Road-user id.
    pub id: u64,
    /// Class.
    pub class: RoadUserClass,
    /// First frame above the limit (in view).
    pub start_frame: u64,
    /// Last frame above the limit (inclusive).
    pub end_frame: u64,
    /// Highest speed in the run, m/s.
    pub max_speed_mps: f64,
}

/// A pedestrian and a moving (not parked) vehicle closer than the threshold, both in view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CloseEncounter {
    /// The pedestrian's id.
    pub pedestrian_id: u64,
    /// The vehicle's id.
    pub vehicle_id: u64,
    /// First frame below the threshold.
    pub start_frame: u64,
    /// Last frame below the threshold (inclusive).
    pub end_frame: u64,
    /// Smallest gap between the two ground footprints, metres.
    pub min_gap_m: f64,
    /// Smallest distance between the footprint centres, metres.
    pub min_centre_distance_m: f64,
    /// Frame of the smallest gap.
    pub frame_of_min: u64,
    /// Whether the scene scripted it as a deliberate near-miss.
    pub deliberate: bool,
}

/// The traffic events of the whole clip, for scoring event detection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneEvents {
    /// The speed limit the speeding events use, m/s.
    pub speed_limit_mps: f64,
    /// The footprint-gap threshold of the close encounters, metres.
    pub close_encounter_m: f64,
    /// Parked vehicles.
    pub parked: Vec<ParkedEvent>,
    /// Speeding runs.
    pub speeding: Vec<SpeedingEvent>,
    /// Pedestrian–vehicle close encounters.
    pub close_encounters: Vec<CloseEncounter>,
}
