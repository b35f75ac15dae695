//! The per-frame analytics: track → BEV (metres, speed, heading, cuboid, states) → heat maps and
//! time series. One value per frame flows out: [`FrameAnalysis`].

use super::PipelineError;
use crate::video::Frame;
use image::RgbImage;
use std::collections::{BTreeSet, HashMap, VecDeque};
use std::sync::{Arc, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use traffic_bev::{
    BevAnalyser, BevMapper, CuboidBuilder, RoadMask, RoadSegmenter, RoadUserState, SizePriors,
    StateConfig, TrackObservation, TrafficEvent,
};
use traffic_calib::{Calibration, Point2};
use traffic_detect::{Detection, RoadUserClass};
use traffic_heatmap::{FrameSummary, HeatMap, HeatSample, Layer, TimeSeries};
use traffic_track::{Track, Tracker};

/// Everything the pipeline knows about one frame.
#[derive(Debug, Clone)]
pub struct FrameAnalysis {
    /// The frame.
    pub frame: Frame,
    /// The detector's output.
    pub detections: Vec<Detection>,
    /// The tracker's confirmed tracks.
    pub tracks: Vec<Track>,
    /// Metric state of each tracked road user (empty without a calibration).
    pub states: Vec<RoadUserState>,
    /// Traffic events raised in this frame.
    pub events: Vec<TrafficEvent>,
}

/// Points kept per trajectory tail in the videos.
pub(crate) const TAIL_POINTS: usize = 40;

/// Speed above which a non-parked vehicle counts as moving for heat maps and mean speed, m/s.
const MOVING_SPEED_MPS: f64 = 1.0;

/// Recent camera ground points and satellite positions of one track.
pub(crate) type Tails = (VecDeque<[f64; 2]>, VecDeque<[f64; 2]>);

/// Trajectory seeds needed before the road is first segmented.
const MIN_ROAD_SEEDS: usize = 30;

/// Video time between two road segmentations, at least, seconds.
const MIN_ROAD_INTERVAL_S: f64 = 1.0;

/// Radius of the median pre-filter of road growing (traffic-bev's default: 5×5, which wipes out
/// lane and bay markings so the growth crosses them).
const ROAD_MEDIAN_RADIUS: u32 = 2;

/// Enclosed non-road patches up to this area are filled (painted arrows, crossing stripes, bay
/// marks), so they do not count as road borders next to a stopped vehicle, m².
const ROAD_MAX_HOLE_M2: f64 = 10.0;

/// The road segmenter of the pipeline: traffic-bev's defaults, but the median pre-filter is
/// applied here once per run to the (unchanging) satellite image instead of on every
/// re-segmentation (it is ~90% of one segmentation's time).
fn road_segmenter(metres_per_pixel: f64) -> Result<RoadSegmenter, traffic_bev::BevError> {
    let hole_px = (ROAD_MAX_HOLE_M2 / (metres_per_pixel * metres_per_pixel)).round();
    RoadSegmenter::builder()
        .median_radius(0)
        .max_hole_px(if hole_px.is_finite() {
            hole_px as usize
        } else {
            0
        })
        .build()
}

/// Where the road mask comes from.
pub(crate) enum RoadSource {
    /// No road mask (no satellite image, or switched off).
    None,
    /// Given by the caller; never re-segmented.
    Given(RoadMask),
    /// Seeded region growing on the satellite image from the trajectory points.
    Grow(RgbImage),
}

/// Video time after which a road segmentation started on the worker thread is applied, s.
/// Segmenting takes ~0.1-0.6 s of CPU, so the analytics thread no longer stops for it; applying
/// at a fixed video time (waiting if the worker is late) keeps the run deterministic.
const ROAD_APPLY_LAG_S: f64 = 1.0;

/// The road region grown from the moving vehicles' BEV trajectory points: first once enough
/// seeds exist (so the parked state has a road border well before it can fire), then again
/// whenever the seeds have doubled, and a last time at the end of the run — O(log n)
/// segmentations of the satellite image per run, each on its own worker thread.
struct RoadGrowing {
    segmenter: RoadSegmenter,
    /// The satellite image; median-filtered by the first segmentation that needs it.
    satellite: Arc<OnceSatellite>,
    /// The segmentation running on a worker thread and the video time to apply it at.
    pending: Option<(JoinHandle<RoadJob>, f64)>,
    seeds_used: usize,
    last_time_s: f64,
    segmentations: u32,
    time: Duration,
    error: Option<String>,
}

/// The raw satellite image and its median-filtered version, computed once.
struct OnceSatellite {
    raw: RgbImage,
    filtered: OnceLock<RgbImage>,
}

/// What a worker thread hands back: the mask (or why not) and the CPU time it took.
type RoadJob = (Result<RoadMask, traffic_bev::BevError>, Duration);

impl RoadGrowing {
    fn new(segmenter: RoadSegmenter, satellite: RgbImage) -> Self {
        Self {
            segmenter,
            satellite: Arc::new(OnceSatellite {
                raw: satellite,
                filtered: OnceLock::new(),
            }),
            pending: None,
            seeds_used: 0,
            last_time_s: 0.0,
            segmentations: 0,
            time: Duration::ZERO,
            error: None,
        }
    }

    fn due(&self, seeds: usize, time_s: f64) -> bool {
        self.pending.is_none()
            && seeds >= MIN_ROAD_SEEDS
            && seeds >= 2 * self.seeds_used
            && (self.segmentations == 0 || time_s - self.last_time_s >= MIN_ROAD_INTERVAL_S)
    }

    /// Starts a segmentation with the current seeds on a worker thread.
    fn start(&mut self, seeds: &[Point2<f64>], time_s: f64) {
        // Keep the seeds count (also on failure) so the next attempt waits for more of them.
        self.seeds_used = seeds.len();
        let seeds = seeds.to_vec();
        let segmenter = self.segmenter;
        let satellite = Arc::clone(&self.satellite);
        let handle = std::thread::spawn(move || {
            let t0 = Instant::now();
            let filtered = satellite
                .filtered
                .get_or_init(|| traffic_bev::median_filter(&satellite.raw, ROAD_MEDIAN_RADIUS));
            (segmenter.segment(filtered, &seeds), t0.elapsed())
        });
        self.pending = Some((handle, time_s + ROAD_APPLY_LAG_S));
        self.last_time_s = time_s;
        self.segmentations += 1;
    }

    /// Applies the running segmentation once its video time has come (`force`: now, e.g. at
    /// the end of the run), waiting for the worker if it is not done yet.
    fn collect(&mut self, bev: &mut BevAnalyser, time_s: f64, force: bool) {
        let Some((_, apply_at)) = &self.pending else {
            return;
        };
        if !force && time_s < *apply_at {
            return;
        }
        let Some((handle, _)) = self.pending.take() else {
            return;
        };
        match handle.join() {
            Ok((result, took)) => {
                self.time += took;
                match result {
                    Ok(mask) => bev.set_road(mask),
                    Err(e) => {
                        self.error.get_or_insert(e.to_string());
                    }
                }
            }
            Err(_) => {
                self.error
                    .get_or_insert("the road segmentation thread panicked".to_string());
            }
        }
    }
}

pub(crate) struct Analytics {
    tracker: Tracker,
    bev: Option<BevAnalyser>,
    pub(crate) heat: Option<HeatMap>,
    pub(crate) timeseries: TimeSeries,
    confirmed: BTreeSet<u64>,
    detections: u64,
    events: u64,
    /// Recent ground points (camera px) and satellite positions per live track.
    pub(crate) tails: HashMap<u64, Tails>,
    pub(crate) calibration: Option<Calibration>,
    timeseries_error: Option<String>,
    road: Option<RoadGrowing>,
    road_given: bool,
    last_time_s: f64,
    /// Last class of every confirmed track.
    classes: HashMap<u64, RoadUserClass>,
    /// Speeds of each vehicle while moving (not parked), km/h.
    moving_speeds_kmh: HashMap<u64, Vec<f32>>,
    /// Entered events per state name.
    entered: std::collections::BTreeMap<&'static str, u64>,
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
        let cfg_err = |e: &dyn std::fmt::Display| PipelineError::Calibration(e.to_string());
        let [width, height] = config.camera_size;
        let mut road = None;
        let mut road_given = false;
        let (bev, heat) = match calibration {
            Some(cal) => {
                let mapper = BevMapper::new(
                    cal.camera_to_satellite.clone(),
                    cal.distortion,
                    cal.metres_per_pixel,
                )
                .map_err(|e| cfg_err(&e))?;
                config
                    .states
                    .validate()
                    .map_err(|e| PipelineError::Config {
                        name: "states",
                        reason: e.to_string(),
                    })?;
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
                            road_segmenter(cal.metres_per_pixel).map_err(|e| cfg_err(&e))?,
                            satellite,
                        ));
                    }
                }
                let bev = builder.build().map_err(|e| cfg_err(&e))?;
                let heat = HeatMap::builder(cal.satellite_size[0], cal.satellite_size[1])
                    .metres_per_pixel(cal.metres_per_pixel)
                    .build()
                    .map_err(|e| PipelineError::Stage {
                        stage: "heat map",
                        reason: e.to_string(),
                    })?;
                (Some(bev), Some(heat))
            }
            None => (None, None),
        };
        Ok(Self {
            tracker,
            bev,
            heat,
            timeseries: TimeSeries::new(),
            confirmed: BTreeSet::new(),
            detections: 0,
            events: 0,
            tails: HashMap::new(),
            calibration: calibration.cloned(),
            timeseries_error: None,
            road,
            road_given,
            last_time_s: 0.0,
            classes: HashMap::new(),
            moving_speeds_kmh: HashMap::new(),
            entered: Default::default(),
        })
    }

    pub(crate) fn process(&mut self, frame: Frame, detections: Vec<Detection>) -> FrameAnalysis {
        self.detections += detections.len() as u64;
        let tracks = self.tracker.update(&detections);
        self.confirmed.extend(tracks.iter().map(|t| t.id));
        let (states, events) = match self.bev.as_mut() {
            Some(bev) => {
                // Each updated track with the box of its detection (the tracker's box blends
                // prediction and detection, which blurs the box edges the BEV stage reads).
                let observations: Vec<TrackObservation> =
                    tracks.iter().map(TrackObservation::from).collect();
                let states = bev.update(&observations);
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
        for t in &tracks {
            self.classes.insert(t.id, t.class);
        }
        for s in &states {
            if s.class.is_vehicle()
                && !s.states.parked
                && let Some(v) = s.speed
                && v.mps >= MOVING_SPEED_MPS
            {
                self.moving_speeds_kmh
                    .entry(s.id)
                    .or_default()
                    .push(v.kmh() as f32);
            }
        }
        for e in &events {
            // A parked car seen again under a new track id goes on with its episode.
            if e.transition == traffic_bev::Transition::Entered && e.continues_id.is_none() {
                *self.entered.entry(e.state.name()).or_default() += 1;
            }
        }

        // Trajectory tails for the videos.
        let live: BTreeSet<u64> = tracks.iter().map(|t| t.id).collect();
        self.tails.retain(|id, _| live.contains(id));
        for t in &tracks {
            let entry = self.tails.entry(t.id).or_default();
            push_bounded(&mut entry.0, t.ground_point());
        }
        for s in &states {
            if let Some(entry) = self.tails.get_mut(&s.id) {
                push_bounded(&mut entry.1, s.satellite_px);
            }
        }

        if let Some(heat) = self.heat.as_mut() {
            let mut samples = Vec::with_capacity(states.len() * 2);
            for s in &states {
                let [x, y] = s.satellite_px;
                let moving = s.speed.is_some_and(|v| v.mps >= MOVING_SPEED_MPS);
                if s.class == RoadUserClass::Pedestrian {
                    samples.push(HeatSample::at_pixel(Layer::Pedestrians, x, y));
                } else if !s.states.parked && moving {
                    samples.push(HeatSample::at_pixel(Layer::MovingVehicles, x, y));
                }
                if s.states.speeding {
                    samples.push(HeatSample::at_pixel(Layer::Speeding, x, y));
                }
                if s.states.congested {
                    samples.push(HeatSample::at_pixel(Layer::Congestion, x, y));
                }
                if s.states.collision_risk {
                    samples.push(HeatSample::at_pixel(Layer::CollisionRisk, x, y));
                }
            }
            // Samples outside the grid are counted as dropped by the heat map, not errors.
            let _ = heat.add_frame(&samples);
        }

        let mut summary = FrameSummary::new(frame.index, frame.time_s);
        for t in &tracks {
            summary.add_road_user(t.class.name(), t.class.is_vehicle());
        }
        for s in &states {
            if s.class.is_vehicle()
                && !s.states.parked
                && let Some(v) = s.speed
                && v.mps >= MOVING_SPEED_MPS
            {
                summary.add_moving_vehicle(v.mps);
            }
        }
        for e in &events {
            summary.add_event(&format!("{}_{}", e.state.name(), transition_name(e)));
        }
        if let Err(e) = self.timeseries.push(summary) {
            self.timeseries_error.get_or_insert(e.to_string());
        }

        FrameAnalysis {
            frame,
            detections,
            tracks,
            states,
            events,
        }
    }

    pub(crate) fn detections(&self) -> u64 {
        self.detections
    }

    pub(crate) fn confirmed_tracks(&self) -> u64 {
        self.confirmed.len() as u64
    }

    pub(crate) fn event_count(&self) -> u64 {
        self.events
    }

    pub(crate) fn bev(&self) -> Option<&BevAnalyser> {
        self.bev.as_ref()
    }

    /// Segments the road a last time with every seed of the run (if there are new ones) and
    /// returns the mask in use, if any.
    pub(crate) fn final_road(&mut self) -> Option<&RoadMask> {
        let bev = self.bev.as_mut()?;
        if let Some(road) = self.road.as_mut() {
            road.collect(bev, self.last_time_s, true);
            let seeds = bev.road_seeds().len();
            if seeds > road.seeds_used && seeds > 0 {
                road.start(bev.road_seeds(), self.last_time_s);
                road.collect(bev, self.last_time_s, true);
            }
        }
        bev.road()
    }

    /// Traffic figures for the report: road users per class, vehicle speeds, events per state.
    pub(crate) fn traffic_summary(&self) -> Vec<(String, String)> {
        let mut lines = Vec::new();
        let mut per_class: std::collections::BTreeMap<&str, u64> = Default::default();
        for c in self.classes.values() {
            *per_class.entry(c.name()).or_default() += 1;
        }
        let text = |m: &std::collections::BTreeMap<&str, u64>| {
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
            // One speed per vehicle (its median while moving, after at least 10 frames), as
            // spot-speed studies count vehicles, not frames.
            let mut speeds: Vec<f64> = self
                .moving_speeds_kmh
                .values()
                .filter(|v| v.len() >= 10)
                .map(|v| {
                    let mut v = v.clone();
                    v.sort_by(f32::total_cmp);
                    f64::from(v[v.len() / 2])
                })
                .collect();
            speeds.sort_by(f64::total_cmp);
            let value = if speeds.is_empty() {
                "no vehicle moved for 10 frames".to_string()
            } else {
                let at = |q: f64| speeds[((speeds.len() - 1) as f64 * q).round() as usize];
                format!(
                    "{} vehicles: mean {:.1} km/h, median {:.1}, 85th percentile {:.1}, max {:.1}",
                    speeds.len(),
                    speeds.iter().sum::<f64>() / speeds.len() as f64,
                    at(0.5),
                    at(0.85),
                    at(1.0)
                )
            };
            lines.push(("vehicle speeds (median per vehicle)".to_string(), value));
            lines.push(("events entered by state".to_string(), text(&self.entered)));
        }
        lines
    }

    /// Road segmentations run so far and their total time.
    pub(crate) fn road_segmentations(&self) -> (u32, Duration) {
        self.road
            .as_ref()
            .map_or((0, Duration::ZERO), |r| (r.segmentations, r.time))
    }

    pub(crate) fn notes(&self) -> Vec<String> {
        let mut notes = Vec::new();
        if self.bev.is_none() {
            notes.push(
                "no calibration given: positions in metres, speeds, headings, 3D boxes, traffic states and heat maps were not computed (give --calibration)"
                    .to_string(),
            );
        }
        if let Some(bev) = &self.bev
            && bev.rejected_observations() > 0
        {
            notes.push(format!(
                "{} observations could not be mapped to the ground (above the horizon or outside the calibrated area)",
                bev.rejected_observations()
            ));
        }
        if let Some(bev) = &self.bev {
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
        }
        if let Some(e) = &self.timeseries_error {
            notes.push(format!("time series incomplete: {e}"));
        }
        notes
    }
}

/// `entered` / `left`.
pub(crate) fn transition_name(e: &TrafficEvent) -> &'static str {
    match e.transition {
        traffic_bev::Transition::Entered => "entered",
        traffic_bev::Transition::Left => "left",
    }
}

fn push_bounded(q: &mut VecDeque<[f64; 2]>, p: [f64; 2]) {
    if q.len() == TAIL_POINTS {
        q.pop_front();
    }
    q.push_back(p);
}
