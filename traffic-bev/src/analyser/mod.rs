//! The per-frame stage: tracks in, metric road-user states and events out. This module wires
//! the parts together; each part owns its piece of a track's memory and its buffers:
//! the box context ([`occlusion`]), the motion ([`kinematics`]), the cuboid-fit reading of
//! boxes ([`footprint`]), where vehicles stand ([`rest`]) and the traffic states ([`rules`]:
//! [`parked`], [`speeding`], [`collision`], [`congestion`]).

mod builder;
mod collision;
mod congestion;
mod footprint;
mod kinematics;
mod occlusion;
mod parked;
mod rest;
mod rules;
mod speeding;
#[cfg(test)]
mod test_support;

use serde::{Deserialize, Serialize};
use traffic_calib::{CameraModel, Point2};
use traffic_detect::{BBox, RoadUserClass};

pub use builder::BevAnalyserBuilder;
use builder::Settings;
use footprint::{BoxView, Footprint};
use kinematics::{GroundReading, Kinematics};
use occlusion::BoxContext;
use rest::{LostSpots, RestMemory};
use rules::{StateMemory, TrafficStates};

use crate::BevMapper;
use crate::cuboid::Cuboid;
use crate::motion::{MotionFilter, Speed};
use crate::road::RoadMask;
use crate::states::{StateFlags, TrafficEvent};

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
    /// Speed with its uncertainty; `None` until the filter has had `speed_warmup_frames` updates
    /// and measured the speed within `max_speed_sigma_kmh` (see the builder).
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

/// A track's memory, one part per concern.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct TrackMemory {
    kinematics: Kinematics,
    footprint: Footprint,
    rest: RestMemory,
    states: StateMemory,
}

impl TrackMemory {
    /// A frame without a usable observation (see [`Kinematics::miss`]).
    fn miss(&mut self) {
        self.kinematics.miss(self.rest.is_at_rest());
    }
}

/// Track ids are the tracker's small integers, not an adversary's keys: Fx hashing costs a
/// multiply where SipHash costs tens of nanoseconds.
type IdMap<V> = rustc_hash::FxHashMap<u64, V>;

/// The BEV stage of the pipeline: feed it each frame's tracks, get each road user's metric
/// position, speed, heading, cuboid and states; state changes collect in an event stream.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct BevAnalyser {
    settings: Settings,
    road: Option<RoadMask>,
    tracks: IdMap<TrackMemory>,
    /// Per-frame buffers (each part's own), kept so a frame allocates nothing but its output.
    #[serde(skip)]
    boxes: BoxContext,
    #[serde(skip)]
    ids: Vec<u64>,
    traffic: TrafficStates,
    /// Spots of stationary vehicles whose tracks were lost.
    lost_spots: LostSpots,
    frame: u64,
    events: Vec<TrafficEvent>,
    road_seeds: Vec<Point2<f64>>,
    rejected: u64,
}

/// Misses after which a track whose filter has absorbed only its first box starts the filter
/// again at its next box (an articulated truck entering the motorway view was born from a box
/// the bottom edge cut, went unseen for 12 frames, and its filter then explained the jump with
/// 57 m/s² and reported 150 km/h, true 100, for two seconds, at a sigma of 1 km/h).
const STALE_BIRTH_MISSES: u32 = 3;

impl BevAnalyser {
    /// Starts a builder around a camera→BEV mapper.
    pub fn builder(mapper: BevMapper) -> BevAnalyserBuilder {
        BevAnalyserBuilder::new(mapper)
    }

    /// The analyser of checked settings, before its first frame.
    fn new(settings: Settings, road: Option<RoadMask>) -> Self {
        Self {
            settings,
            road,
            tracks: IdMap::default(),
            boxes: BoxContext::default(),
            ids: Vec::new(),
            traffic: TrafficStates::default(),
            lost_spots: LostSpots::default(),
            frame: 0,
            events: Vec::new(),
            road_seeds: Vec::new(),
            rejected: 0,
        }
    }

    /// Takes up the memory of `saved` (this run's analyser at a checkpoint, read back with
    /// serde) and keeps this analyser's settings: a homography read back is normalised again,
    /// which moves its last bits, so the configuration comes from the resumed run as it did
    /// from the interrupted one.
    pub fn resume_from(&mut self, saved: BevAnalyser) {
        let settings = std::mem::replace(&mut self.settings, saved.settings);
        *self = Self { settings, ..saved };
    }

    /// The camera model the analyser reads boxes with, if any.
    pub fn camera(&self) -> Option<&CameraModel> {
        self.settings.camera.as_ref()
    }

    /// The mapper in use.
    pub fn mapper(&self) -> &BevMapper {
        &self.settings.mapper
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
        self.step(observations, true)
    }

    /// Processes one frame on which no detector ran (between the detections of a detection
    /// stride): `observations` are the tracker's predictions (`observed: false`). Motion is
    /// predicted with the frame's time step as in [`BevAnalyser::update`], but the traffic
    /// states hold: a frame nobody looked at neither advances nor resets the frames an entry
    /// or exit condition has held, so a stride delays a state by at most one stride instead of
    /// never letting `enter_frames` consecutive frames come together.
    pub fn predict_only(&mut self, observations: &[TrackObservation]) -> Vec<RoadUserState> {
        self.step(observations, false)
    }

