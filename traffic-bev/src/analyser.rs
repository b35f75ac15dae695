//! The per-frame stage: tracks in, metric road-user states and events out.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};
use traffic_calib::{CameraModel, Point2};
use traffic_detect::{BBox, RoadUserClass};

use crate::box_fit::{BevCamera, BoxFitRequest, fit_box_cheap};
use crate::cuboid::{Cuboid, CuboidBuilder};
use crate::error::{check_non_negative, check_positive};
use crate::heading::{AngleBounceFilter, heading_deg, wrap_deg};
use crate::motion::{MotionConfig, MotionFilter, Speed};
use crate::road::RoadMask;
use crate::states::{
    Hysteresis, StateConfig, StateFlags, TrafficEvent, TrafficState, Transition, polygon_gap,
};
use crate::{BevError, BevMapper};

/// One tracked road user in one frame, as the tracker reports it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackObservation {
    /// Track id (stable over the track's life).
    pub id: u64,
    /// Class of the road user.
    pub class: RoadUserClass,
    /// The 2D box in the (distorted) camera image, pixels.
    pub bbox: BBox,
    /// The reference point on the ground, camera pixels: the bottom centre of the box.
    pub ground_point_px: [f64; 2],
    /// False when the box is only the tracker's prediction (no detection matched this frame):
    /// the motion filter then predicts on its own instead of absorbing it.
    pub observed: bool,
}

impl TrackObservation {
    /// An observed road user with the bottom centre of `bbox` as its ground point.
    pub fn new(id: u64, class: RoadUserClass, bbox: BBox) -> Self {
        Self {
            id,
            class,
            bbox,
            ground_point_px: bbox.ground_point(),
            observed: true,
        }
    }
}

impl From<&traffic_track::Track> for TrackObservation {
    /// A tracker output, with the box of the detection that updated it this frame (the
    /// unsmoothed box whose edges the cuboid fit reads; the tracker's own box mixes prediction
    /// and detection, so an edge hidden in one frame moves all four). A track coasting on its
    /// prediction keeps the tracker's box and counts as not observed.
    fn from(track: &traffic_track::Track) -> Self {
        let bbox = track.detection.map_or(track.bbox, |d| d.bbox);
        Self {
            id: track.id,
            class: track.class,
            bbox,
            ground_point_px: bbox.ground_point(),
            observed: track.time_since_update == 0,
        }
    }
}

/// Where a heading came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeadingSource {
    /// The filtered BEV motion (angle bounce filter).
    Motion,
    /// The tangent of the nearest road boundary (stationary or new road users).
    RoadBoundary,
}

/// Everything the BEV stage knows about one road user in one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoadUserState {
    /// Track id.
    pub id: u64,
    /// Class.
    pub class: RoadUserClass,
    /// Frame index (0 = first frame given to the analyser).
    pub frame: u64,
    /// Time, seconds since the first frame.
    pub time_s: f64,
    /// Footprint centre in BEV metres (the cuboid centre when a heading is known, otherwise the
    /// filtered ground point).
    pub position_m: [f64; 2],
    /// The filtered ground reference point (bottom centre of the box) in BEV metres.
    pub ground_point_m: [f64; 2],
    /// `position_m` in satellite pixels.
    pub satellite_px: [f64; 2],
    /// Filtered velocity, m/s (BEV axes).
    pub velocity_mps: [f64; 2],
    /// Speed with its uncertainty; `None` until the filter has had `speed_warmup_frames` updates.
    pub speed: Option<Speed>,
    /// Heading in degrees (0° = +x, counter-clockwise on the satellite image), if known.
    pub heading_deg: Option<f64>,
    /// Where the heading came from.
    pub heading_source: Option<HeadingSource>,
    /// The 3D box, when a heading is known.
    pub cuboid: Option<Cuboid>,
    /// Distance from the footprint centre to the nearest road border, metres (with a road mask).
    pub road_border_distance_m: Option<f64>,
    /// The states the road user is in.
    pub states: StateFlags,
    /// True when this frame had no observation and the position is the filter's prediction.
    pub predicted: bool,
}

/// Configuration of [`BevAnalyser`]; build with [`BevAnalyser::builder`].
#[derive(Debug, Clone)]
pub struct BevAnalyserBuilder {
    mapper: BevMapper,
    fps: f64,
    motion: Option<MotionConfig>,
    states: StateConfig,
    cuboids: CuboidBuilder,
    road: Option<RoadMask>,
    pixel_sigma: f64,
    speed_warmup_frames: u32,
    min_heading_speed_mps: f64,
    tangent_radius_m: f64,
    max_road_seeds: usize,
    image_size: Option<[u32; 2]>,
    border_margin_px: f64,
    camera: CameraSetting,
    box_outlier_px: f64,
}

/// Whether the analyser reads boxes through a 3D camera model.
#[derive(Debug, Clone)]
enum CameraSetting {
    /// Recovered from the mapper's `G` when possible.
    Auto,
    Given(Box<CameraModel>),
    Off,
}

impl BevAnalyserBuilder {
    /// The camera behind the calibration, used to read each 2D box as a projected cuboid and so
    /// solve for the footprint centre (see [`BevCamera::fit_box`]). By default it is recovered
    /// from the mapper with [`BevCamera::from_mapper`] when `G` allows; `None` turns the 3D
    /// reading off (then the bottom centre of the box is the reference point, as in the paper).
    pub fn camera_model(mut self, camera: Option<CameraModel>) -> Self {
        self.camera = match camera {
            Some(c) => CameraSetting::Given(Box::new(c)),
            None => CameraSetting::Off,
        };
        self
    }
    /// Residual above which one box edge counts as an outlier (occluded by something not
    /// tracked) and is left out of the cuboid fit, pixels (default 4).
    pub fn box_outlier_px(mut self, outlier_px: f64) -> Self {
        self.box_outlier_px = outlier_px;
        self
    }
    /// Size of the camera image. With it, a box cut by the left, right or bottom image edge
    /// (within `border_margin_px`) is not used as a position: its bottom centre is not where the
    /// road user stands, and a vehicle entering the view would otherwise seem to crawl and then
    /// race. Such frames are predicted instead, and a track starts only once fully in view.
    pub fn image_size(mut self, width: u32, height: u32) -> Self {
        self.image_size = Some([width, height]);
        self
    }
    /// Distance from the image edge within which a box counts as cut, pixels (default 2).
    pub fn border_margin_px(mut self, margin_px: f64) -> Self {
        self.border_margin_px = margin_px;
        self
    }
    /// Frame rate of the video (default 25).
    pub fn fps(mut self, fps: f64) -> Self {
        self.fps = fps;
        self
    }
    /// Motion-filter tuning; its `dt_s` is replaced by `1/fps`.
    pub fn motion(mut self, motion: MotionConfig) -> Self {
        self.motion = Some(motion);
        self
    }
    /// State thresholds.
    pub fn states(mut self, states: StateConfig) -> Self {
        self.states = states;
        self
    }
    /// Cuboid size priors and roof factor.
    pub fn cuboids(mut self, cuboids: CuboidBuilder) -> Self {
        self.cuboids = cuboids;
        self
    }
    /// A road mask on the satellite image (for reference headings and parking).
    pub fn road(mut self, road: RoadMask) -> Self {
        self.road = Some(road);
        self
    }
    /// One-sigma noise of the ground point in the camera image, pixels (default 1.5); carried
    /// into the BEV through the local Jacobian of the mapping, so far road users count as noisier.
    pub fn pixel_sigma(mut self, sigma_px: f64) -> Self {
        self.pixel_sigma = sigma_px;
        self
    }
    /// Updates before a speed is reported (default 10).
    pub fn speed_warmup_frames(mut self, frames: u32) -> Self {
        self.speed_warmup_frames = frames;
        self
    }
    /// Speed above which the heading follows the motion (default 1 m/s); slower road users keep
    /// their last heading, or take the road boundary's tangent when they have none.
    pub fn min_heading_speed_mps(mut self, speed_mps: f64) -> Self {
        self.min_heading_speed_mps = speed_mps;
        self
    }
    /// Radius around the nearest boundary point used for its tangent, metres (default 1.5).
    pub fn tangent_radius_m(mut self, radius_m: f64) -> Self {
        self.tangent_radius_m = radius_m;
        self
    }
    /// Builds the analyser after checking every value.
    pub fn build(self) -> Result<BevAnalyser, BevError> {
        check_positive("fps", self.fps)?;
        check_positive("pixel_sigma", self.pixel_sigma)?;
        check_non_negative("min_heading_speed_mps", self.min_heading_speed_mps)?;
        check_positive("tangent_radius_m", self.tangent_radius_m)?;
        check_non_negative("border_margin_px", self.border_margin_px)?;
        check_positive("box_outlier_px", self.box_outlier_px)?;
        self.states.validate()?;
        let camera = match self.camera {
            CameraSetting::Auto => CameraModel::from_mapper(&self.mapper).ok(),
            CameraSetting::Given(c) => Some(*c),
            CameraSetting::Off => None,
        };
        let motion = MotionConfig {
            dt_s: 1.0 / self.fps,
            ..self.motion.unwrap_or_default()
        };
        motion.validate()?;
        Ok(BevAnalyser {
            mapper: self.mapper,
            fps: self.fps,
            motion,
            states: self.states,
            cuboids: self.cuboids,
            road: self.road,
            pixel_sigma: self.pixel_sigma,
            speed_warmup_frames: self.speed_warmup_frames,
            min_heading_speed_mps: self.min_heading_speed_mps,
            tangent_radius_m: self.tangent_radius_m,
            max_road_seeds: self.max_road_seeds,
            image_size: self.image_size,
            border_margin_px: self.border_margin_px,
            camera,
            box_outlier_px: self.box_outlier_px,
            tracks: IdMap::default(),
            scratch: Scratch::default(),
            frame: 0,
            events: Vec::new(),
            road_seeds: Vec::new(),
            rejected: 0,
            lost_spots: Vec::new(),
        })
    }
}

