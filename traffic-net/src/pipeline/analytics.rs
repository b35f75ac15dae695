//! The per-frame analytics: track → BEV (metres, speed, heading, cuboid, states) → heat maps and
//! time series. One value per frame flows out, [`FrameAnalysis`], and one at the end of the run,
//! [`RunArtifacts`]; the sinks consume those and nothing else.

use super::road::{MIN_ROAD_SEEDS, RoadGrowing, RoadSource, road_segmenter};
use super::{PipelineError, RunArtifacts, RunSummary, SinkOutput, transition_name};
use crate::video::Frame;
use std::collections::{BTreeMap, HashMap};
use std::time::Duration;
use traffic_bev::{
    BevAnalyser, BevMapper, CuboidBuilder, RoadUserState, SizePriors, StateConfig,
    TrackObservation, TrafficEvent,
};
use traffic_calib::Calibration;
use traffic_detect::{Detection, RoadUserClass};
use traffic_heatmap::{FrameSummary, HeatMap, HeatSample, Layer, TimeSeries};
use traffic_track::{Track, Tracker};

/// Everything the pipeline knows about one frame.
#[derive(Debug, Clone)]
pub struct FrameAnalysis {
    /// The frame (with the source's ground truth, if it has any).
    pub frame: Frame,
    /// The detector's output (empty on a frame the detector skipped, see
    /// [`FrameAnalysis::detector_ran`]).
    pub detections: Vec<Detection>,
    /// Whether the detector looked at this frame (false between the frames of a detection
    /// stride, [`super::PipelineBuilder::detect_every`]: the tracks are then predictions).
    pub detector_ran: bool,
    /// The tracker's confirmed tracks, each with the detection that updated it.
    pub tracks: Vec<Track>,
    /// Metric state of each tracked road user (empty without a calibration).
    pub states: Vec<RoadUserState>,
    /// Traffic events raised in this frame.
    pub events: Vec<TrafficEvent>,
}

impl FrameAnalysis {
    /// The metric state of track `id` in this frame, if it has one.
    pub fn state_of(&self, id: u64) -> Option<&RoadUserState> {
        self.states.iter().find(|s| s.id == id)
    }
}

/// Speed above which a non-parked vehicle counts as moving for heat maps and mean speed, m/s.
pub(crate) const MOVING_SPEED_MPS: f64 = 1.0;

/// How often the tracker's recorded trajectories are dropped, frames.
const TRAJECTORY_DRAIN_FRAMES: u64 = 256;

pub(crate) struct Analytics {
    tracker: Tracker,
    bev: Option<BevAnalyser>,
    heat: Option<HeatMap>,
    timeseries: TimeSeries,
    detections: u64,
    events: u64,
    calibration: Option<Calibration>,
    timeseries_error: Option<String>,
    road: Option<RoadGrowing>,
    road_given: bool,
    last_time_s: f64,
    /// Every confirmed track's class and speed, for the report.
    tally: Tally,
    /// Entered events per state name.
    entered: BTreeMap<String, u64>,
}

/// The analytics stage's state at a checkpoint: everything that changes frame by frame (the
/// calibration and thresholds are the run's configuration, given again on resume).
#[derive(serde::Serialize, serde::Deserialize)]
pub(crate) struct AnalyticsState {
    tracker: Tracker,
    bev: Option<BevAnalyser>,
    /// The heat map in traffic-heatmap's own file format (4 bytes a cell).
    heat: Option<serde_bytes::ByteBuf>,
    timeseries: TimeSeries,
    detections: u64,
    events: u64,
    timeseries_error: Option<String>,
    road: Option<super::road::RoadState>,
    last_time_s: f64,
    tally: Tally,
    entered: BTreeMap<String, u64>,
}

/// Settings of the analytics stage.
pub(crate) struct AnalyticsConfig {
    pub(crate) fps: f64,
    pub(crate) states: StateConfig,
    pub(crate) size_priors: Option<SizePriors>,
    pub(crate) camera_size: [u32; 2],
    pub(crate) road: RoadSource,
}