    fn step(
        &mut self,
        observations: &[TrackObservation],
        detector_ran: bool,
    ) -> Vec<RoadUserState> {
        let frame = self.frame;
        self.frame += 1;
        let time_s = frame as f64 / self.settings.fps;
        for t in self.tracks.values_mut() {
            t.kinematics.begin_frame();
            t.footprint.checked = false;
        }
        let mut boxes = std::mem::take(&mut self.boxes);
        let (image_size, margin) = (self.settings.image_size, self.settings.border_margin_px);
        boxes.build(observations, image_size, margin);
        for (obs, (weights, range)) in observations.iter().zip(&boxes.context) {
            self.absorb(obs, *weights, &boxes.occluders[range.clone()]);
            if let Some(t) = self.tracks.get_mut(&obs.id)
                && t.kinematics.observed
            {
                t.kinematics.whole_view = range.is_empty() && weights.iter().all(|&w| w > 0.0);
            }
        }
        self.boxes = boxes;
        // Unseen tracks: predict or drop.
        let motion = &self.settings.motion;
        let (max_missed, max_held) = (motion.max_predicted_frames, motion.max_held_frames);
        let dropped = &mut self.ids;
        dropped.clear();
        for (&id, t) in self.tracks.iter_mut() {
            // Tracks seen without a usable observation were already predicted in `absorb`.
            if !t.kinematics.seen {
                t.miss();
                if !t.footprint.centre_mode {
                    footprint::push_history(&mut t.footprint.history, None);
                }
            }
            let limit = if t.rest.is_at_rest() {
                max_missed.max(max_held)
            } else {
                max_missed
            };
            if t.kinematics.filter.missed() > limit {
                dropped.push(id);
            }
        }
        dropped.sort_unstable();
        for &id in dropped.iter() {
            if let Some(t) = self.tracks.remove(&id) {
                rules::close_states(id, &t, frame, time_s, &mut self.events);
                self.lost_spots.track_lost(id, &t, time_s);
            }
        }
        let states = &self.settings.states;
        self.lost_spots.expire(time_s, states.parked_memory_s);
        let ids = &mut self.ids;
        ids.clear();
        ids.extend(self.tracks.keys().copied());
        ids.sort_unstable();
        let mut out: Vec<RoadUserState> = Vec::with_capacity(ids.len());
        for &id in ids.iter() {
            if let Some(t) = self.tracks.get_mut(&id) {
                let road = self.road.as_ref();
                let seeds = &mut self.road_seeds;
                kinematics::report(t, id, frame, time_s, &self.settings, road, seeds, &mut out);
            }
        }
        let (clock, events) = ((frame, time_s), &mut self.events);
        self.lost_spots
            .take_up(&out, &mut self.tracks, states, clock, events);
        let (priors, road_known) = (self.settings.cuboids.size_priors(), self.road.is_some());
        self.traffic.classify(
            &mut out,
            &mut self.tracks,
            states,
            (priors, road_known, detector_ran),
            clock,
            events,
        );
        for s in &out {
            if let Some(t) = self.tracks.get_mut(&s.id) {
                t.kinematics.last = Some((s.position_m, s.speed.map_or(0.0, |v| v.mps)));
            }
        }
        out
    }