#[derive(Debug, Clone)]
struct TrackMemory {
    class: RoadUserClass,
    bbox: BBox,
    filter: MotionFilter,
    abf: AngleBounceFilter,
    heading_source: Option<HeadingSource>,
    centre_offset_m: Option<[f64; 2]>,
    stationary_since_s: Option<f64>,
    /// Since when a stationary vehicle has been observed above the moving speed.
    moving_since_s: Option<f64>,
    hysteresis: [Hysteresis; 4],
    seen_this_frame: bool,
    observed_this_frame: bool,
    /// This frame's box was seen whole: no edge cut by the image border, no nearer road user
    /// overlapping it. Only such views may start a speeding episode: a cut or partly hidden box
    /// biases the ground point along the road, i.e. the speed.
    whole_view_this_frame: bool,
    /// Where the track's speed first settled (the filter's reference point), m, and whether it
    /// has since moved away from it by more than [`MOVED_M`]: a vehicle standing since it was
    /// first seen (a car parked at the kerb before the video began) forms no congestion queue.
    first_position_m: Option<[f64; 2]>,
    has_moved: bool,
    /// Position (m) and speed (m/s) last reported, for the events of a dropped track.
    last: Option<([f64; 2], f64)>,
    /// The filter runs on footprint centres from cuboid fits (not on bottom-centre points).
    centre_mode: bool,
    /// While on bottom-centre points: this track's boxes so far (`None` = no usable box that
    /// frame), replayed through the cuboid fit once the heading is known.
    history: VecDeque<Option<BoxObservation>>,
    /// Heading of the latest cuboid fit, degrees.
    fit_heading_deg: Option<f64>,
    /// This frame's cuboid fit was over-determined and not cut by the image border.
    checked_this_frame: bool,
    /// Observations to wait before the next try at switching to footprint centres.
    switch_cooldown: u32,
    /// Whether this track has looked for a lost stationary vehicle's spot to take up (once, when
    /// it is first at rest).
    spot_checked: bool,
    /// The box and the filter's position of the latest frame this track was observed at rest.
    rest_bbox: Option<BBox>,
    rest_position_m: Option<[f64; 2]>,
    /// The parked track whose spot this one took up: its next parked episode continues that one.
    continues_parked: Option<u64>,
}

impl TrackMemory {
    /// A frame without a usable observation: the filter predicts, except for a vehicle at rest,
    /// which stays where it stood (its last speed estimate, maybe spoilt by the traffic hiding
    /// it, is no motion to extrapolate).
    fn miss(&mut self) {
        if self.stationary_since_s.is_some() {
            self.filter.count_miss();
        } else {
            self.filter.predict_missed();
        }
    }
}

/// Where a stationary vehicle's track was lost (its box when last seen at rest), and since when
/// it had stood there.
#[derive(Debug, Clone, Copy)]
struct LostSpot {
    id: u64,
    /// Whether the lost track was parked.
    parked: bool,
    bbox: BBox,
    stationary_since_s: f64,
    lost_at_s: f64,
}

impl LostSpot {
    /// The spot an ending track leaves: a vehicle that has stood, seen at rest at least once.
    fn of(id: u64, t: &TrackMemory, lost_at_s: f64) -> Option<Self> {
        if !t.class.is_vehicle() {
            return None;
        }
        Some(Self {
            id,
            parked: t.hysteresis[TrafficState::Parked.index()].active,
            bbox: t.rest_bbox?,
            stationary_since_s: t.stationary_since_s?,
            lost_at_s,
        })
    }
}

/// Overlap (IoU) of a new track's box with a lost stationary vehicle's box above which it is that
/// vehicle seen again: a parked vehicle's box changes little, its neighbours' overlap it little.
const SPOT_IOU: f64 = 0.5;

/// A box as the cuboid fit takes it.
#[derive(Debug, Clone, Copy)]
struct BoxView<'a> {
    bbox: BBox,
    class: RoadUserClass,
    edge_weights: [f64; 4],
    /// Boxes of nearer road users overlapping this one.
    occluders: &'a [[f64; 4]],
    /// The image less its border margin, when the image size is known.
    image_region: Option<[f64; 4]>,
}

/// A [`BoxView`] kept in a track's history for the replay.
#[derive(Debug, Clone)]
struct BoxObservation {
    bbox: BBox,
    class: RoadUserClass,
    edge_weights: [f64; 4],
    occluders: Vec<[f64; 4]>,
    image_region: Option<[f64; 4]>,
}

impl BoxObservation {
    fn new(v: &BoxView<'_>) -> Self {
        Self {
            bbox: v.bbox,
            class: v.class,
            edge_weights: v.edge_weights,
            occluders: v.occluders.to_vec(),
            image_region: v.image_region,
        }
    }

    fn view(&self) -> BoxView<'_> {
        BoxView {
            bbox: self.bbox,
            class: self.class,
            edge_weights: self.edge_weights,
            occluders: &self.occluders,
            image_region: self.image_region,
        }
    }
}

/// Track ids are the tracker's small integers, not an adversary's keys: Fx hashing costs a
/// multiply where SipHash costs tens of nanoseconds.
type IdMap<V> = rustc_hash::FxHashMap<u64, V>;

/// Buffers reused from frame to frame.
#[derive(Debug, Clone, Default)]
struct Scratch {
    /// Per observation: edge weights and its range in `occluders`.
    context: Vec<([f64; 4], std::ops::Range<usize>)>,
    occluders: Vec<[f64; 4]>,
    boxes: Vec<[f64; 4]>,
    order: Vec<usize>,
    sorted: Vec<[f64; 4]>,
    hits: Vec<usize>,
    ids: Vec<u64>,
    classify: ClassifyScratch,
}

/// Buffers of [`BevAnalyser::classify`].
#[derive(Debug, Clone, Default)]
struct ClassifyScratch {
    prints: Vec<[[f64; 2]; 4]>,
    radius: Vec<f64>,
    enter: Vec<[bool; 4]>,
    exit: Vec<[bool; 4]>,
    parked_now: Vec<bool>,
    vehicle: Vec<bool>,
    vehicles: Vec<usize>,
    close_pairs: Vec<(usize, usize, f64)>,
    queue: Vec<usize>,
    reached: Vec<bool>,
    done: Vec<bool>,
    parent: Vec<usize>,
    enter_roots: Vec<usize>,
    exit_roots: Vec<usize>,
    sum: Vec<f64>,
    count: Vec<usize>,
    c_enter: Vec<bool>,
    c_stay: Vec<bool>,
    claims: Vec<u64>,
}

/// Distance from where a track's speed settled (or from where it last stood) beyond which it has
/// moved, m: more than a standing vehicle's position estimate wanders, less than a queue creeps
/// in a few seconds.
const MOVED_M: f64 = 2.0;

/// Whether `p` is more than [`MOVED_M`] from `from`.
fn moved(p: [f64; 2], from: [f64; 2]) -> bool {
    (p[0] - from[0]).hypot(p[1] - from[1]) > MOVED_M
}

/// Frames of box history kept for the replay (at least the speed warm-up).
const MAX_HISTORY: usize = 40;
/// Box edges a cuboid fit must keep to count as an observation.
const MIN_FIT_EDGES: usize = 2;
/// Squared Mahalanobis distance above which a cuboid-fit centre is rejected (a miss).
const GATE_DISTANCE2: f64 = 25.0;
/// Consecutive misses after which the gate opens again (the track re-synchronises).
const GATE_MAX_MISSES: u32 = 5;
/// Observations between two tries at switching a track to footprint centres.
const SWITCH_RETRY_FRAMES: u32 = 10;
/// Updates on bottom-centre points before the heading may be trusted for cuboid fits.
const HEADING_UPDATES: u32 = 5;

/// The BEV stage of the pipeline: feed it each frame's tracks, get each road user's metric
/// position, speed, heading, cuboid and states; state changes collect in an event stream.
#[derive(Debug, Clone)]
pub struct BevAnalyser {
    mapper: BevMapper,
    fps: f64,
    motion: MotionConfig,
    states: StateConfig,
    cuboids: CuboidBuilder,
    road: Option<RoadMask>,
    pixel_sigma: f64,
    speed_warmup_frames: u32,
    min_heading_speed_mps: f64,
    tangent_radius_m: f64,
    max_road_seeds: usize,
    image_size: Option<[u32; 2]>,
    border_margin_px: f64,
    camera: Option<CameraModel>,
    box_outlier_px: f64,
    tracks: IdMap<TrackMemory>,
    /// Per-frame buffers, kept so a frame allocates nothing but its output.
    scratch: Scratch,
    frame: u64,
    events: Vec<TrafficEvent>,
    road_seeds: Vec<Point2<f64>>,
    rejected: u64,
    /// Spots of stationary vehicles whose tracks were lost, oldest first.
    lost_spots: Vec<LostSpot>,
}

impl BevAnalyser {
    /// Starts a builder around a camera→BEV mapper.
    pub fn builder(mapper: BevMapper) -> BevAnalyserBuilder {
        BevAnalyserBuilder {
            mapper,
            fps: 25.0,
            motion: None,
            states: StateConfig::default(),
            cuboids: CuboidBuilder::default(),
            road: None,
            pixel_sigma: 1.5,
            speed_warmup_frames: 10,
            min_heading_speed_mps: 1.0,
            tangent_radius_m: 1.5,
            max_road_seeds: 200_000,
            image_size: None,
            border_margin_px: 2.0,
            camera: CameraSetting::Auto,
            box_outlier_px: 4.0,
        }
    }

    /// The camera model the analyser reads boxes with, if any.
    pub fn camera(&self) -> Option<&CameraModel> {
        self.camera.as_ref()
    }

    /// The mapper in use.
    pub fn mapper(&self) -> &BevMapper {
        &self.mapper
    }

    /// Sets (or replaces) the road mask, e.g. once enough trajectories have been seen to segment it.
    pub fn set_road(&mut self, road: RoadMask) {
        self.road = Some(road);
    }