impl Analytics {
    pub(crate) fn new(
        tracker: Tracker,
        calibration: Option<&Calibration>,
        config: AnalyticsConfig,
    ) -> Result<Self, PipelineError> {
        let [width, height] = config.camera_size;
        let mut road = None;
        let mut road_given = false;
        let (bev, heat) = match calibration {
            Some(cal) => {
                let mapper = BevMapper::new(
                    cal.camera_to_satellite.clone(),
                    cal.distortion,
                    cal.metres_per_pixel,
                )?;
                config.states.validate().map_err(PipelineError::States)?;
                // With the image size the BEV stage predicts through boxes cut by the image
                // edge instead of taking their (wrong) bottom centre as the ground point.
                let mut builder = BevAnalyser::builder(mapper)
                    .fps(config.fps)
                    .image_size(width, height)
                    .states(config.states);
                if let Some(priors) = config.size_priors {
                    builder = builder.cuboids(CuboidBuilder::new().priors(priors));
                }
                match config.road {
                    RoadSource::None => {}
                    RoadSource::Given(mask) => {
                        if mask.dimensions() != (cal.satellite_size[0], cal.satellite_size[1]) {
                            return Err(PipelineError::Config {
                                name: "road-mask",
                                reason: format!(
                                    "the mask is {}×{} but the calibration's satellite image is {}×{}",
                                    mask.dimensions().0,
                                    mask.dimensions().1,
                                    cal.satellite_size[0],
                                    cal.satellite_size[1]
                                ),
                            });
                        }
                        builder = builder.road(mask);
                        road_given = true;
                    }
                    RoadSource::Grow(satellite) => {
                        road = Some(RoadGrowing::new(
                            road_segmenter(cal.metres_per_pixel)?,
                            satellite,
                        ));
                    }
                }
                let bev = builder.build()?;
                let heat = HeatMap::builder(cal.satellite_size[0], cal.satellite_size[1])
                    .metres_per_pixel(cal.metres_per_pixel)
                    .build()?;
                (Some(bev), Some(heat))
            }
            None => (None, None),
        };
        Ok(Self {
            tracker,
            bev,
            heat,
            // Only per-second bins are written: fold as the frames come, so a run of days stays small.
            timeseries: TimeSeries::folded(traffic_heatmap::Interval::Second),
            detections: 0,
            events: 0,
            calibration: calibration.cloned(),
            timeseries_error: None,
            road,
            road_given,
            last_time_s: 0.0,
            tally: Tally::default(),
            entered: BTreeMap::new(),
        })
    }

    /// One frame through the tracker and the BEV stage; `detections` is `None` on a frame the
    /// detector skipped.
    pub(crate) fn process(
        &mut self,
        frame: Frame,
        detections: Option<Vec<Detection>>,
    ) -> FrameAnalysis {
        let detector_ran = detections.is_some();
        let detections = detections.unwrap_or_default();
        self.detections += detections.len() as u64;
        let tracks = if detector_ran {
            self.tracker.update(&detections)
        } else {
            self.tracker.predict_only()
        };
        // The BEV stage keeps what it needs of each track; trajectories a caller's tracker
        // records would only pile up over a long run.
        if self
            .tracker
            .frame_count()
            .is_multiple_of(TRAJECTORY_DRAIN_FRAMES)
        {
            drop(self.tracker.drain_trajectories());
        }
        let (states, events) = match self.bev.as_mut() {
            Some(bev) => {
                // Each track brings the detection that updated it; the BEV stage reads that
                // box's edges (the tracker's box blends prediction and detection).
                let observations: Vec<TrackObservation> =
                    tracks.iter().map(TrackObservation::from).collect();
                let states = if detector_ran {
                    bev.update(&observations)
                } else {
                    bev.predict_only(&observations)
                };
                if let Some(road) = self.road.as_mut() {
                    road.collect(bev, frame.time_s, false);
                    if road.due(bev.road_seeds().len(), frame.time_s) {
                        road.start(bev.road_seeds(), frame.time_s);
                    }
                }
                (states, bev.drain_events())
            }
            None => (Vec::new(), Vec::new()),
        };
        self.events += events.len() as u64;
        self.last_time_s = frame.time_s;
        let frame_no = self.tracker.frame_count();
        for t in &tracks {
            self.tally.seen(t.id, t.class, frame_no);
        }
        for s in &states {
            if let Some(kmh) = moving_vehicle_kmh(s) {
                self.tally.moving(s.id, kmh as f32);
            }
        }
        if frame_no.is_multiple_of(TRAJECTORY_DRAIN_FRAMES) {
            self.tally.fold_gone(frame_no);
        }
        for e in &events {
            // A parked car seen again under a new track id goes on with its episode.
            if e.transition == traffic_bev::Transition::Entered && e.continues_id.is_none() {
                *self.entered.entry(e.state.name().to_string()).or_default() += 1;
            }
        }
        if let Some(heat) = self.heat.as_mut() {
            // Samples outside the grid are counted as dropped by the heat map, not errors.
            let _ = heat.add_frame(&heat_samples(&states));
        }
        self.push_time_series(&frame, &tracks, &states, &events);
        FrameAnalysis {
            frame,
            detections,
            detector_ran,
            tracks,
            states,
            events,
        }
    }

