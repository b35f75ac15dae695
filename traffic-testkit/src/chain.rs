//! The chain the accuracy tests measure: a traffic-sim scene's truth → the simulated detector →
//! the tracker → the BEV analyser, one frame at a time, without rendering (the detector reads
//! the truth, so a 30 s clip runs in a second or two).

use traffic_bev::{
    BevAnalyser, BevAnalyserBuilder, BevMapper, ClassSize, RoadUserState, SizePriors, StateConfig,
    TrackObservation, TrafficEvent,
};
use traffic_detect::{Detection, RoadUserClass};
use traffic_sim::{
    FrameTruth, SceneConfig, SimulatedDetector, SimulatedDetectorBuilder, Simulation,
    class_dimensions_m,
};
use traffic_track::{Track, Tracker, TrackerBuilder};

use crate::TestkitError;

/// traffic-bev's size priors set to the simulator's exact class dimensions.
pub fn sim_size_priors() -> Result<SizePriors, TestkitError> {
    RoadUserClass::ALL
        .iter()
        .try_fold(SizePriors::default(), |p, &c| {
            let d = class_dimensions_m(c);
            Ok(p.with(c, ClassSize::new(d[0], d[1], d[2]))?)
        })
}

/// The BEV states configured for a scene's scripted events: its speed limit and close-encounter
/// distance, and parking after 5 s (the clips are short: a vehicle at rest for 5 s next to the
/// kerb counts as parked).
pub fn scene_states(sim: &Simulation) -> StateConfig {
    let events = sim.events();
    StateConfig {
        speed_limit_mps: events.speed_limit_mps,
        collision_distance_m: events.close_encounter_m,
        collision_exit_distance_m: events.close_encounter_m + 0.5,
        parked_after_s: 5.0,
        ..StateConfig::default()
    }
}

/// The exact BEV mapper of a scene: its true `G`, lens and scale.
pub fn exact_mapper(sim: &Simulation) -> Result<BevMapper, TestkitError> {
    Ok(BevMapper::new(
        sim.camera_to_satellite(),
        sim.distortion(),
        sim.metres_per_pixel(),
    )?)
}

/// Where the identities the BEV stage sees come from.
enum Identities {
    /// The tracker's ids (the real chain).
    Tracker(Tracker),
    /// Each detection carries the id of the truth object it overlaps most (IoU > 0.5); others
    /// are dropped. Takes the tracker out of a measurement.
    Truth,
}

/// One frame through the chain.
#[derive(Debug, Clone)]
pub struct ChainFrame {
    /// The frame index.
    pub frame: u64,
    /// The simulator's truth of the frame.
    pub truth: FrameTruth,
    /// What the simulated detector reported.
    pub detections: Vec<Detection>,
    /// The tracker's tracks (empty with [`SimChainBuilder::truth_identities`]).
    pub tracks: Vec<Track>,
    /// What the BEV analyser was given: each track with the box of its detection.
    pub observations: Vec<TrackObservation>,
    /// The BEV analyser's road users after the frame.
    pub states: Vec<RoadUserState>,
    /// The state transitions of the frame.
    pub events: Vec<TrafficEvent>,
}

type Configure = Box<dyn FnOnce(BevAnalyserBuilder) -> BevAnalyserBuilder>;

/// Configures a [`SimChain`]; [`SimChain::builder`] starts one.
pub struct SimChainBuilder {
    sim: Simulation,
    detector: SimulatedDetectorBuilder,
    tracker: TrackerBuilder,
    truth_identities: bool,
    mapper: Option<BevMapper>,
    configure: Option<Configure>,
    frames: Option<u64>,
}

impl SimChainBuilder {
    /// The simulated detector's noise (misses, jitter, false positives, class confusion);
    /// default: traffic-bev's accuracy test, miss rate 0.05 and 1 px jitter over the
    /// simulator's other defaults. The chain sets the image size and the seed.
    pub fn detector(mut self, detector: SimulatedDetectorBuilder) -> Self {
        self.detector = detector;
        self
    }

    /// The tracker's settings (default: [`Tracker::builder`]).
    pub fn tracker(mut self, tracker: TrackerBuilder) -> Self {
        self.tracker = tracker;
        self
    }

    /// Gives the BEV stage the truth's identities instead of the tracker's (see
    /// [`ChainFrame::tracks`]).
    pub fn truth_identities(mut self, on: bool) -> Self {
        self.truth_identities = on;
        self
    }

    /// The BEV mapper (default: [`exact_mapper`], the scene's true calibration).
    pub fn mapper(mut self, mapper: BevMapper) -> Self {
        self.mapper = Some(mapper);
        self
    }

    /// Further analyser settings, applied after the chain's own (the scene's fps, image size
    /// and [`scene_states`]).
    pub fn analyser(
        mut self,
        configure: impl FnOnce(BevAnalyserBuilder) -> BevAnalyserBuilder + 'static,
    ) -> Self {
        self.configure = Some(Box::new(configure));
        self
    }