    /// The road mask, if one is set.
    pub fn road(&self) -> Option<&RoadMask> {
        self.road.as_ref()
    }

    /// Satellite pixels of moving vehicles' observed ground points so far: the seeds for
    /// [`crate::RoadSegmenter::segment`].
    pub fn road_seeds(&self) -> &[Point2<f64>] {
        &self.road_seeds
    }

    /// Index of the next frame.
    pub fn frame(&self) -> u64 {
        self.frame
    }

    /// Observations dropped so far because their ground point could not be mapped (above the
    /// horizon, non-finite).
    pub fn rejected_observations(&self) -> u64 {
        self.rejected
    }

    /// Takes the events collected since the last call.
    pub fn drain_events(&mut self) -> Vec<TrafficEvent> {
        std::mem::take(&mut self.events)
    }

    /// Processes one frame: every track present (observed or only predicted by the tracker);
    /// tracks absent from the list are predicted for up to `max_predicted_frames` and then
    /// dropped. Returns the state of every live road user, sorted by id.
    pub fn update(&mut self, observations: &[TrackObservation]) -> Vec<RoadUserState> {
        let frame = self.frame;
        self.frame += 1;
        let time_s = frame as f64 / self.fps;
        for t in self.tracks.values_mut() {
            t.seen_this_frame = false;
            t.observed_this_frame = false;
            t.whole_view_this_frame = false;
            t.checked_this_frame = false;
        }
        let mut scratch = std::mem::take(&mut self.scratch);
        self.box_context(observations, &mut scratch);
        for (obs, (weights, range)) in observations.iter().zip(&scratch.context) {
            self.absorb(obs, *weights, &scratch.occluders[range.clone()]);
            if let Some(t) = self.tracks.get_mut(&obs.id)
                && t.observed_this_frame
            {
                t.whole_view_this_frame = range.is_empty() && weights.iter().all(|&w| w > 0.0);
            }
        }
        // Unseen tracks: predict or drop.
        let (max_missed, max_held) = (
            self.motion.max_predicted_frames,
            self.motion.max_held_frames,
        );
        let dropped = &mut scratch.ids;
        dropped.clear();
        for (&id, t) in self.tracks.iter_mut() {
            // Tracks seen without a usable observation were already predicted in `absorb`.
            if !t.seen_this_frame {
                t.miss();
                if !t.centre_mode {
                    push_history(&mut t.history, None);
                }
            }
            let limit = if t.stationary_since_s.is_some() {
                max_missed.max(max_held)
            } else {
                max_missed
            };
            if t.filter.missed() > limit {
                dropped.push(id);
            }
        }
        dropped.sort_unstable();
        for &id in dropped.iter() {
            if let Some(t) = self.tracks.remove(&id) {
                self.close_states(id, &t, frame, time_s);
                self.lost_spots.extend(LostSpot::of(id, &t, time_s));
            }
        }
        let memory_s = self.states.parked_memory_s;
        self.lost_spots
            .retain(|spot| time_s - spot.lost_at_s <= memory_s);
        let ids = &mut scratch.ids;
        ids.clear();
        ids.extend(self.tracks.keys().copied());
        ids.sort_unstable();
        let mut out: Vec<RoadUserState> = Vec::with_capacity(ids.len());
        for &id in ids.iter() {
            self.kinematics(id, frame, time_s, &mut out);
        }
        self.classify(&mut out, frame, time_s, &mut scratch.classify);
        for s in &out {
            if let Some(t) = self.tracks.get_mut(&s.id) {
                t.last = Some((s.position_m, s.speed.map_or(0.0, |v| v.mps)));
            }
        }
        self.scratch = scratch;
        out
    }

    /// Per observation: the weight of each box edge (left, top, right, bottom; 0 for an edge on
    /// the image border, i.e. cut) and the boxes of nearer road users overlapping it (which may
    /// hide some of its edges), into `scratch.context` and `scratch.occluders`.
    fn box_context(&self, observations: &[TrackObservation], scratch: &mut Scratch) {
        let m = self.border_margin_px;
        scratch.context.clear();
        scratch.occluders.clear();
        let boxes = &mut scratch.boxes;
        boxes.clear();
        boxes.extend(observations.iter().map(|o| {
            let b = o.bbox;
            [b.x1, b.y1, b.x2, b.y2]
        }));
        for o in observations {
            let b = o.bbox;
            let mut w = [1.0; 4];
            if let Some([iw, ih]) = self.image_size {
                let (iw, ih) = (f64::from(iw), f64::from(ih));
                for (e, cut) in [b.x1 <= m, b.y1 <= m, b.x2 >= iw - m, b.y2 >= ih - m]
                    .into_iter()
                    .enumerate()
                {
                    if cut {
                        w[e] = 0.0;
                    }
                }
            }
            scratch.context.push((w, 0..0));
        }
        // On a ground plane the nearer road user stands lower in the image: only boxes whose
        // bottom is lower can hide one, so with the boxes in order of their bottom edge each
        // looks only at those after it (half the pairs).
        let order = &mut scratch.order;
        order.clear();
        order.extend(0..boxes.len());
        order.sort_unstable_by(|&a, &b| boxes[a][3].total_cmp(&boxes[b][3]));
        // The boxes themselves in that order, so the inner loop reads memory in sequence.
        let sorted = &mut scratch.sorted;
        sorted.clear();
        sorted.extend(order.iter().map(|&j| boxes[j]));
        let hits = &mut scratch.hits;
        hits.clear();
        hits.resize(boxes.len(), 0);
        for (p, (&i, b)) in order.iter().zip(sorted.iter()).enumerate() {
            let later = &sorted[p + 1..];
            // Every index is written and kept (the count advanced) only when its box occludes:
            // no branch per pair to mispredict.
            let mut kept = 0;
            for (q, c) in later.iter().enumerate() {
                let overlaps = (c[3] > b[3])
                    & (c[0] <= b[2])
                    & (c[2] >= b[0])
                    & (c[1] <= b[3])
                    & (c[3] >= b[1]);
                hits[kept] = q;
                kept += usize::from(overlaps);
            }
            let start = scratch.occluders.len();
            scratch
                .occluders
                .extend(hits[..kept].iter().map(|&q| later[q]));
            scratch.context[i].1 = start..start + kept;
        }
    }

    fn absorb(&mut self, obs: &TrackObservation, edge_weights: [f64; 4], occluders: &[[f64; 4]]) {
        let box_obs = BoxView {
            bbox: obs.bbox,
            class: obs.class,
            edge_weights,
            occluders,
            image_region: self.image_size.map(|[w, h]| {
                let m = self.border_margin_px;
                [m, m, f64::from(w) - m, f64::from(h) - m]
            }),
        };
        if let (Some(camera), Some(t)) = (&self.camera, self.tracks.get_mut(&obs.id)) {
            if t.seen_this_frame {
                return; // a duplicate id in one frame: keep the first
            }
            if t.centre_mode {
                t.seen_this_frame = true;
                t.class = obs.class;
                t.bbox = obs.bbox;
                let (heading, heading_sigma) = heading_prior(t, self.min_heading_speed_mps);
                let fit = if obs.observed {
                    fit_centre(
                        camera,
                        &self.cuboids,
                        &box_obs,
                        (heading, heading_sigma),
                        t.filter.predicted_position_m(),
                        self.pixel_sigma,
                        self.box_outlier_px,
                    )
                } else {
                    None
                };
                match fit {
                    Some(CentreFit {
                        centre_m: centre,
                        covariance_m2: r,
                        heading_deg: fitted_heading,
                        checked,
                    }) => {
                        t.filter.predict();
                        // Gate: a fit far outside the prediction (a wrong edge the fit could not
                        // tell) is a miss, unless the track has been missing for a while.
                        let plausible = t
                            .filter
                            .innovation_distance2(centre, r)
                            .is_some_and(|d2| d2 <= GATE_DISTANCE2)
                            || t.filter.missed() >= GATE_MAX_MISSES;
                        if plausible && t.filter.update_with_covariance(centre, r).is_ok() {
                            t.observed_this_frame = true;
                            t.fit_heading_deg = Some(fitted_heading);
                            t.checked_this_frame = checked;
                        } else {
                            // As `predict_missed`, the prediction already made.
                            t.filter.count_miss();
                        }
                    }
                    None => t.miss(),
                }
                return;
            }
        }
        let g = Point2::new(obs.ground_point_px[0], obs.ground_point_px[1]);
        let cut = self.image_size.is_some_and(|[w, h]| {
            let m = self.border_margin_px;
            obs.bbox.x1 <= m || obs.bbox.x2 >= f64::from(w) - m || obs.bbox.y2 >= f64::from(h) - m
        });
        let mapped = if obs.observed && !cut {
            self.mapper.camera_to_metres_with_jacobian(g).ok()
        } else {
            None
        };
        if obs.observed && !cut && mapped.is_none() {
            self.rejected += 1;
        }
        let covariance = mapped.map(|(_, j)| {
            let s2 = self.pixel_sigma * self.pixel_sigma;
            // R = σ² J Jᵀ, plus a small floor so an (almost) degenerate Jacobian stays invertible.
            let floor = 1e-4;
            [
                [
                    s2 * (j[0][0] * j[0][0] + j[0][1] * j[0][1]) + floor,
                    s2 * (j[0][0] * j[1][0] + j[0][1] * j[1][1]),
                ],
                [
                    s2 * (j[0][0] * j[1][0] + j[0][1] * j[1][1]),
                    s2 * (j[1][0] * j[1][0] + j[1][1] * j[1][1]) + floor,
                ],
            ]
        });
        match self.tracks.get_mut(&obs.id) {
            Some(t) => {
                if t.seen_this_frame {
                    return; // a duplicate id in one frame: keep the first
                }
                t.seen_this_frame = true;
                t.class = obs.class;
                t.bbox = obs.bbox;
                match (mapped, covariance) {
                    (Some((m, _)), Some(r)) => {
                        t.filter.predict();
                        if t.filter.update_with_covariance([m.x, m.y], r).is_ok() {
                            t.observed_this_frame = true;
                        }
                    }
                    _ => t.miss(),
                }
                // The history is only ever replayed through a camera.
                if self.camera.is_some() {
                    push_history(&mut t.history, obs.observed.then_some(&box_obs));
                }
                if let Some(camera) = &self.camera {
                    switch_to_centres(
                        t,
                        camera,
                        &self.mapper,
                        &self.cuboids,
                        &self.motion,
                        self.pixel_sigma,
                        self.box_outlier_px,
                        self.min_heading_speed_mps,
                    );
                }
            }
            None => {
                let (Some((m, _)), Some(r)) = (mapped, covariance) else {
                    return; // a track must start from a real observation
                };
                let Ok(filter) = MotionFilter::with_covariance(&self.motion, [m.x, m.y], r) else {
                    self.rejected += 1;
                    return;
                };
                self.tracks.insert(
                    obs.id,
                    TrackMemory {
                        class: obs.class,
                        bbox: obs.bbox,
                        filter,
                        abf: AngleBounceFilter::new(),
                        heading_source: None,
                        centre_offset_m: None,
                        stationary_since_s: None,
                        moving_since_s: None,
                        hysteresis: [Hysteresis::default(); 4],
                        seen_this_frame: true,
                        observed_this_frame: true,
                        whole_view_this_frame: false,
                        first_position_m: None,
                        has_moved: false,
                        last: None,
                        centre_mode: false,
                        history: VecDeque::from([Some(BoxObservation::new(&box_obs))]),
                        fit_heading_deg: None,
                        checked_this_frame: false,
                        switch_cooldown: 0,
                        spot_checked: false,
                        rest_bbox: None,
                        rest_position_m: None,
                        continues_parked: None,
                    },
                );
            }
        }
    }