    /// One observation into its track's motion filter (starting a track on a real
    /// observation), on footprint centres once the track has switched to them.
    fn absorb(&mut self, obs: &TrackObservation, edge_weights: [f64; 4], occluders: &[[f64; 4]]) {
        let settings = &self.settings;
        let box_obs = BoxView {
            bbox: obs.bbox,
            class: obs.class,
            edge_weights,
            occluders,
            image_region: settings.image_region(),
        };
        if let (Some(camera), Some(t)) = (&settings.camera, self.tracks.get_mut(&obs.id)) {
            if t.kinematics.seen {
                return; // a duplicate id in one frame: keep the first
            }
            if t.footprint.centre_mode {
                footprint::absorb_centre(t, camera, settings, &box_obs, obs.observed);
                return;
            }
        }
        let reading = GroundReading::of(obs, settings);
        if matches!(reading, GroundReading::Unmappable) {
            self.rejected += 1;
        }
        match self.tracks.get_mut(&obs.id) {
            Some(t) => {
                if t.kinematics.seen {
                    return; // a duplicate id in one frame: keep the first
                }
                let at_rest = t.rest.is_at_rest();
                let k = &mut t.kinematics;
                k.seen = true;
                k.class = obs.class;
                k.bbox = obs.bbox;
                match reading.fix() {
                    Some(fix)
                        if k.filter.updates() <= 1 && k.filter.missed() >= STALE_BIRTH_MISSES =>
                    {
                        // Born from one box and unseen since: that box (e.g. one the image
                        // border cut by a hair more than the margin) may not be where the road
                        // user stood, and one point half a second old says little about its
                        // velocity. Start again here.
                        if let Ok(fresh) = MotionFilter::with_covariance(
                            &settings.motion,
                            fix.position_m,
                            fix.covariance_m2,
                        ) {
                            k.filter = fresh;
                            k.observed = true;
                        }
                    }
                    Some(fix) => {
                        k.filter.predict();
                        let update = k
                            .filter
                            .update_with_covariance(fix.position_m, fix.covariance_m2);
                        if update.is_ok() {
                            k.observed = true;
                        }
                    }
                    None => k.miss(at_rest),
                }
                // The history is only ever replayed through a camera.
                if let Some(camera) = &settings.camera {
                    footprint::push_history(
                        &mut t.footprint.history,
                        obs.observed.then_some(&box_obs),
                    );
                    footprint::switch_to_centres(t, camera, settings);
                }
            }
            None => {
                let Some(fix) = reading.fix() else {
                    return; // a track must start from a real observation
                };
                let Ok(filter) = MotionFilter::with_covariance(
                    &settings.motion,
                    fix.position_m,
                    fix.covariance_m2,
                ) else {
                    self.rejected += 1;
                    return;
                };
                let track = TrackMemory {
                    kinematics: Kinematics::new(obs.class, obs.bbox, filter),
                    footprint: Footprint::new(&box_obs),
                    rest: RestMemory::default(),
                    states: StateMemory::default(),
                };
                self.tracks.insert(obs.id, track);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::analyser::TrackObservation;
    use crate::analyser::test_support::{analyser, car, road_up_to_y_50m};
    use crate::heading::wrap_deg;
    use crate::motion::MotionConfig;
    use crate::states::{StateConfig, TrafficState, Transition};
    use traffic_detect::{BBox, RoadUserClass};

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
    fn a_speed_is_reported_once_measured_within_the_bar() {
        // Noisy ground points (20 px ≈ 1 m): just after the warm-up the filter knows the speed
        // only to several km/h, which it must not report as a measurement.
        let first_speed = |bar: f64| {
            let mut bev = analyser(StateConfig::default())
                .pixel_sigma(20.0)
                .max_speed_sigma_kmh(bar)
                .build()
                .unwrap();
            (0..200u64)
                .find_map(|k| {
                    let out = bev.update(&[car(1, 10.0 + 1.5 * k as f64, 20.0)]);
                    out[0].speed.map(|v| (k, v.sigma_kmh(), v.kmh()))
                })
                .unwrap()
        };
        let (k_any, sigma_any, _) = first_speed(f64::INFINITY);
        let (k, sigma, kmh) = first_speed(3.0);
        assert_eq!(k_any, 9, "the warm-up is 10 updates");
        assert!(sigma_any > 3.0, "σ {sigma_any} km/h after the warm-up");
        assert!(k > k_any && sigma <= 3.0, "frame {k}, σ {sigma} km/h");
        assert!((kmh - 54.0).abs() < 3.0, "{kmh} km/h");
        // Predicted through missed detections the speed grows uncertain: it goes once it is
        // beyond the bar, before the track itself is given up.
        let mut bev = analyser(StateConfig::default())
            .pixel_sigma(12.0)
            .max_speed_sigma_kmh(3.0)
            .build()
            .unwrap();
        for k in 0..120u64 {
            bev.update(&[car(1, 10.0 + 1.5 * k as f64, 20.0)]);
        }
        let mut predicted = Vec::new();
        for _ in 0..25 {
            let out = bev.update(&[]);
            predicted.extend(out.iter().map(|s| s.speed.map(|v| v.sigma_kmh())));
        }
        assert!(
            predicted.iter().flatten().all(|&sigma| sigma <= 3.0),
            "{predicted:?}"
        );
        let first_gone = predicted.iter().position(Option::is_none);
        assert!(
            predicted.first().is_some_and(Option::is_some) && first_gone.is_some(),
            "{predicted:?}"
        );
        assert!(
            analyser(StateConfig::default())
                .max_speed_sigma_kmh(0.0)
                .build()
                .is_err()
        );
    }

    #[test]
    fn a_heading_held_from_the_road_border_gives_way_to_the_motion() {
        // At rest beside the border of the road (y = 50 m) the heading is the border's tangent
        // (0° or 180°); then the car drives off at 5 m/s towards −y (90°). The angle filter
        // passes no step near 90°: the first sure heading from the motion must replace it.
        let mut bev = analyser(StateConfig::default())
            .road(road_up_to_y_50m())
            .build()
            .unwrap();
        let mut at_rest = None;
        for _ in 0..30 {
            at_rest = bev.update(&[car(1, 20.0, 49.0)])[0].heading_deg;
        }
        let tangent = at_rest.expect("a heading from the road border");
        assert!(wrap_deg(tangent).abs() < 5.0 || wrap_deg(tangent - 180.0).abs() < 5.0);
        let mut heading = None;
        for k in 1..=40u64 {
            let out = bev.update(&[car(1, 20.0, 49.0 - 0.5 * k as f64)]);
            heading = out[0].heading_deg;
        }
        let heading = heading.expect("a heading");
        assert!(
            wrap_deg(heading - 90.0).abs() < 5.0,
            "heading {heading}° after driving off"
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
}