    fn push_time_series(
        &mut self,
        frame: &Frame,
        tracks: &[Track],
        states: &[RoadUserState],
        events: &[TrafficEvent],
    ) {
        let mut summary = FrameSummary::new(frame.index, frame.time_s);
        for t in tracks {
            summary.add_road_user(t.class.name(), t.class.is_vehicle());
        }
        for s in states {
            if let Some(v) = s.speed.filter(|_| moving_vehicle_kmh(s).is_some()) {
                summary.add_moving_vehicle(v.mps);
            }
        }
        for e in events {
            summary.add_event(&format!("{}_{}", e.state.name(), transition_name(e)));
        }
        if let Err(e) = self.timeseries.push(summary) {
            self.timeseries_error.get_or_insert(e.to_string());
        }
    }

    /// The state at a checkpoint, taken between two frames (waits for a running road
    /// segmentation).
    pub(crate) fn checkpoint(&mut self) -> Result<AnalyticsState, PipelineError> {
        let heat = match &self.heat {
            Some(h) => {
                // Deflated: the grids are mostly empty cells (3 MB → tens of kB on the street
                // video), and a checkpoint is written every few seconds.
                let err = |e: std::io::Error| PipelineError::Stage {
                    stage: "checkpoint",
                    reason: format!("cannot encode the heat map: {e}"),
                };
                let mut deflate =
                    flate2::write::DeflateEncoder::new(Vec::new(), flate2::Compression::fast());
                h.write_to(&mut deflate).map_err(err)?;
                Some(serde_bytes::ByteBuf::from(deflate.finish().map_err(err)?))
            }
            None => None,
        };
        Ok(AnalyticsState {
            tracker: self.tracker.clone(),
            bev: self.bev.clone(),
            heat,
            timeseries: self.timeseries.clone(),
            detections: self.detections,
            events: self.events,
            timeseries_error: self.timeseries_error.clone(),
            road: self.road.as_mut().map(RoadGrowing::checkpoint),
            last_time_s: self.last_time_s,
            tally: self.tally.clone(),
            entered: self.entered.clone(),
        })
    }

    /// Goes on from a checkpoint of the same run (same calibration, options and tracker).
    pub(crate) fn restore(&mut self, state: AnalyticsState) -> Result<(), PipelineError> {
        let mismatch = |what: &str| PipelineError::Stage {
            stage: "resume",
            reason: format!(
                "the checkpoint {what}; resume with the options the run was started with"
            ),
        };
        if state.bev.is_some() != self.bev.is_some() {
            return Err(mismatch("and this run differ in having a calibration"));
        }
        if state.road.is_some() != self.road.is_some() {
            return Err(mismatch("and this run differ in growing the road mask"));
        }
        self.heat = match (state.heat, self.heat.is_some()) {
            (Some(bytes), true) => Some(HeatMap::read_from(
                &mut flate2::read::DeflateDecoder::new(bytes.as_slice()),
                std::path::Path::new("checkpoint"),
            )?),
            (None, false) => None,
            _ => return Err(mismatch("and this run differ in keeping heat maps")),
        };
        self.tracker = state.tracker;
        if let (Some(bev), Some(saved)) = (self.bev.as_mut(), state.bev) {
            bev.resume_from(saved);
        }
        self.timeseries = state.timeseries;
        self.detections = state.detections;
        self.events = state.events;
        self.timeseries_error = state.timeseries_error;
        if let (Some(road), Some(saved)) = (self.road.as_mut(), state.road) {
            road.restore(saved);
        }
        self.last_time_s = state.last_time_s;
        self.tally = state.tally;
        self.entered = state.entered;
        Ok(())
    }