    /// Speed, heading, cuboid and border distance of one track (no states yet).
    /// (Pushed straight into `out`: the state is large, and a returned one is copied twice.)
    fn kinematics(&mut self, id: u64, frame: u64, time_s: f64, out: &mut Vec<RoadUserState>) {
        let warmup = self.speed_warmup_frames;
        let min_heading_speed = self.min_heading_speed_mps;
        let Some(t) = self.tracks.get_mut(&id) else {
            return;
        };
        let ground_m = t.filter.position_m();
        let velocity = t.filter.velocity_mps();
        let warm = t.filter.updates() >= warmup.max(1);
        let speed = warm.then(|| t.filter.speed());
        let moving = speed.is_some_and(|s| s.mps >= min_heading_speed);
        // Heading: ABF on the filtered velocity's direction while moving.
        let mut heading = t.abf.heading_deg();
        if moving {
            heading = Some(t.abf.update(heading_deg(velocity[0], velocity[1])));
            t.heading_source = Some(HeadingSource::Motion);
        }
        let ground_sat = self
            .mapper
            .metres_to_satellite_px(Point2::new(ground_m[0], ground_m[1]));
        let radius_px = self.tangent_radius_m / self.mapper.metres_per_pixel();
        let tangent = match &self.road {
            Some(road) if !moving && t.heading_source != Some(HeadingSource::Motion) => {
                road.boundary_tangent_deg(ground_sat, radius_px)
            }
            _ => None,
        };
        if let Some(tangent) = tangent {
            // A line has two senses: keep the one nearer the previous heading.
            let chosen = match heading {
                Some(h) if wrap_deg(tangent - h).abs() > 90.0 => wrap_deg(tangent + 180.0),
                _ => tangent,
            };
            heading = Some(chosen);
            t.abf = AngleBounceFilter::with_heading(chosen);
            t.heading_source = Some(HeadingSource::RoadBoundary);
        }
        if self.road_seeds.len() < self.max_road_seeds
            && t.observed_this_frame
            && (!t.centre_mode || t.checked_this_frame)
            && moving
            && t.class.is_vehicle()
        {
            self.road_seeds.push(ground_sat);
        }
        let pedestrian = !t.class.is_vehicle();
        let cuboid_heading = heading.or(pedestrian.then_some(0.0));
        if let (true, Some(camera)) = (t.centre_mode, &self.camera) {
            // The filter runs on footprint centres: the cuboid stands there.
            // The cuboid takes the heading its fit found (consistent with its centre).
            let cuboid = cuboid_heading.and_then(|h| {
                let h = t.fit_heading_deg.unwrap_or(h);
                self.cuboids
                    .build_with_camera(camera, ground_m, h, t.class)
                    .ok()
            });
            // The reference point: the bottom centre of the cuboid's image, on the ground.
            let reference_m = cuboid
                .and_then(|c| {
                    let xs = c.image_corners().map(|p| p[0]);
                    let bottom = c
                        .image_corners()
                        .iter()
                        .map(|p| p[1])
                        .fold(f64::MIN, f64::max);
                    let left = xs.iter().copied().fold(f64::MAX, f64::min);
                    let right = xs.iter().copied().fold(f64::MIN, f64::max);
                    self.mapper
                        .camera_to_metres(Point2::new(0.5 * (left + right), bottom))
                        .ok()
                })
                .map_or(ground_m, |p| [p.x, p.y]);
            let satellite = ground_sat;
            let road_border_distance_m = self.road.as_ref().and_then(|r| {
                r.nearest_boundary(satellite)
                    .map(|(_, d)| d * self.mapper.metres_per_pixel())
            });
            out.push(RoadUserState {
                id,
                class: t.class,
                frame,
                time_s,
                position_m: ground_m,
                ground_point_m: reference_m,
                satellite_px: [satellite.x, satellite.y],
                velocity_mps: velocity,
                speed,
                heading_deg: heading,
                heading_source: heading.and(t.heading_source),
                cuboid,
                road_border_distance_m,
                states: StateFlags::default(),
                predicted: !t.observed_this_frame,
            });
            return;
        }
        let cuboid = cuboid_heading.and_then(|h| {
            let g_img = self
                .mapper
                .metres_to_camera(Point2::new(ground_m[0], ground_m[1]))
                .ok()?;
            let initial = t
                .centre_offset_m
                .map(|o| [ground_m[0] + o[0], ground_m[1] + o[1]]);
            self.cuboids
                .fit_to_ground_point(
                    &self.mapper,
                    [g_img.x, g_img.y],
                    t.class,
                    h,
                    t.bbox.height(),
                    initial,
                )
                .ok()
        });
        t.centre_offset_m =
            cuboid.map(|c| [c.centre_m[0] - ground_m[0], c.centre_m[1] - ground_m[1]]);
        let position_m = cuboid.map_or(ground_m, |c| c.centre_m);
        let satellite = self
            .mapper
            .metres_to_satellite_px(Point2::new(position_m[0], position_m[1]));
        let road_border_distance_m = self.road.as_ref().and_then(|r| {
            r.nearest_boundary(satellite)
                .map(|(_, d)| d * self.mapper.metres_per_pixel())
        });
        out.push(RoadUserState {
            id,
            class: t.class,
            frame,
            time_s,
            position_m,
            ground_point_m: ground_m,
            satellite_px: [satellite.x, satellite.y],
            velocity_mps: velocity,
            speed,
            heading_deg: heading,
            heading_source: heading.and(t.heading_source),
            cuboid,
            road_border_distance_m,
            states: StateFlags::default(),
            predicted: !t.observed_this_frame,
        });
    }

