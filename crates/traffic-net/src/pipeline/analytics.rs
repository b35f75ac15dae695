//! The per-frame analytics: track → BEV (metres, speed, heading, cuboid, states) → heat maps and
//! time series. One value per frame flows out: [`FrameAnalysis`].

use super::PipelineError;
use crate::video::Frame;
use std::collections::{BTreeSet, HashMap, VecDeque};
use traffic_bev::{
    BevAnalyser, BevMapper, RoadUserState, StateConfig, TrackObservation, TrafficEvent,
};
use traffic_calib::Calibration;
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
}

impl Analytics {
    pub(crate) fn new(
        tracker: Tracker,
        calibration: Option<&Calibration>,
        fps: f64,
        speed_limit_kmh: Option<f64>,
        camera_size: [u32; 2],
    ) -> Result<Self, PipelineError> {
        let _ = camera_size;
        let cfg_err = |e: &dyn std::fmt::Display| PipelineError::Calibration(e.to_string());
        let (bev, heat) = match calibration {
            Some(cal) => {
                let mapper = BevMapper::new(
                    cal.camera_to_satellite.clone(),
                    cal.distortion,
                    cal.metres_per_pixel,
                )
                .map_err(|e| cfg_err(&e))?;
                let mut states = StateConfig::default();
                if let Some(limit) = speed_limit_kmh {
                    states =
                        states
                            .with_speed_limit_kmh(limit)
                            .map_err(|e| PipelineError::Config {
                                name: "speed-limit-kmh",
                                reason: e.to_string(),
                            })?;
                }
                let bev = BevAnalyser::builder(mapper)
                    .fps(fps)
                    .states(states)
                    .build()
                    .map_err(|e| cfg_err(&e))?;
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
        })
    }

    pub(crate) fn process(&mut self, frame: Frame, detections: Vec<Detection>) -> FrameAnalysis {
        self.detections += detections.len() as u64;
        let tracks = self.tracker.update(&detections);
        self.confirmed.extend(tracks.iter().map(|t| t.id));
        let (states, events) = match self.bev.as_mut() {
            Some(bev) => {
                let observations: Vec<TrackObservation> = tracks
                    .iter()
                    .map(|t| TrackObservation {
                        observed: t.time_since_update == 0,
                        ..TrackObservation::new(t.id, t.class, t.bbox)
                    })
                    .collect();
                let states = bev.update(&observations);
                (states, bev.drain_events())
            }
            None => (Vec::new(), Vec::new()),
        };
        self.events += events.len() as u64;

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