    /// Segments the road a last time with every seed of the run (if there are new ones).
    fn final_road(&mut self) {
        let Some(bev) = self.bev.as_mut() else {
            return;
        };
        if let Some(road) = self.road.as_mut() {
            road.collect(bev, self.last_time_s, true);
            let seeds = bev.road_seeds().len();
            if seeds > road.seeds_used && seeds > 0 {
                road.start(bev.road_seeds(), self.last_time_s);
                road.collect(bev, self.last_time_s, true);
            }
        }
    }

    /// Ends the run: the last road segmentation, then the counts of `summary` (frames, timings
    /// and the outcome are the caller's) and everything the sinks need.
    pub(crate) fn finish(mut self, mut summary: RunSummary, detector: String) -> RunArtifacts {
        self.final_road();
        summary.detections = self.detections;
        summary.tracks = self.tally.tracks();
        summary.events = self.events;
        let (segmentations, time) = self
            .road
            .as_ref()
            .map_or((0, Duration::ZERO), |r| (r.segmentations, r.time));
        summary.road_segmentations = segmentations;
        summary.road_segmentation_ms = time.as_secs_f64() * 1e3;
        summary.notes.extend(self.notes());
        RunArtifacts {
            summary,
            detector,
            traffic_summary: self.traffic_summary(),
            road_seeds: self.bev.as_ref().map_or(0, |b| b.road_seeds().len()),
            road_mask: self.bev.as_ref().and_then(|b| b.road()).cloned(),
            calibration: self.calibration,
            heat_map: self.heat,
            time_series: self.timeseries,
            contributed: SinkOutput::default(),
        }
    }