    /// Decides the traffic states of all road users of this frame and records transitions.
    fn classify(
        &mut self,
        users: &mut [RoadUserState],
        frame: u64,
        time_s: f64,
        sc: &mut ClassifyScratch,
    ) {
        self.take_up_spots(users, frame, time_s, &mut sc.claims);
        let cfg = self.states;
        let n = users.len();
        let speed_of = |s: &RoadUserState| s.speed.map_or(0.0, |v| v.mps);
        let priors = self.cuboids.size_priors();
        sc.prints.clear();
        sc.prints.extend(users.iter().map(|s| match &s.cuboid {
            Some(c) => c.floor_m,
            None => {
                let size = priors.get(s.class);
                crate::cuboid::floor_corners_m(s.position_m, 0.0, size.width_m, size.width_m)
            }
        }));
        // Half the footprint diagonal, per class (not per road user).
        let class_radius = RoadUserClass::ALL.map(|c| {
            let size = priors.get(c);
            0.5 * size.length_m.hypot(size.width_m)
        });
        sc.radius.clear();
        sc.radius
            .extend(users.iter().map(|s| class_radius[s.class.index()]));
        let (prints, radius) = (&sc.prints, &sc.radius);
        // Parked (needed first: collision risk and congestion ignore parked vehicles).
        let (enter, exit) = (&mut sc.enter, &mut sc.exit);
        enter.clear();
        enter.resize(n, [false; 4]);
        exit.clear();
        exit.resize(n, [false; 4]);
        for (k, s) in users.iter().enumerate() {
            let Some(t) = self.tracks.get_mut(&s.id) else {
                continue;
            };
            if !s.class.is_vehicle() {
                t.stationary_since_s = None;
                exit[k][TrafficState::Parked.index()] = true;
                continue;
            }
            // On the filter's own reference point (the reported position gains the box centre
            // offset once it is known, a jump of half a length that is no motion).
            if s.speed.is_some() && !s.predicted && !t.has_moved {
                let p = t.filter.position_m();
                let first = *t.first_position_m.get_or_insert(p);
                t.has_moved = moved(p, first);
            }
            let v = speed_of(s);
            let stationary = s.speed.is_some() && v < cfg.stationary_speed_mps;
            if stationary {
                t.stationary_since_s.get_or_insert(time_s);
                if t.observed_this_frame {
                    t.rest_bbox = Some(t.bbox);
                    t.rest_position_m = Some(t.filter.position_m());
                }
            }
            if !s.predicted && s.speed.is_some() && v > cfg.moving_speed_mps {
                let since = *t.moving_since_s.get_or_insert(time_s);
                // And away from where it stood: a box corrupted by passing traffic makes the speed
                // estimate spike for a while, but moves the position little.
                let p = t.filter.position_m();
                let away = t.rest_position_m.is_none_or(|r| moved(p, r));
                if time_s - since >= cfg.moving_after_s && away {
                    t.stationary_since_s = None;
                    t.continues_parked = None;
                }
            } else {
                t.moving_since_s = None;
            }
            let long_enough = t
                .stationary_since_s
                .is_some_and(|since| time_s - since >= cfg.parked_after_s);
            let size = priors.get(s.class);
            let near_border = s.road_border_distance_m.map_or(self.road.is_none(), |d| {
                d - 0.5 * size.width_m <= cfg.parked_border_distance_m
            });
            // At rest now, not only over the timer: a timer that survived a brief speed spike
            // must not start the episode while the estimate is still settling.
            enter[k][TrafficState::Parked.index()] = stationary && long_enough && near_border;
            exit[k][TrafficState::Parked.index()] = t.stationary_since_s.is_none();
        }
        let parked_now = &mut sc.parked_now;
        parked_now.clear();
        parked_now.extend(users.iter().enumerate().map(|(k, s)| {
            let h = self.tracks.get(&s.id).map_or(Hysteresis::default(), |t| {
                t.hysteresis[TrafficState::Parked.index()]
            });
            let mut h2 = h;
            h2.step(enter[k][0], exit[k][0], cfg.enter_frames, cfg.exit_frames);
            h2.active
        }));
        // Speeding.
        for (k, s) in users.iter().enumerate() {
            if s.class.is_vehicle() {
                if let Some(v) = s.speed {
                    let whole = self
                        .tracks
                        .get(&s.id)
                        .is_some_and(|t| t.whole_view_this_frame);
                    enter[k][TrafficState::Speeding.index()] = whole
                        && v.mps - cfg.speeding_confidence_sigmas * v.sigma_mps
                            > cfg.speed_limit_mps;
                    exit[k][TrafficState::Speeding.index()] =
                        v.mps < cfg.speed_limit_mps - cfg.speeding_exit_margin_mps;
                }
            } else {
                exit[k][TrafficState::Speeding.index()] = true;
            }
        }
        // Collision risk: pedestrians near a non-parked vehicle's footprint.
        for k in 0..n {
            if users[k].class.is_vehicle() {
                exit[k][TrafficState::CollisionRisk.index()] = true;
                continue;
            }
            let p = users[k].position_m;
            let mut nearest = f64::INFINITY;
            for j in 0..n {
                if j == k || !users[j].class.is_vehicle() || parked_now[j] {
                    continue;
                }
                let q = users[j].position_m;
                let (dx, dy, reach) = (
                    p[0] - q[0],
                    p[1] - q[1],
                    radius[j] + cfg.collision_exit_distance_m,
                );
                if dx * dx + dy * dy > reach * reach {
                    continue;
                }
                // Body-to-vehicle gap: the pedestrian's footprint against the vehicle's.
                nearest = nearest.min(polygon_gap(&prints[k], &prints[j]));
            }
            enter[k][TrafficState::CollisionRisk.index()] = nearest < cfg.collision_distance_m;
            exit[k][TrafficState::CollisionRisk.index()] = nearest > cfg.collision_exit_distance_m;
        }
        // Congestion: groups of non-parked vehicles closer than the gap, slow on average.
        // A vehicle whose speed has not settled yet is of unknown motion, and one that has stood
        // since it was first seen is parked, not queued (the parked timer may still run): neither
        // forms a queue.
        let vehicle = &mut sc.vehicle;
        vehicle.clear();
        vehicle.extend((0..n).map(|k| {
            users[k].class.is_vehicle()
                && !parked_now[k]
                && users[k].speed.is_some()
                && self.tracks.get(&users[k].id).is_some_and(|t| t.has_moved)
        }));
        let vehicles = &mut sc.vehicles;
        vehicles.clear();
        vehicles.extend((0..n).filter(|&k| vehicle[k]));
        // Footprint gaps of the vehicle pairs that could be close under either threshold. A
        // group slow on average has a member slower than the threshold, so only the groups
        // reached from such a member matter: gaps are measured outwards from the slow vehicles
        // (each pair once), and a group of fast vehicles costs nothing.
        let widest = cfg.congestion_gap_m.max(cfg.congestion_exit_gap_m);
        let slow = cfg.congestion_speed_mps.max(cfg.congestion_exit_speed_mps);
        let (close_pairs, queue) = (&mut sc.close_pairs, &mut sc.queue);
        let (reached, done) = (&mut sc.reached, &mut sc.done);
        close_pairs.clear();
        queue.clear();
        reached.clear();
        reached.resize(n, false);
        done.clear();
        done.resize(n, false);
        for &k in vehicles.iter() {
            if speed_of(&users[k]) < slow {
                reached[k] = true;
                queue.push(k);
            }
        }
        let mut head = 0;
        while head < queue.len() {
            let from = queue[head];
            head += 1;
            done[from] = true;
            for &to in vehicles.iter() {
                if done[to] {
                    continue;
                }
                let (a, b) = (from.min(to), from.max(to));
                let (p, q) = (users[a].position_m, users[b].position_m);
                let reach = radius[a] + radius[b] + widest;
                let (dx, dy) = (p[0] - q[0], p[1] - q[1]);
                if dx * dx + dy * dy > reach * reach {
                    continue;
                }
                let gap = polygon_gap(&prints[a], &prints[b]);
                if gap < widest {
                    close_pairs.push((a, b, gap));
                    if !reached[to] {
                        reached[to] = true;
                        queue.push(to);
                    }
                }
            }
        }
        // Union-find over close pairs: the group root of every user.
        fn groups(
            n: usize,
            pairs: &[(usize, usize, f64)],
            gap: f64,
            parent: &mut Vec<usize>,
            roots: &mut Vec<usize>,
        ) {
            fn find(parent: &mut [usize], mut i: usize) -> usize {
                while parent[i] != i {
                    parent[i] = parent[parent[i]];
                    i = parent[i];
                }
                i
            }
            parent.clear();
            parent.extend(0..n);
            for &(a, b, g) in pairs {
                if g < gap {
                    let (ra, rb) = (find(parent, a), find(parent, b));
                    parent[ra] = rb;
                }
            }
            roots.clear();
            roots.extend((0..n).map(|i| find(parent, i)));
        }
        let congested_under = |speed: f64,
                               roots: &[usize],
                               sum: &mut Vec<f64>,
                               count: &mut Vec<usize>,
                               out: &mut Vec<bool>| {
            sum.clear();
            sum.resize(n, 0.0);
            count.clear();
            count.resize(n, 0);
            for &k in vehicles.iter() {
                sum[roots[k]] += speed_of(&users[k]);
                count[roots[k]] += 1;
            }
            out.clear();
            out.extend((0..n).map(|k| {
                let r = roots[k];
                vehicle[k] && count[r] >= 2 && sum[r] / (count[r] as f64) < speed
            }));
        };
        groups(
            n,
            close_pairs,
            cfg.congestion_gap_m,
            &mut sc.parent,
            &mut sc.enter_roots,
        );
        groups(
            n,
            close_pairs,
            cfg.congestion_exit_gap_m,
            &mut sc.parent,
            &mut sc.exit_roots,
        );
        congested_under(
            cfg.congestion_speed_mps,
            &sc.enter_roots,
            &mut sc.sum,
            &mut sc.count,
            &mut sc.c_enter,
        );
        congested_under(
            cfg.congestion_exit_speed_mps,
            &sc.exit_roots,
            &mut sc.sum,
            &mut sc.count,
            &mut sc.c_stay,
        );
        for k in 0..n {
            enter[k][TrafficState::Congested.index()] = sc.c_enter[k];
            exit[k][TrafficState::Congested.index()] = !sc.c_stay[k];
        }
        // A frame without an observation can keep a state but not start one.
        for (k, s) in users.iter().enumerate() {
            if s.predicted {
                enter[k] = [false; 4];
            }
        }
        // Step the hysteresis and emit events.
        for (k, s) in users.iter_mut().enumerate() {
            let Some(t) = self.tracks.get_mut(&s.id) else {
                continue;
            };
            for state in TrafficState::ALL {
                let i = state.index();
                if let Some(transition) =
                    t.hysteresis[i].step(enter[k][i], exit[k][i], cfg.enter_frames, cfg.exit_frames)
                {
                    self.events.push(TrafficEvent {
                        state,
                        transition,
                        id: s.id,
                        class: s.class,
                        frame,
                        time_s,
                        position_m: s.position_m,
                        speed_mps: speed_of(s),
                        continues_id: (state == TrafficState::Parked
                            && transition == Transition::Entered)
                            .then(|| t.continues_parked.take())
                            .flatten(),
                    });
                }
                s.states.set(state, t.hysteresis[i].active);
            }
        }
    }

    /// A new track at rest where a vehicle at rest was lost, or is hidden (held), is most likely
    /// that vehicle seen again (after a bus passed, say): it keeps the time the vehicle has stood
    /// there, and the hidden one's track ends. Each track looks once, when first at rest.
    fn take_up_spots(
        &mut self,
        users: &[RoadUserState],
        frame: u64,
        time_s: f64,
        claims: &mut Vec<u64>,
    ) {
        let at_rest = self.states.stationary_speed_mps;
        claims.clear();
        claims.extend(
            users
                .iter()
                .filter(|s| {
                    s.class.is_vehicle()
                        && !s.predicted
                        && s.speed.is_some_and(|v| v.mps < at_rest)
                        && self.tracks.get(&s.id).is_some_and(|t| !t.spot_checked)
                })
                .map(|s| s.id),
        );
        for &id in claims.iter() {
            let Some(t) = self.tracks.get_mut(&id) else {
                continue;
            };
            t.spot_checked = true;
            if t.has_moved || t.stationary_since_s.is_some() {
                continue;
            }
            let bbox = t.bbox;
            let on_spot = |rest: Option<BBox>| rest.is_some_and(|b| b.iou(&bbox) >= SPOT_IOU);
            let hidden = self
                .tracks
                .iter()
                .filter(|&(&other, o)| {
                    other != id
                        && o.filter.missed() > 0
                        && o.stationary_since_s.is_some()
                        && on_spot(o.rest_bbox)
                })
                .map(|(&other, _)| other)
                .min();
            let taken = match hidden.and_then(|other| Some((other, self.tracks.remove(&other)?))) {
                Some((other, old)) => {
                    self.close_states(other, &old, frame, time_s);
                    LostSpot::of(other, &old, time_s)
                }
                None => self
                    .lost_spots
                    .iter()
                    .position(|spot| on_spot(Some(spot.bbox)))
                    .map(|i| self.lost_spots.remove(i)),
            };
            if let (Some(t), Some(spot)) = (self.tracks.get_mut(&id), taken) {
                t.stationary_since_s = Some(spot.stationary_since_s);
                t.continues_parked = spot.parked.then_some(spot.id);
            }
        }
    }