    /// Runs at most `frames` frames (default: the whole clip).
    pub fn frames(mut self, frames: u64) -> Self {
        self.frames = Some(frames);
        self
    }

    /// Builds the detector, the tracker and the analyser.
    pub fn build(self) -> Result<SimChain, TestkitError> {
        let sim = self.sim;
        let [w, h] = sim.camera_size();
        let mapper = match self.mapper {
            Some(m) => m,
            None => exact_mapper(&sim)?,
        };
        let mut analyser = BevAnalyser::builder(mapper)
            .fps(sim.fps())
            .image_size(w, h)
            .states(scene_states(&sim));
        if let Some(configure) = self.configure {
            analyser = configure(analyser);
        }
        let identities = if self.truth_identities {
            Identities::Truth
        } else {
            Identities::Tracker(self.tracker.build()?)
        };
        let end = self
            .frames
            .map_or(sim.frame_count(), |n| n.min(sim.frame_count()));
        Ok(SimChain {
            detector: self.detector.image_size(w, h).seed(sim.seed()).build(),
            analyser: analyser.build()?,
            identities,
            next: 0,
            end,
            sim,
        })
    }
}

/// The simulated detector → tracker → BEV chain over a traffic-sim clip.
///
/// ```no_run
/// use traffic_sim::SceneConfig;
/// use traffic_testkit::SimChain;
/// let mut scene = SceneConfig::urban_straight();
/// scene.duration_s = 10.0;
/// let mut chain = SimChain::scene(scene, 11)?.build()?;
/// while let Some(f) = chain.next_frame()? {
///     for s in &f.states {
///         if let Some(v) = s.speed {
///             println!("frame {} track {} {:.1} km/h", f.frame, s.id, v.kmh());
///         }
///     }
/// }
/// # Ok::<(), traffic_testkit::TestkitError>(())
/// ```
pub struct SimChain {
    sim: Simulation,
    detector: SimulatedDetector,
    identities: Identities,
    analyser: BevAnalyser,
    next: u64,
    end: u64,
}

impl SimChain {
    /// A chain over `sim` (its seed also seeds the detector).
    pub fn builder(sim: Simulation) -> SimChainBuilder {
        SimChainBuilder {
            sim,
            detector: SimulatedDetector::builder().miss_rate(0.05).jitter_px(1.0),
            tracker: Tracker::builder(),
            truth_identities: false,
            mapper: None,
            configure: None,
            frames: None,
        }
    }

    /// A chain over a new simulation of `scene` with `seed`.
    pub fn scene(scene: SceneConfig, seed: u64) -> Result<SimChainBuilder, TestkitError> {
        Ok(Self::builder(Simulation::new(scene, seed)?))
    }

    /// The simulation.
    pub fn sim(&self) -> &Simulation {
        &self.sim
    }

    /// The simulation, ending the chain.
    pub fn into_sim(self) -> Simulation {
        self.sim
    }

    /// The BEV analyser (road seeds, rejected observations so far).
    pub fn analyser(&self) -> &BevAnalyser {
        &self.analyser
    }

    /// The tracker; `None` with truth identities.
    pub fn tracker(&self) -> Option<&Tracker> {
        match &self.identities {
            Identities::Tracker(t) => Some(t),
            Identities::Truth => None,
        }
    }

    /// Frames the chain runs in all.
    pub fn frame_count(&self) -> u64 {
        self.end
    }

    /// Runs the next frame; `None` after the last.
    pub fn next_frame(&mut self) -> Result<Option<ChainFrame>, TestkitError> {
        if self.next >= self.end {
            return Ok(None);
        }
        let frame = self.next;
        self.next += 1;
        let truth = self.sim.truth(frame)?;
        let detections = self.detector.detect(&truth);
        let (tracks, observations): (Vec<Track>, Vec<TrackObservation>) = match &mut self.identities
        {
            Identities::Tracker(tracker) => {
                let tracks = tracker.update(&detections);
                let obs = tracks.iter().map(TrackObservation::from).collect();
                (tracks, obs)
            }
            Identities::Truth => {
                let obs = detections
                    .iter()
                    .filter_map(|d| {
                        crate::best_truth_match(&truth.objects, &d.bbox)
                            .filter(|&(_, iou)| iou > 0.5)
                            .map(|(t, _)| TrackObservation::new(t.id, t.class, d.bbox))
                    })
                    .collect();
                (Vec::new(), obs)
            }
        };
        let states = self.analyser.update(&observations);
        let events = self.analyser.drain_events();
        Ok(Some(ChainFrame {
            frame,
            truth,
            detections,
            tracks,
            observations,
            states,
            events,
        }))
    }
}

impl Iterator for SimChain {
    type Item = Result<ChainFrame, TestkitError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_frame().transpose()
    }
}