    /// Traffic figures for the report: road users per class, vehicle speeds, events per state.
    fn traffic_summary(&self) -> Vec<(String, String)> {
        let mut lines = Vec::new();
        let mut per_class: BTreeMap<&str, u64> = BTreeMap::new();
        for (c, n) in self.tally.per_class() {
            *per_class.entry(c.name()).or_default() += n;
        }
        let text = |m: &BTreeMap<&str, u64>| {
            if m.is_empty() {
                "none".to_string()
            } else {
                m.iter()
                    .map(|(k, v)| format!("{k} {v}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            }
        };
        lines.push(("road users by class".to_string(), text(&per_class)));
        if self.bev.is_some() {
            lines.push((
                "vehicle speeds (median per vehicle)".to_string(),
                speed_study(self.tally.vehicle_speeds()),
            ));
            let entered = self.entered.iter().map(|(k, v)| (k.as_str(), *v)).collect();
            lines.push(("events entered by state".to_string(), text(&entered)));
        }
        lines
    }

    fn notes(&self) -> Vec<String> {
        let mut notes = Vec::new();
        let Some(bev) = &self.bev else {
            notes.push(
                "no calibration given: positions in metres, speeds, headings, 3D boxes, traffic states and heat maps were not computed (give --calibration)"
                    .to_string(),
            );
            notes.extend(self.timeseries_note());
            return notes;
        };
        if bev.rejected_observations() > 0 {
            notes.push(format!(
                "{} observations could not be mapped to the ground (above the horizon or outside the calibrated area)",
                bev.rejected_observations()
            ));
        }
        match &self.road {
            Some(r) => {
                if let Some(e) = &r.error {
                    notes.push(format!("road segmentation: {e}"));
                }
                if r.segmentations == 0 && bev.road().is_none() {
                    notes.push(format!(
                        "no road mask: fewer than {MIN_ROAD_SEEDS} trajectory points of moving vehicles to seed the road segmentation; parked vehicles were judged without the road border"
                    ));
                }
            }
            None if !self.road_given => notes.push(
                "no road mask (no satellite image given): parked vehicles were judged without the road border (give --satellite or --road-mask)"
                    .to_string(),
            ),
            None => {}
        }
        notes.extend(self.timeseries_note());
        notes
    }

    fn timeseries_note(&self) -> Option<String> {
        self.timeseries_error
            .as_ref()
            .map(|e| format!("time series incomplete: {e}"))
    }
}

/// The speed of a vehicle that moves (not parked, at least [`MOVING_SPEED_MPS`]), km/h.
fn moving_vehicle_kmh(s: &RoadUserState) -> Option<f64> {
    let v = s.speed?;
    (s.class.is_vehicle() && !s.states.parked && v.mps >= MOVING_SPEED_MPS).then(|| v.kmh())
}

/// One heat-map sample per layer a road user's state calls for.
pub(crate) fn heat_samples(states: &[RoadUserState]) -> Vec<HeatSample> {
    let mut samples = Vec::with_capacity(states.len() * 2);
    for s in states {
        let [x, y] = s.satellite_px;
        let moving = s.speed.is_some_and(|v| v.mps >= MOVING_SPEED_MPS);
        if s.class == RoadUserClass::Pedestrian {
            samples.push(HeatSample::at_pixel(Layer::Pedestrians, x, y));
        } else if !s.states.parked && moving {
            samples.push(HeatSample::at_pixel(Layer::MovingVehicles, x, y));
        }
        for (on, layer) in [
            (s.states.speeding, Layer::Speeding),
            (s.states.congested, Layer::Congestion),
            (s.states.collision_risk, Layer::CollisionRisk),
        ] {
            if on {
                samples.push(HeatSample::at_pixel(layer, x, y));
            }
        }
    }
    samples
}

/// A track unseen this many frames is gone for good (the tracker drops one after its max age,
/// 8 frames, 60 when stationary, by default), and is folded into the totals.
const TRACK_GONE_FRAMES: u64 = 3000;

/// The report's per-track figures (class, speed while moving), with the tracks gone for good
/// folded into totals, so a run of days holds only the recent tracks.
#[derive(Default, Clone, serde::Serialize, serde::Deserialize)]
struct Tally {
    /// Live (recent) tracks: last class, last frame seen, speeds while moving (km/h).
    live: HashMap<u64, (RoadUserClass, u64, Vec<f32>)>,
    /// Tracks folded per class.
    folded: HashMap<RoadUserClass, u64>,
    /// One speed per folded vehicle that moved for 10 frames (see [`vehicle_speed`]).
    folded_speeds: Vec<f32>,
}

impl Tally {
    fn seen(&mut self, id: u64, class: RoadUserClass, frame: u64) {
        let entry = self.live.entry(id).or_insert((class, frame, Vec::new()));
        entry.0 = class;
        entry.1 = frame;
    }

    fn moving(&mut self, id: u64, kmh: f32) {
        if let Some(entry) = self.live.get_mut(&id) {
            entry.2.push(kmh);
        }
    }

    fn fold_gone(&mut self, frame: u64) {
        let gone: Vec<u64> = self
            .live
            .iter()
            .filter(|(_, (_, last, _))| frame.saturating_sub(*last) > TRACK_GONE_FRAMES)
            .map(|(id, _)| *id)
            .collect();
        for id in gone {
            if let Some((class, _, speeds)) = self.live.remove(&id) {
                *self.folded.entry(class).or_default() += 1;
                self.folded_speeds.extend(vehicle_speed(&speeds));
            }
        }
    }

    fn tracks(&self) -> u64 {
        self.live.len() as u64 + self.folded.values().sum::<u64>()
    }

    fn per_class(&self) -> Vec<(RoadUserClass, u64)> {
        let mut counts = self.folded.clone();
        for (class, _, _) in self.live.values() {
            *counts.entry(*class).or_default() += 1;
        }
        counts.into_iter().collect()
    }

    fn vehicle_speeds(&self) -> Vec<f32> {
        let mut speeds = self.folded_speeds.clone();
        speeds.extend(self.live.values().filter_map(|(_, _, s)| vehicle_speed(s)));
        speeds
    }
}

/// A vehicle's speed for a spot-speed study: its median while moving, after at least 10
/// frames.
fn vehicle_speed(moving_kmh: &[f32]) -> Option<f32> {
    if moving_kmh.len() < 10 {
        return None;
    }
    let mut v = moving_kmh.to_vec();
    v.sort_by(f32::total_cmp);
    Some(v[v.len() / 2])
}

/// One speed per vehicle (see [`vehicle_speed`]), as spot-speed studies count vehicles, not
/// frames: mean, median, 85th percentile and maximum.
fn speed_study(vehicle_speeds: Vec<f32>) -> String {
    let mut speeds: Vec<f64> = vehicle_speeds.into_iter().map(f64::from).collect();
    if speeds.is_empty() {
        return "no vehicle moved for 10 frames".to_string();
    }
    speeds.sort_by(f64::total_cmp);
    let at = |q: f64| speeds[((speeds.len() - 1) as f64 * q).round() as usize];
    format!(
        "{} vehicles: mean {:.1} km/h, median {:.1}, 85th percentile {:.1}, max {:.1}",
        speeds.len(),
        speeds.iter().sum::<f64>() / speeds.len() as f64,
        at(0.5),
        at(0.85),
        at(1.0)
    )
}