    /// A dropped track leaves every state it was in.
    fn close_states(&mut self, id: u64, t: &TrackMemory, frame: u64, time_s: f64) {
        for state in TrafficState::ALL {
            if t.hysteresis[state.index()].active {
                let (position_m, speed_mps) = t.last.unwrap_or((t.filter.position_m(), 0.0));
                self.events.push(TrafficEvent {
                    state,
                    transition: Transition::Left,
                    id,
                    class: t.class,
                    frame,
                    time_s,
                    position_m,
                    speed_mps,
                    continues_id: None,
                });
            }
        }
    }
}

/// Appends a frame to a track's box history, dropping the oldest beyond [`MAX_HISTORY`] (whose
/// occluder buffer the new entry reuses).
fn push_history(history: &mut VecDeque<Option<BoxObservation>>, entry: Option<&BoxView<'_>>) {
    let oldest = if history.len() >= MAX_HISTORY {
        history.pop_front().flatten()
    } else {
        None
    };
    history.push_back(entry.map(|v| match oldest {
        Some(mut o) => {
            o.occluders.clear();
            o.occluders.extend_from_slice(v.occluders);
            BoxObservation {
                bbox: v.bbox,
                class: v.class,
                edge_weights: v.edge_weights,
                occluders: o.occluders,
                image_region: v.image_region,
            }
        }
        None => BoxObservation::new(v),
    }));
    while history.len() > MAX_HISTORY {
        history.pop_front();
    }
}

/// The heading prior of a track's next cuboid fit and its one-sigma uncertainty, degrees: the
/// filtered heading, as uncertain as the direction of the filtered velocity.
fn heading_prior(t: &TrackMemory, min_heading_speed_mps: f64) -> (f64, f64) {
    let v = t.filter.velocity_mps();
    let heading = t
        .abf
        .heading_deg()
        .unwrap_or_else(|| heading_deg(v[0], v[1]));
    let speed = (v[0] * v[0] + v[1] * v[1]).sqrt();
    if speed < min_heading_speed_mps.max(1e-6) {
        return (heading, 5.0); // at rest: the heading held from the motion
    }
    // Velocity variance across the direction of motion.
    let p = t.filter.velocity_covariance();
    let (ux, uy) = (-v[1] / speed, v[0] / speed);
    let across = ux * ux * p[0][0] + 2.0 * ux * uy * p[0][1] + uy * uy * p[1][1];
    let sigma = across.max(0.0).sqrt().atan2(speed).to_degrees();
    (heading, sigma.clamp(1.0, 30.0))
}

/// The footprint centre of a box through the cuboid fit, with its covariance (m²) and the
/// fitted heading (degrees), and whether the fit was over-determined and uncut.
fn fit_centre(
    camera: &CameraModel,
    cuboids: &CuboidBuilder,
    obs: &BoxView<'_>,
    (heading_deg, heading_sigma_deg): (f64, f64),
    initial_centre_m: [f64; 2],
    sigma_px: f64,
    outlier_px: f64,
) -> Option<CentreFit> {
    let size = cuboids.size_priors().get(obs.class);
    let b = obs.bbox;
    let fit = fit_box_cheap(
        camera,
        &BoxFitRequest {
            bbox: [b.x1, b.y1, b.x2, b.y2],
            size_m: [size.length_m, size.width_m, size.height_m],
            heading_deg,
            heading_sigma_deg,
            initial_centre_m,
            edge_weights: obs.edge_weights,
            occluders: obs.occluders,
            image_region: obs.image_region,
            sigma_px,
            outlier_px,
        },
    )
    .ok()?;
    let edges = fit.edges_used.iter().filter(|&&u| u).count();
    if edges < MIN_FIT_EDGES {
        return None;
    }
    let mut r = fit.covariance_m2;
    // A small floor keeps a near-degenerate fit from pinning the filter.
    r[0][0] += 1e-4;
    r[1][1] += 1e-4;
    // Two edges fix two unknowns with nothing left to check them by; with three or more, and
    // none on the image border, the centre is trusted as a road seed too.
    let checked = edges >= 3 && obs.edge_weights.iter().all(|&w| w > 0.0);
    Some(CentreFit {
        centre_m: fit.centre_m,
        covariance_m2: r,
        heading_deg: fit.heading_deg,
        checked,
    })
}

/// A cuboid-fit observation for the motion filter.
struct CentreFit {
    centre_m: [f64; 2],
    covariance_m2: [[f64; 2]; 2],
    heading_deg: f64,
    /// Over-determined (three or more edges) and not cut by the image border.
    checked: bool,
}

/// Once a track on bottom-centre points has a trustworthy heading, re-runs its motion filter
/// from the start of its box history on cuboid-fit footprint centres, and keeps it on them.
#[allow(clippy::too_many_arguments)]
fn switch_to_centres(
    t: &mut TrackMemory,
    camera: &CameraModel,
    mapper: &BevMapper,
    cuboids: &CuboidBuilder,
    motion: &MotionConfig,
    sigma_px: f64,
    outlier_px: f64,
    min_heading_speed_mps: f64,
) {
    if t.centre_mode || t.filter.updates() < HEADING_UPDATES {
        return;
    }
    if t.switch_cooldown > 0 {
        t.switch_cooldown -= 1;
        return;
    }
    let speed = t.filter.speed();
    if speed.mps < min_heading_speed_mps.max(1e-6) || speed.sigma_mps > 0.25 * speed.mps {
        return;
    }
    let (heading, heading_sigma) = heading_prior(t, min_heading_speed_mps);
    let mut filter: Option<MotionFilter> = None;
    // The boxes before the first one a fit could use (hidden or cut) are dropped if this try
    // fails: they would be tried in vain again.
    let mut unusable = t.history.len();
    for (i, entry) in t.history.iter().enumerate() {
        match filter.as_mut() {
            None => {
                let Some(obs) = entry else { continue };
                let obs = &obs.view();
                let g = obs.bbox.ground_point();
                let Ok(start) = mapper.camera_to_metres(Point2::new(g[0], g[1])) else {
                    continue;
                };
                if let Some(CentreFit {
                    centre_m: centre,
                    covariance_m2: r,
                    ..
                }) = fit_centre(
                    camera,
                    cuboids,
                    obs,
                    (heading, heading_sigma),
                    [start.x, start.y],
                    sigma_px,
                    outlier_px,
                ) {
                    filter = MotionFilter::with_covariance(motion, centre, r).ok();
                    if filter.is_some() {
                        unusable = i;
                    }
                }
            }
            Some(f) => {
                let fit = entry.as_ref().and_then(|obs| {
                    fit_centre(
                        camera,
                        cuboids,
                        &obs.view(),
                        (heading, heading_sigma),
                        f.predicted_position_m(),
                        sigma_px,
                        outlier_px,
                    )
                });
                match fit {
                    Some(CentreFit {
                        centre_m: centre,
                        covariance_m2: r,
                        ..
                    }) => {
                        f.predict();
                        if f.update_with_covariance(centre, r).is_err() {
                            f.predict_missed();
                        }
                    }
                    None => {
                        f.predict_missed();
                    }
                }
            }
        }
    }
    // The replayed filter must have absorbed enough boxes and be nearly as current as the
    // bottom-centre one; otherwise try again a little later (boxes hidden in dense traffic).
    match filter.filter(|f| {
        f.updates() >= HEADING_UPDATES && f.missed() <= t.filter.missed().saturating_add(2)
    }) {
        Some(f) => {
            t.filter = f;
            t.centre_mode = true;
            // The reference point is now the footprint centre: measure motion from here on.
            t.first_position_m = None;
            t.rest_position_m = None;
            t.history.clear();
            t.centre_offset_m = None;
            t.abf = AngleBounceFilter::with_heading(heading);
        }
        None => {
            t.switch_cooldown = SWITCH_RETRY_FRAMES;
            t.history.drain(..unusable);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use traffic_calib::{Homography, RadialDistortion};

    const IOTA: f64 = 0.05; // metres per pixel of the top view

    /// A top-view camera: camera pixels = satellite pixels.
    fn analyser(states: StateConfig) -> BevAnalyserBuilder {
        let mapper = BevMapper::new(
            Homography::identity(),
            RadialDistortion::none(2000, 2000),
            IOTA,
        )
        .unwrap();
        BevAnalyser::builder(mapper).fps(10.0).states(states)
    }

    /// A box whose bottom centre is at BEV metres (x, y).
    fn car(id: u64, x_m: f64, y_m: f64) -> TrackObservation {
        let (x, y) = (x_m / IOTA, y_m / IOTA);
        TrackObservation::new(
            id,
            RoadUserClass::Car,
            BBox::new(x - 40.0, y - 20.0, x + 40.0, y),
        )
    }

    fn pedestrian(id: u64, x_m: f64, y_m: f64) -> TrackObservation {
        let (x, y) = (x_m / IOTA, y_m / IOTA);
        TrackObservation::new(
            id,
            RoadUserClass::Pedestrian,
            BBox::new(x - 5.0, y - 30.0, x + 5.0, y),
        )
    }

    /// Road on rows 0..=1000 px (y ≤ 50 m) of a 2000×2000 satellite image.
    fn road_up_to_y_50m() -> RoadMask {
        RoadMask::from_vec(
            2000,
            2000,
            (0..2000 * 2000).map(|i| i / 2000 <= 1000).collect(),
        )
        .unwrap()
    }

    /// An analyser over [`road_up_to_y_50m`] where 3 s at rest make a vehicle parked.
    fn parked_after_3s() -> BevAnalyser {
        let cfg = StateConfig {
            parked_after_s: 3.0,
            ..StateConfig::default()
        };
        analyser(cfg).road(road_up_to_y_50m()).build().unwrap()
    }

    #[test]
    fn parked_after_the_configured_time_next_to_the_border_then_leaves() {
        // Road: rows 0..=1000 px (y ≤ 50 m); the car waits at y = 49.5 m, 0.5 m inside the border.
        let mut bev = parked_after_3s();
        let mut entered_at = None;
        for k in 0..80u64 {
            let out = bev.update(&[car(1, 20.0, 49.5)]);
            if out[0].states.parked && entered_at.is_none() {
                entered_at = Some(k);
            }
        }
        // Speed is reported from the 10th update (frame 9) and is ≈ 0 at once; 3 s later (30
        // frames) plus 3 confirming frames.
        let entered = entered_at.expect("parked");
        assert!((41..=43).contains(&entered), "entered at frame {entered}");
        let events = bev.drain_events();
        assert_eq!(events.len(), 1);
        assert_eq!(
            (events[0].state, events[0].transition),
            (TrafficState::Parked, Transition::Entered)
        );
        // Drive off at 5 m/s: parked ends once the car has been moving for `moving_after_s`
        // (0.5 s) and the exit has held for `exit_frames` (5), i.e. within 1.5 s.
        let mut left = None;
        for k in 0..20u64 {
            let out = bev.update(&[car(1, 20.0 + 0.5 * (k + 1) as f64, 49.5)]);
            if !out[0].states.parked && left.is_none() {
                left = Some(k);
            }
        }
        assert!(left.is_some_and(|k| k < 15), "{left:?}");
        let events = bev.drain_events();
        assert!(
            events
                .iter()
                .any(|e| e.state == TrafficState::Parked && e.transition == Transition::Left)
        );
    }

    #[test]
    fn a_parked_car_seen_again_under_a_new_track_stays_parked() {
        // Parked, then hidden for 2 s (its track held on its spot) or 8 s (dropped after 7.5 s
        // held), then detected again under a new id on the same spot, or a car on another spot.
        let road = road_up_to_y_50m();
        let run = |memory_s: f64, hidden_frames: usize, x_again_m: f64| {
            let cfg = StateConfig {
                parked_after_s: 3.0,
                parked_memory_s: memory_s,
                ..StateConfig::default()
            };
            let mut bev = analyser(cfg).road(road.clone()).build().unwrap();
            let parked = (0..50).map(|_| bev.update(&[car(1, 20.0, 49.5)])[0].states.parked);
            assert!(parked.last() == Some(true));
            for _ in 0..hidden_frames {
                bev.update(&[]);
            }
            let parked_at = (0..20u64).find(|_| {
                let out = bev.update(&[car(2, x_again_m, 49.5)]);
                out.iter().any(|s| s.id == 2 && s.states.parked)
            });
            // Taken up or not, the hidden car's own track is over by now.
            let ids: Vec<u64> = bev
                .update(&[car(2, x_again_m, 49.5)])
                .iter()
                .map(|s| s.id)
                .collect();
            // The new track's parked episode says whose it continues.
            let continues = bev
                .drain_events()
                .iter()
                .find(|e| e.id == 2 && e.transition == Transition::Entered)
                .map(|e| e.continues_id);
            (parked_at, ids, continues)
        };
        // The new track's speed is known from its 10th update (index 9) and the state holds
        // over 3 frames (index 11): the time it has stood there is kept, not waited for again.
        assert_eq!(run(60.0, 80, 20.0), (Some(11), vec![2], Some(Some(1))));
        assert_eq!(run(60.0, 20, 20.0), (Some(11), vec![2], Some(Some(1))));
        assert_eq!(run(0.0, 80, 20.0).0, None);
        // On another spot: not the hidden car, which is still held after 2 s.
        assert_eq!(run(60.0, 20, 26.0), (None, vec![1, 2], None));
    }

    #[test]
    fn a_parked_car_hidden_for_seconds_is_held_on_its_spot_then_lost() {
        // Hidden for 4 s (over the 2.5 s a moving track is predicted at 10 fps), then seen again
        // under the same id: one parked episode, and it did not drift while hidden.
        let mut bev = parked_after_3s();
        for _ in 0..50 {
            bev.update(&[car(1, 20.0, 49.5)]);
        }
        let before = bev.update(&[car(1, 20.0, 49.5)])[0].position_m;
        for _ in 0..40 {
            let out = bev.update(&[]);
            assert!(out[0].predicted && out[0].states.parked);
            let p = out[0].position_m;
            assert!(
                (p[0] - before[0]).hypot(p[1] - before[1]) < 1e-9,
                "{p:?} vs {before:?}"
            );
        }
        for _ in 0..10 {
            assert!(bev.update(&[car(1, 20.0, 49.5)])[0].states.parked);
        }
        assert_eq!(bev.drain_events().len(), 1, "one episode");
        // Gone for longer than the hold (75 frames): lost, its episode closed.
        for _ in 0..76 {
            bev.update(&[]);
        }
        assert!(bev.update(&[]).is_empty());
        let events = bev.drain_events();
        assert_eq!(
            events
                .iter()
                .map(|e| (e.state, e.transition))
                .collect::<Vec<_>>(),
            [(TrafficState::Parked, Transition::Left)]
        );
    }

    #[test]
    fn a_parked_car_whose_box_is_disturbed_for_a_second_stays_parked() {
        // A truck passing in front: for 1 s the parked car's box is merged with it, its observed
        // position swings 1.5 m out and back. The speed stays over the moving speed for more than
        // `moving_after_s`, but the car never gets 2 m from where it stood.
        let mut bev = parked_after_3s();
        let (mut fast_run, mut longest_fast_run) = (0, 0);
        for k in 0..90u64 {
            let swing = if (60..70).contains(&k) {
                1.5 * (std::f64::consts::PI * (k - 60) as f64 / 10.0).sin()
            } else {
                0.0
            };
            let out = bev.update(&[car(1, 20.0 - swing, 49.5)]);
            if out[0]
                .speed
                .is_some_and(|s| s.mps > StateConfig::default().moving_speed_mps)
            {
                fast_run += 1;
                longest_fast_run = longest_fast_run.max(fast_run);
            } else {
                fast_run = 0;
            }
            if k >= 45 {
                assert!(out[0].states.parked, "left parked at frame {k}");
            }
        }
        // Over 0.5 s at 10 fps: long enough to restart the timer on speed alone.
        assert!(longest_fast_run > 5, "{longest_fast_run} fast frames");
        assert!(bev.drain_events().len() == 1, "one episode");
    }

    #[test]
    fn a_brief_speed_spike_does_not_restart_the_parked_timer() {
        // As a parked car hidden for a moment by passing traffic: its observed position jumps
        // 1 m for 2 frames (0.2 s), so the filtered speed spikes above the moving speed.
        let mut bev = parked_after_3s();
        let (mut entered_at, mut peak_mps) = (None, 0.0f64);
        for k in 0..80u64 {
            let y = if (20..22).contains(&k) { 48.5 } else { 49.5 };
            let out = bev.update(&[car(1, 20.0, y)]);
            if (20..30).contains(&k) {
                peak_mps = peak_mps.max(out[0].speed.map_or(0.0, |s| s.mps));
            }
            if out[0].states.parked && entered_at.is_none() {
                entered_at = Some(k);
            }
        }
        assert!(
            peak_mps > StateConfig::default().moving_speed_mps,
            "no spike: {peak_mps} m/s"
        );
        // The same frame as without the spike (see the test above).
        let entered = entered_at.expect("parked");
        assert!((41..=43).contains(&entered), "entered at frame {entered}");
    }

    #[test]
    fn collision_risk_when_a_pedestrian_comes_close_to_a_moving_car() {
        let mut bev = analyser(StateConfig::default()).build().unwrap();
        let mut first = None;
        for k in 0..100u64 {
            let t = k as f64 / 10.0;
            // Top view: a box's bottom centre is the footprint's south edge. The car (4.5 × 1.8 m)
            // drives east at 3 m/s with its south side on y = 20 m; the pedestrian (0.5 m square)
            // stands with its north side on y = 20.9 m: a 0.9 m gap once the car is alongside.
            let out = bev.update(&[car(1, 10.0 + 3.0 * t, 20.0), pedestrian(2, 30.0, 21.4)]);
            let ped = out.iter().find(|s| s.id == 2).unwrap();
            if ped.states.collision_risk && first.is_none() {
                first = Some(k);
            }
        }
        // The gap drops under 1 m as the car's front (x + 2.25 m) nears the pedestrian's west
        // side (29.75 m), t ≈ 5.2–5.5 s; plus 3 confirming frames. Not while the car is far.
        let k = first.expect("no collision risk");
        assert!((50..=60).contains(&k), "risk from frame {k}");
        let events = bev.drain_events();
        assert!(
            events
                .iter()
                .all(|e| e.id == 2 && e.state == TrafficState::CollisionRisk)
        );
    }

    #[test]
    fn slow_close_vehicles_are_congested_fast_or_spread_ones_are_not() {
        let mut bev = analyser(StateConfig::default()).build().unwrap();
        // Three cars 6 m apart (1.5 m gaps) creeping at 1 m/s.
        let mut out = Vec::new();
        for k in 0..40u64 {
            let x = 10.0 + 0.1 * k as f64;
            out = bev.update(&[
                car(1, x, 20.0),
                car(2, x + 6.0, 20.0),
                car(3, x + 12.0, 20.0),
            ]);
        }
        assert!(
            out.iter().all(|s| s.states.congested),
            "{:?}",
            out.iter().map(|s| s.states).collect::<Vec<_>>()
        );
        // The same spacing at 10 m/s is traffic, not congestion.
        let mut fast = analyser(StateConfig::default()).build().unwrap();
        for k in 0..40u64 {
            let x = 10.0 + 1.0 * k as f64;
            out = fast.update(&[
                car(1, x, 20.0),
                car(2, x + 6.0, 20.0),
                car(3, x + 12.0, 20.0),
            ]);
        }
        assert!(out.iter().all(|s| !s.states.congested));
        assert!(
            fast.drain_events()
                .iter()
                .all(|e| e.state != TrafficState::Congested)
        );
    }

    #[test]
    fn vehicles_whose_speed_has_not_settled_form_no_queue() {
        // Two cars close behind each other at 10 m/s: during the speed warm-up their speed is
        // unknown, which must not count as standing still.
        let mut bev = analyser(StateConfig::default()).build().unwrap();
        for k in 0..40u64 {
            let x = 10.0 + 1.0 * k as f64;
            let out = bev.update(&[car(1, x, 20.0), car(2, x + 3.5, 20.0)]);
            assert!(
                out.iter().all(|s| !s.states.congested),
                "congested at frame {k}"
            );
        }
    }

    #[test]
    fn boxes_cut_by_the_image_edge_do_not_start_or_move_tracks() {
        let mut bev = analyser(StateConfig::default())
            .image_size(2000, 2000)
            .build()
            .unwrap();
        // Touching the left edge: no track yet.
        let cut = TrackObservation::new(1, RoadUserClass::Car, BBox::new(0.0, 380.0, 60.0, 400.0));
        assert!(bev.update(&[cut]).is_empty());
        assert_eq!(bev.rejected_observations(), 0);
        let out = bev.update(&[car(1, 10.0, 20.0)]);
        assert_eq!(out.len(), 1);
        assert!(!out[0].predicted);
    }

    #[test]
    fn lost_tracks_are_predicted_then_dropped_with_their_states_closed() {
        let motion = MotionConfig {
            max_predicted_frames: 5,
            ..MotionConfig::default()
        };
        let cfg = StateConfig::default().with_speed_limit_kmh(30.0).unwrap();
        let mut bev = analyser(cfg).motion(motion).build().unwrap();
        for k in 0..30u64 {
            bev.update(&[car(1, 10.0 + 1.5 * k as f64, 20.0)]); // 15 m/s = 54 km/h
        }
        assert!(
            bev.drain_events()
                .iter()
                .any(|e| e.transition == Transition::Entered)
        );
        for n in 1..=5 {
            let out = bev.update(&[]);
            assert_eq!(out.len(), 1, "predicted through miss {n}");
            assert!(out[0].predicted);
            // Extrapolated along the road at ≈ 15 m/s.
            assert!((out[0].ground_point_m[0] - (10.0 + 1.5 * (29 + n) as f64)).abs() < 0.3);
        }
        assert!(bev.update(&[]).is_empty());
        let events = bev.drain_events();
        assert_eq!(events.len(), 1);
        assert_eq!(
            (events[0].state, events[0].transition),
            (TrafficState::Speeding, Transition::Left)
        );
    }

    #[test]
    fn tracks_take_the_boxes_of_their_detections() {
        let det = |b: BBox| traffic_detect::Detection::new(b, 0.9, RoadUserClass::Car);
        let detection = det(BBox::new(103.0, 101.0, 198.0, 185.0));
        let mut track = traffic_track::Track {
            id: 1,
            bbox: BBox::new(100.0, 100.0, 200.0, 180.0),
            class: RoadUserClass::Car,
            class_probabilities: [0.0; RoadUserClass::COUNT],
            hits: 5,
            age: 5,
            time_since_update: 0,
            detection: Some(detection),
            detection_index: Some(0),
        };
        let obs = TrackObservation::from(&track);
        assert_eq!(obs.bbox, detection.bbox);
        assert_eq!(obs.ground_point_px, detection.bbox.ground_point());
        assert!(obs.observed);
        // A coasting track keeps its predicted box and counts as not observed.
        (
            track.detection,
            track.detection_index,
            track.time_since_update,
        ) = (None, None, 2);
        let coasting = TrackObservation::from(&track);
        assert_eq!(coasting.bbox, track.bbox);
        assert!(!coasting.observed);
    }

    /// The observed box of a road user's cuboid (class size prior) seen by the pinhole camera.
    fn cuboid_bbox(
        cam: &CameraModel,
        class: RoadUserClass,
        centre: [f64; 2],
        heading: f64,
    ) -> BBox {
        let size = crate::SizePriors::default().get(class);
        let size = [size.length_m, size.width_m, size.height_m];
        let b = crate::box_fit::tests::cuboid_box(cam, centre, heading, size);
        BBox::new(b[0], b[1], b[2], b[3])
    }

    #[test]
    fn with_a_camera_the_footprint_centre_is_tracked_not_the_bottom_centre() {
        let mapper = crate::box_fit::tests::camera_mapper();
        let cam = CameraModel::from_mapper(&mapper).unwrap();
        let build = |camera: bool| {
            let b = BevAnalyser::builder(mapper.clone())
                .fps(25.0)
                .image_size(1280, 720);
            let b = if camera { b } else { b.camera_model(None) };
            b.build().unwrap()
        };
        let (mut with, mut without) = (build(true), build(false));
        assert!(with.camera().is_some() && without.camera().is_none());
        // A bus driving north-east (heading 30°) at 12 m/s, 20 m to 40 m in front of the camera.
        let heading = 30f64;
        let dir = crate::heading_direction(heading);
        let centre = |k: u64| {
            let d = 12.0 * k as f64 / 25.0;
            [40.0 + d * dir[0], 66.0 + d * dir[1]]
        };
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for k in 0..50u64 {
            let bbox = cuboid_bbox(&cam, RoadUserClass::Bus, centre(k), heading);
            let obs = [TrackObservation::new(7, RoadUserClass::Bus, bbox)];
            a = with.update(&obs);
            b = without.update(&obs);
        }
        let truth = centre(49);
        let err =
            |s: &RoadUserState| (s.position_m[0] - truth[0]).hypot(s.position_m[1] - truth[1]);
        assert!(
            err(&a[0]) < 0.05,
            "with camera: {:?} vs {truth:?}",
            a[0].position_m
        );
        let speed = a[0].speed.unwrap();
        assert!((speed.mps - 12.0).abs() < 0.1, "{speed:?}");
        assert!((a[0].heading_deg.unwrap() - heading).abs() < 0.5);
        // The cuboid's roof is the projection of the top face, above the floor.
        let c = a[0].cuboid.unwrap();
        assert!(
            c.roof_image
                .iter()
                .zip(&c.floor_image)
                .all(|(r, f)| r[1] < f[1])
        );
        // The bottom-centre reading, even with its own footprint fit, lands further off (the
        // box's horizontal middle includes the roof and the sides).
        assert!(
            err(&b[0]) > 0.1 && err(&b[0]) > 3.0 * err(&a[0]),
            "{:?} vs {truth:?} (with the camera {:?})",
            b[0].position_m,
            a[0].position_m
        );
    }

    #[test]
    fn speeding_starts_only_on_a_whole_view() {
        // 54 km/h against a 35 km/h limit, alone or with a nearer car's box overlapping its own
        // (lower in the image, so it hides part of the first) on every frame.
        let run = |hidden: bool| {
            let cfg = StateConfig::default().with_speed_limit_kmh(35.0).unwrap();
            let mut bev = analyser(cfg).image_size(2000, 2000).build().unwrap();
            let mut speeding = false;
            for k in 0..60u64 {
                let x = 10.0 + 1.5 * k as f64;
                let mut frame = vec![car(1, x, 20.0)];
                if hidden {
                    frame.push(car(2, x + 1.0, 20.5));
                }
                speeding |= bev
                    .update(&frame)
                    .iter()
                    .any(|s| s.id == 1 && s.states.speeding);
            }
            speeding
        };
        assert!(run(false));
        assert!(!run(true));
    }

    #[test]
    fn vehicles_standing_since_first_seen_form_no_queue() {
        // Three cars 6 m apart at rest from the first frame (parked at the kerb before the video
        // began, the parked timer still running): no congestion. Creeping ones are (above).
        let mut bev = analyser(StateConfig::default()).build().unwrap();
        for k in 0..100u64 {
            let out = bev.update(&[car(1, 10.0, 20.0), car(2, 16.0, 20.0), car(3, 22.0, 20.0)]);
            assert!(
                out.iter().all(|s| !s.states.congested),
                "congested at frame {k}"
            );
        }
    }

    #[test]
    fn speeding_needs_the_speed_clear_of_the_limit_and_an_observation() {
        // 36 km/h against a 35 km/h limit: speeding when the bare speed counts.
        let run = |sigmas: f64, observed_frames: u64| {
            let cfg = StateConfig {
                speeding_confidence_sigmas: sigmas,
                ..StateConfig::default().with_speed_limit_kmh(35.0).unwrap()
            };
            let mut bev = analyser(cfg).build().unwrap();
            let mut speeding = false;
            for k in 0..60u64 {
                let mut o = car(1, 10.0 + 1.0 * k as f64, 20.0); // 10 m/s at 10 fps
                o.observed = k < observed_frames;
                speeding |= bev.update(&[o]).iter().any(|s| s.states.speeding);
            }
            speeding
        };
        assert!(run(0.0, 60));
        // The early, uncertain speeds would have to be 30σ clear of the limit: never.
        assert!(!run(30.0, 60));
        // Observed only until the speed is first reported (frame 9): a prediction never
        // starts the state.
        assert!(!run(0.0, 10));
    }
}
