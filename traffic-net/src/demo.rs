//! The embedded demo: a synthetic traffic-sim scene through the whole pipeline with the simulated
//! detector, measured against the scene's exact ground truth. No download, no model.

use crate::pipeline::{
    DetectorError, FnDetector, FrameAnalysis, Pipeline, PipelineError, Progress, RunArtifacts,
    RunSummary, Sink, SinkOutput,
};
use crate::video::{Frame, FrameSource, VideoError, VideoInfo};
use std::collections::BTreeMap;
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::sync::mpsc::{Receiver, Sender, channel};
use traffic_bev::{StateConfig, TrafficEvent, TrafficState};
use traffic_calib::auto::{PointMatch, calibration_overlay};
use traffic_calib::{Calibration, ManualCalibration, Point2, Scale};
use traffic_detect::{BBox, RoadUserClass};
use traffic_sim::{FrameTruth, SceneConfig, SceneEvents, SimulatedDetector, Simulation};
use traffic_track::MotAccumulator;

/// Which preset scene the demo runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DemoScene {
    /// Straight two-lane urban road with a zebra crossing.
    #[default]
    UrbanStraight,
    /// Four-way intersection.
    Intersection,
    /// Curved road.
    Curved,
    /// Motorway.
    Motorway,
}

impl DemoScene {
    fn config(self) -> SceneConfig {
        match self {
            DemoScene::UrbanStraight => SceneConfig::urban_straight(),
            DemoScene::Intersection => SceneConfig::intersection(),
            DemoScene::Curved => SceneConfig::curved(),
            DemoScene::Motorway => SceneConfig::motorway(),
        }
    }
}

/// Settings of a demo run.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// The scene.
    pub scene: DemoScene,
    /// Seed of the scene and of the simulated detector.
    pub seed: u64,
    /// Frames to simulate (default: the scene's whole clip).
    pub frames: Option<u64>,
    /// Camera image size override (smaller is faster).
    pub image_size: Option<[u32; 2]>,
    /// Output folder (none: measure only).
    pub out_dir: Option<PathBuf>,
    /// Write the two videos.
    pub videos: bool,
    /// Render each camera frame. Off (and without videos), frames carry the empty scene and
    /// only the truth is computed (visibility still ray-cast): the same tracks, speeds, states
    /// and counts, several times faster; the report's camera background is the empty scene.
    pub render: bool,
    /// Progress reporting.
    pub progress: Progress,
    /// Simulated detector: fraction of objects missed per frame.
    pub miss_rate: f64,
    /// Simulated detector: box jitter, pixels (one sigma).
    pub jitter_px: f64,
    /// Simulated detector: probability of a confused class.
    pub class_confusion: f64,
    /// Simulated detector: false positives per frame (mean).
    pub false_positives_per_frame: f64,
    /// Click error of the hand-picked calibration points, pixels: each coordinate is off by a
    /// uniform amount of at most this, in the camera and in the satellite image.
    pub calibration_point_noise_px: f64,
    /// Time at rest before a vehicle counts as parked, seconds. The demo clips last seconds, not
    /// minutes, so the default is 5 s instead of the 60 s of a real run.
    pub parked_after_s: f64,
    /// Run the simulated detector on every n-th frame only (the tracker predicts in between),
    /// as [`crate::pipeline::PipelineBuilder::detect_every`]; 1 detects every frame.
    pub detect_every: u64,
}

impl Default for DemoOptions {
    fn default() -> Self {
        Self {
            scene: DemoScene::default(),
            seed: 7,
            frames: None,
            image_size: None,
            out_dir: None,
            videos: true,
            render: true,
            progress: Progress::Bar,
            miss_rate: 0.05,
            jitter_px: 1.0,
            class_confusion: 0.05,
            false_positives_per_frame: 0.05,
            calibration_point_noise_px: 0.5,
            parked_after_s: 5.0,
            detect_every: 1,
        }
    }
}

/// The demo's errors against ground truth.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DemoReport {
    /// The pipeline's summary.
    pub run: RunSummary,
    /// How the calibration was obtained.
    pub calibration_method: String,
    /// Ground-plane error of the calibration over a grid of visible road points, metres: median.
    pub calibration_median_error_m: f64,
    /// Same, maximum.
    pub calibration_max_error_m: f64,
    /// MOTA of the tracks against the visible ground-truth boxes.
    pub mota: f64,
    /// IDF1.
    pub idf1: f64,
    /// Identity switches.
    pub id_switches: u64,
    /// Identity switches per class of the ground-truth object (the tracker's switches scored
    /// against the objects of one class at a time), for the classes the scene has.
    pub id_switches_by_class: BTreeMap<String, u64>,
    /// Speed samples compared (vehicles moving > 10 km/h with a reported speed).
    pub speed_samples: usize,
    /// Share of the frames of tracked vehicles moving > 10 km/h that had a speed (the rest
    /// were too young or too far for the speed's uncertainty bar).
    pub speed_coverage: f64,
    /// Mean absolute speed error, km/h.
    pub speed_mae_kmh: f64,
    /// 95th percentile of the absolute speed error, km/h.
    pub speed_p95_kmh: f64,
    /// Median absolute heading error of moving vehicles, degrees.
    pub heading_median_deg: f64,
    /// Median BEV position error, metres.
    pub position_median_m: f64,
    /// Intersection over union of the road region grown from the trajectories with the scene's
    /// true carriageway (NaN when no road mask was grown).
    pub road_iou: f64,
    /// Parked episodes against the scene's parked vehicles (those in view and at rest long
    /// enough within the clip to be detectable).
    pub parked: EventScore,
    /// Speeding episodes against the scene's speeding runs.
    pub speeding: EventScore,
    /// Collision-risk episodes against the scene's pedestrian–vehicle close encounters.
    pub collision_risk: EventScore,
    /// Road users counted over each carriageway's cross-section per direction (from the run's
    /// `counts.csv`) against the scripted crossings in view; empty without an output folder.
    pub counts: Vec<LineCount>,
    /// Every scored sample of a vehicle moving faster than 10 km/h, for diagnostics (which
    /// vehicles, where); not in the JSON output.
    #[serde(skip)]
    pub samples: Vec<SpeedSample>,
}

/// One frame of one tracked vehicle against its ground-truth object.
#[derive(Debug, Clone, PartialEq)]
pub struct SpeedSample {
    /// The frame.
    pub frame: u64,
    /// Our track.
    pub track_id: u64,
    /// The ground-truth object the track's box shows (IoU ≥ 0.5).
    pub truth_id: u64,
    /// The object's true class.
    pub class: RoadUserClass,
    /// Its true speed, km/h.
    pub truth_kmh: f64,
    /// Our speed, km/h (`None` while the speed filter warms up).
    pub estimate_kmh: Option<f64>,
    /// Its one-sigma uncertainty, km/h.
    pub sigma_kmh: Option<f64>,
    /// Frames since the track's first state.
    pub track_age_frames: u64,
    /// Our heading minus the true one, degrees in (−180, 180] (`None` before a heading).
    pub heading_error_deg: Option<f64>,
    /// The object's true ground position, BEV metres.
    pub truth_position_m: [f64; 2],
    /// Distance of our position from the true one, metres.
    pub position_error_m: f64,
    /// Our state was predicted (no detection this frame).
    pub predicted: bool,
}

/// One counting line and direction of the demo: what `counts.csv` says against the script.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LineCount {
    /// The line.
    pub line: String,
    /// The direction.
    pub direction: String,
    /// Counted (sum of the all-classes rows of `counts.csv`).
    pub counted: u64,
    /// Scripted crossings with the road user in view.
    pub truth: u64,
}

/// Demo counting intervals, seconds (the clips last a minute or two).
const DEMO_INTERVAL_S: f64 = 30.0;

/// The cross-section of every carriageway and a zone before and after it, in BEV metres.
fn demo_counting_plan(
    sim: &Simulation,
) -> Result<crate::counting::CountingPlan, traffic_bev::BevError> {
    use traffic_bev::counting::{CountingLine, LaneShape, Zone};
    let mut lines = Vec::new();
    let mut zones = Vec::new();
    // A junction's arms give its turning movements; elsewhere the stretches either side of
    // each cross-section.
    let arms = sim.junction_arms();
    for (name, ring) in &arms {
        zones.push(Zone::new(name.clone(), ring.clone())?);
    }
    for section in sim.cross_sections() {
        let mut line = CountingLine::new(section.name.clone(), section.points.to_vec())?
            .directions(section.directions[0].clone(), section.directions[1].clone());
        for (id, pts) in &section.lanes {
            line = line.lane(id.clone(), LaneShape::Line(pts.to_vec()))?;
        }
        lines.push(line);
        if arms.is_empty() {
            for (name, ring) in section.zones {
                zones.push(Zone::new(name, ring)?);
            }
        }
    }
    Ok(crate::counting::CountingPlan {
        space: crate::counting::CountSpace::Metres,
        lines,
        zones,
        georeference: None,
        metres_per_pixel: sim.metres_per_pixel(),
    })
}

/// Sums the all-classes rows of a `counts.csv` per line and direction, against the script.
fn score_counts(sim: &Simulation, counts_csv: &std::path::Path, frames: u64) -> Vec<LineCount> {
    let text = std::fs::read_to_string(counts_csv).unwrap_or_default();
    let mut counted: BTreeMap<(String, String), u64> = BTreeMap::new();
    for row in text.lines().skip(1) {
        let f: Vec<&str> = row.split(',').collect();
        if f.len() > 8 && f[7] == "all" {
            *counted
                .entry((f[4].to_owned(), f[6].to_owned()))
                .or_default() += f[8].parse::<u64>().unwrap_or(0);
        }
    }
    let end_s = frames as f64 / sim.fps();
    let mut out = Vec::new();
    for section in sim.cross_sections() {
        let truth = sim.truth_crossings(&section.points).unwrap_or_default();
        for (k, direction) in section.directions.iter().enumerate() {
            let n = truth
                .iter()
                .filter(|t| t.in_view && t.forward == (k == 0) && t.time_s < end_s)
                .count() as u64;
            out.push(LineCount {
                line: section.name.clone(),
                direction: direction.clone(),
                counted: counted
                    .get(&(section.name.clone(), direction.clone()))
                    .copied()
                    .unwrap_or(0),
                truth: n,
            });
        }
    }
    out
}

/// Precision and recall of one traffic state's episodes against the scene's scripted ones: an
/// episode matches when the ground-truth road user its track showed during it (the majority of
/// the episode's frames) is the scripted one and the two overlap in time (±1 s).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct EventScore {
    /// Our episodes (entered … left, or still open at the end).
    pub ours: usize,
    /// Scripted episodes.
    pub truth: usize,
    /// Our episodes that match a scripted one / ours (1 when we have none).
    pub precision: f64,
    /// Scripted episodes matched by one of ours / scripted (1 when there are none).
    pub recall: f64,
    /// Our episodes that match a scripted one.
    pub ours_matched: usize,
    /// Scripted episodes matched by one of ours.
    pub truth_matched: usize,
}

/// Errors of the demo.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DemoError {
    /// The simulator refused the scene.
    #[error("demo scene: {0}")]
    Scene(#[from] traffic_sim::SimError),
    /// The class sizes of the scene are not valid size priors.
    #[error("demo scene: {0}")]
    SizePriors(#[source] traffic_bev::BevError),
    /// The calibration could not be made.
    #[error("demo calibration: {0}")]
    Calibration(#[from] traffic_calib::CalibError),
    /// The scene's exact mapping could not be set up.
    #[error("demo calibration: {0}")]
    ExactMapping(#[from] traffic_bev::BevError),
    /// The pipeline failed.
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    /// The run ended without the demo's measurements (it stopped before its last frame).
    #[error("demo: the run ended without measurements against the ground truth")]
    NotMeasured,
}

/// The simulated camera: each frame carries its exact ground truth ([`FrameTruth`]).
struct SimSource {
    sim: Arc<Simulation>,
    info: VideoInfo,
    next: u64,
    end: u64,
    /// The empty scene every frame carries when frames are not rendered.
    unrendered: Option<Arc<image::RgbImage>>,
}

impl FrameSource for SimSource {
    fn info(&self) -> &VideoInfo {
        &self.info
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, VideoError> {
        if self.next >= self.end {
            return Ok(None);
        }
        let i = self.next;
        self.next += 1;
        let unreadable = |e: traffic_sim::SimError| VideoError::Unreadable {
            input: self.name(),
            reason: e.to_string(),
        };
        let (image, truth) = match &self.unrendered {
            Some(empty) => (Arc::clone(empty), self.sim.truth(i).map_err(unreadable)?),
            None => {
                let f = self.sim.frame(i).map_err(unreadable)?;
                (Arc::new(f.camera_image), f.truth)
            }
        };
        Ok(Some(
            Frame::new(i, truth.time_s, image).with_ground_truth(Arc::new(truth)),
        ))
    }

    fn name(&self) -> String {
        format!("simulated scene {}", self.sim.config().name)
    }
}

#[derive(Default)]
struct Errors {
    speed_abs_kmh: Vec<f64>,
    heading_abs_deg: Vec<f64>,
    position_m: Vec<f64>,
    /// Track id → truth id → frames matched.
    votes: HashMap<u64, HashMap<u64, u32>>,
    /// Track id → (frame, truth id) of every frame it matched a truth object, in order.
    matched: HashMap<u64, Vec<(u64, u64)>>,
    samples: Vec<SpeedSample>,
    /// Track id → the frame of its first state.
    first_frame: HashMap<u64, u64>,
    events: Vec<TrafficEvent>,
}

/// The demo's evaluation as a sink: each frame's tracks and states against the ground truth the
/// frame carries; at the end the measurements go to the demo (and their lines to the report).
struct Scoring {
    accumulator: MotAccumulator,
    /// One accumulator per class of the truth objects (every track a hypothesis), for the
    /// identity switches by class.
    by_class: BTreeMap<RoadUserClass, MotAccumulator>,
    errors: Errors,
    scene_events: SceneEvents,
    frames: u64,
    fps: f64,
    parked_after_s: f64,
    /// The scene's lines for the report, before the measured ones.
    scene_lines: Vec<(String, String)>,
    measured: Sender<Measured>,
}

impl Scoring {
    fn new(
        scene_events: SceneEvents,
        frames: u64,
        fps: f64,
        parked_after_s: f64,
        scene_lines: Vec<(String, String)>,
    ) -> (Self, Receiver<Measured>) {
        let (measured, rx) = channel();
        let scoring = Self {
            accumulator: MotAccumulator::new(),
            by_class: BTreeMap::new(),
            errors: Errors::default(),
            scene_events,
            frames,
            fps,
            parked_after_s,
            scene_lines,
            measured,
        };
        (scoring, rx)
    }
}

impl Sink for Scoring {
    fn frame(&mut self, a: &FrameAnalysis) -> Result<(), PipelineError> {
        let Some(truth) = a.frame.ground_truth_as::<FrameTruth>() else {
            return Ok(());
        };
        let objects: Vec<(i64, BBox)> = truth
            .objects
            .iter()
            .filter(|o| visible(o))
            .map(|o| (o.id as i64, o.bbox))
            .collect();
        let hyps: Vec<(i64, BBox)> = a.tracks.iter().map(|t| (t.id as i64, t.bbox)).collect();
        self.accumulator.update(&objects, &hyps);
        for o in &truth.objects {
            self.by_class.entry(o.class).or_default();
        }
        for (class, acc) in &mut self.by_class {
            let of_class: Vec<(i64, BBox)> = truth
                .objects
                .iter()
                .filter(|o| o.class == *class && visible(o))
                .map(|o| (o.id as i64, o.bbox))
                .collect();
            acc.update(&of_class, &hyps);
        }
        let err = &mut self.errors;
        err.events.extend(a.events.iter().cloned());
        for s in &a.states {
            let age = a.frame.index - *err.first_frame.entry(s.id).or_insert(a.frame.index);
            let Some(track) = a.tracks.iter().find(|t| t.id == s.id) else {
                continue;
            };
            // The ground-truth object this track covers: best IoU, at least 0.5.
            let best = truth
                .objects
                .iter()
                .filter(|o| visible(o))
                .map(|o| (o, o.bbox.iou(&track.bbox)))
                .filter(|(_, iou)| *iou >= 0.5)
                .max_by(|a, b| a.1.total_cmp(&b.1));
            let Some((o, _)) = best else { continue };
            *err.votes.entry(s.id).or_default().entry(o.id).or_default() += 1;
            err.matched
                .entry(s.id)
                .or_default()
                .push((a.frame.index, o.id));
            let dx = s.position_m[0] - o.position_m[0];
            let dy = s.position_m[1] - o.position_m[1];
            err.position_m.push((dx * dx + dy * dy).sqrt());
            let true_kmh = o.speed_mps * 3.6;
            if o.class.is_vehicle() && true_kmh > 10.0 {
                let heading_error_deg = s
                    .heading_deg
                    .map(|hd| (hd - o.heading_deg + 540.0).rem_euclid(360.0) - 180.0);
                if let Some(v) = s.speed {
                    err.speed_abs_kmh.push((v.kmh() - true_kmh).abs());
                }
                if let Some(d) = heading_error_deg {
                    err.heading_abs_deg.push(d.abs());
                }
                err.samples.push(SpeedSample {
                    frame: a.frame.index,
                    track_id: s.id,
                    truth_id: o.id,
                    class: o.class,
                    truth_kmh: true_kmh,
                    estimate_kmh: s.speed.map(|v| v.kmh()),
                    sigma_kmh: s.speed.map(|v| v.sigma_kmh()),
                    track_age_frames: age,
                    heading_error_deg,
                    truth_position_m: o.position_m,
                    position_error_m: (dx * dx + dy * dy).sqrt(),
                    predicted: s.predicted,
                });
            }
        }
        Ok(())
    }

    fn finish(&mut self, _run: &RunArtifacts) -> Result<SinkOutput, PipelineError> {
        let m = measure(
            &self.accumulator,
            &self.by_class,
            &self.errors,
            &self.scene_events,
            self.frames,
            self.fps,
            self.parked_after_s,
        );
        let mut out = SinkOutput::default();
        for (k, v) in self.scene_lines.drain(..) {
            out = out.summary_line(k, v);
        }
        out = out
            .summary_line(
                "tracking vs truth",
                format!(
                    "MOTA {:.3}, IDF1 {:.3}, {} identity switches",
                    m.mota, m.idf1, m.id_switches
                ),
            )
            .summary_line(
                "speed error vs truth",
                format!(
                    "{} samples: mean {:.2} km/h, 95th percentile {:.2} km/h",
                    m.speed_samples, m.speed_mae_kmh, m.speed_p95_kmh
                ),
            )
            .summary_line(
                "heading / position error vs truth",
                format!(
                    "median {:.1}° / median {:.2} m",
                    m.heading_median_deg, m.position_median_m
                ),
            );
        for (name, e) in [
            ("parked", m.parked),
            ("speeding", m.speeding),
            ("collision risk", m.collision_risk),
        ] {
            out = out.summary_line(
                format!("{name} episodes vs scripted"),
                format!(
                    "{} vs {}: precision {:.2}, recall {:.2}",
                    e.ours, e.truth, e.precision, e.recall
                ),
            );
        }
        // The demo may have stopped listening (it failed); the report still gets the lines.
        let _ = self.measured.send(m);
        Ok(out)
    }
}

/// Episodes (state, track id, first frame, last frame) from a stream of events; those still
/// open end at `last_frame`.
fn episodes(events: &[TrafficEvent], last_frame: u64) -> Vec<(TrafficState, u64, u64, u64)> {
    traffic_bev::episodes(events)
        .into_iter()
        .map(|e| {
            (
                e.state,
                e.id,
                e.start_frame,
                e.end_frame.unwrap_or(last_frame),
            )
        })
        .collect()
}

/// `identity(track, first, last)`: the truth object a track showed over those frames.
fn score_events(
    ours: &[(TrafficState, u64, u64, u64)],
    truth: &[(u64, u64, u64)],
    state: TrafficState,
    identity: &dyn Fn(u64, u64, u64) -> Option<u64>,
    tolerance_frames: u64,
) -> EventScore {
    let mine: Vec<(TrafficState, u64, u64, u64, Option<u64>)> = ours
        .iter()
        .filter(|e| e.0 == state)
        .map(|&(st, id, a, z)| (st, id, a, z, identity(id, a, z)))
        .collect();
    let overlaps = |a: (u64, u64), b: (u64, u64)| {
        a.0 <= b.1 + tolerance_frames && b.0 <= a.1 + tolerance_frames
    };
    let matches = |m: &(TrafficState, u64, u64, u64, Option<u64>), t: &(u64, u64, u64)| {
        m.4 == Some(t.0) && overlaps((m.2, m.3), (t.1, t.2))
    };
    let tp_ours = mine
        .iter()
        .filter(|m| truth.iter().any(|t| matches(m, t)))
        .count();
    let tp_truth = truth
        .iter()
        .filter(|t| mine.iter().any(|m| matches(m, t)))
        .count();
    EventScore {
        ours: mine.len(),
        truth: truth.len(),
        ours_matched: tp_ours,
        truth_matched: tp_truth,
        precision: if mine.is_empty() {
            1.0
        } else {
            tp_ours as f64 / mine.len() as f64
        },
        recall: if truth.is_empty() {
            1.0
        } else {
            tp_truth as f64 / truth.len() as f64
        },
    }
}

fn percentile(values: &mut [f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let i = ((values.len() - 1) as f64 * q).round() as usize;
    values[i.min(values.len() - 1)]
}

fn mean(values: &[f64]) -> f64 {
    if values.is_empty() {
        f64::NAN
    } else {
        values.iter().sum::<f64>() / values.len() as f64
    }
}

/// Ground-truth objects a tracker can be asked to find: mostly visible and not tiny.
fn visible(o: &traffic_sim::ObjectTruth) -> bool {
    o.occlusion < 0.5 && o.truncation < 0.5 && o.bbox.height() >= 8.0 && o.bbox.width() >= 4.0
}

/// Ground points along the scene's roads, metres, with `stations` points per line spread evenly
/// over the part of the line the camera sees: for each road its two kerbs and its centre line.
/// `pixel` maps a ground point to the camera pixel that sees it (None: not in view).
fn road_ground_points(
    sim: &Simulation,
    offsets_per_side: usize,
    step_m: f64,
    stations: Option<usize>,
    pixel: &dyn Fn(Point2<f64>) -> Option<Point2<f64>>,
) -> Vec<(Point2<f64>, Point2<f64>)> {
    let mut out = Vec::new();
    for road in &sim.config().roads {
        let (fwd, bwd) = (road.half_width_forward_m(), road.half_width_backward_m());
        let n = offsets_per_side.max(1);
        // Offsets across the road: n steps from the backward kerb to the centre line, n from
        // there to the forward kerb (1 per side: kerbs and centre line).
        let offsets: Vec<f64> = (0..=2 * n)
            .map(|k| {
                if k <= n {
                    -bwd * (1.0 - k as f64 / n as f64)
                } else {
                    fwd * ((k - n) as f64 / n as f64)
                }
            })
            .collect();
        for off in offsets {
            let mut seen = Vec::new();
            for pair in road.centreline_m.windows(2) {
                let (a, b) = (pair[0], pair[1]);
                let len = (b[0] - a[0]).hypot(b[1] - a[1]);
                if len <= 0.0 {
                    continue;
                }
                // Unit direction and the normal towards the forward lanes (right of travel,
                // satellite y down).
                let (u, nv) = (
                    [(b[0] - a[0]) / len, (b[1] - a[1]) / len],
                    [-(b[1] - a[1]) / len, (b[0] - a[0]) / len],
                );
                let mut t = 0.0;
                while t < len {
                    let m =
                        Point2::new(a[0] + u[0] * t + nv[0] * off, a[1] + u[1] * t + nv[1] * off);
                    if let Some(c) = pixel(m) {
                        seen.push((m, c));
                    }
                    t += step_m;
                }
            }
            match stations {
                None => out.extend(seen),
                Some(k) if seen.len() >= 2 && k >= 2 => {
                    for i in 0..k {
                        out.push(seen[i * (seen.len() - 1) / (k - 1)]);
                    }
                }
                Some(_) => out.extend(seen.first().copied()),
            }
        }
    }
    out
}

/// The camera pixel where the scene's exact camera sees ground point `m` (metres), if it lies in
/// the image at least `margin` (fraction of the size) from its border.
fn exact_pixel(
    sim: &Simulation,
    exact: &traffic_bev::BevMapper,
    m: Point2<f64>,
    margin: f64,
) -> Option<Point2<f64>> {
    let [w, h] = sim.camera_size();
    let (w, h) = (f64::from(w), f64::from(h));
    let c = exact.metres_to_camera(m).ok()?;
    let inside = c.x >= margin * w
        && c.x <= (1.0 - margin) * w
        && c.y >= margin * h
        && c.y <= (1.0 - margin) * h;
    // Points behind the camera also have an image under G⁻¹: keep only those that map back.
    let back = exact.camera_to_metres(c).ok()?;
    (inside && (back - m).norm() < 1e-6).then_some(c)
}

fn exact_mapper(sim: &Simulation) -> Result<traffic_bev::BevMapper, DemoError> {
    traffic_bev::BevMapper::new(
        sim.camera_to_satellite(),
        sim.distortion(),
        sim.metres_per_pixel(),
    )
    .map_err(DemoError::ExactMapping)
}

/// Hand-picked calibration as a person would make it for speed measurement: road-marking points
/// (both kerbs and the centre line of each road, 5 stations each) spread over the whole visible
/// length of the road, so that the homography interpolates wherever vehicles are measured instead
/// of extrapolating from a patch of the near field; each clicked with up to ±`noise_px` pixels
/// of error (uniform) in the camera image and in the satellite image; fitted by DLT + LM.
///
/// Returns the calibration and the clicked pairs (for the calibration overlay).
///
/// # Errors
/// [`DemoError::Calibration`] when the simulator's mapping or the fit fails.
pub fn hand_calibration(
    sim: &Simulation,
    noise_px: f64,
    seed: u64,
) -> Result<(Calibration, Vec<PointMatch>), DemoError> {
    use rand::{Rng, SeedableRng};
    let [w, h] = sim.camera_size();
    let distortion = sim.distortion();
    let sat = sim.satellite_image();
    let iota = sim.metres_per_pixel();
    let exact = exact_mapper(sim)?;
    let clicks = road_ground_points(sim, 1, 0.5, Some(5), &|m| exact_pixel(sim, &exact, m, 0.04));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let mut camera_px = Vec::new();
    let mut satellite_px = Vec::new();
    for (ground_m, observed) in clicks {
        let n = |rng: &mut rand_chacha::ChaCha8Rng| (rng.random::<f64>() - 0.5) * 2.0 * noise_px;
        camera_px.push(Point2::new(
            observed.x + n(&mut rng),
            observed.y + n(&mut rng),
        ));
        satellite_px.push(Point2::new(
            ground_m.x / iota + n(&mut rng),
            ground_m.y / iota + n(&mut rng),
        ));
    }
    let fit = ManualCalibration::new([w, h])
        .distortion(distortion)
        .from_pixel_pairs(
            &camera_px,
            &satellite_px,
            [sat.width(), sat.height()],
            Scale::MetresPerPixel(sim.metres_per_pixel()),
        )?;
    // The clicked pairs, for the calibration overlay.
    let pairs = camera_px
        .iter()
        .zip(&satellite_px)
        .map(|(&camera, &satellite)| {
            let camera_undistorted = distortion.undistort(camera);
            let error_px = fit
                .calibration
                .camera_to_satellite
                .apply(camera_undistorted)
                .map_or(f64::NAN, |p| (p - satellite).norm());
            PointMatch {
                camera,
                camera_undistorted,
                satellite,
                error_px,
                descriptor_distance: 0.0,
                inlier: true,
            }
        })
        .collect();
    Ok((fit.calibration, pairs))
}

/// Ground-plane error of `cal` against the simulator's exact mapping over the visible
/// carriageway (every road, about 1 m apart across and along, where the camera sees it), metres:
/// (median, max). This is where road users are measured, far field included.
fn calibration_error_m(sim: &Simulation, cal: &Calibration) -> (f64, f64) {
    let Ok(exact) = exact_mapper(sim) else {
        return (f64::NAN, f64::NAN);
    };
    let offsets = sim
        .config()
        .roads
        .iter()
        .map(|r| {
            r.half_width_forward_m()
                .max(r.half_width_backward_m())
                .ceil() as usize
        })
        .max()
        .unwrap_or(1);
    let points = road_ground_points(sim, offsets, 1.0, None, &|m| {
        exact_pixel(sim, &exact, m, 0.0)
    });
    let mut errors: Vec<f64> = points
        .iter()
        .filter_map(|&(m, c)| cal.camera_to_metres(c).ok().map(|e| (e - m).norm()))
        .collect();
    let max = errors.iter().copied().fold(f64::NAN, f64::max);
    (percentile(&mut errors, 0.5), max)
}

/// The class-size table of the scene: every simulated road user of a class has its class's size,
/// so this is the table a deployment would configure for its local fleet (traffic-bev's default
/// European table differs, e.g. a single-unit truck 8.0 × 2.5 × 3.3 m instead of the scene's
/// 8.5 × 2.5 × 3.4 m, and the 3D box reading moves the centre with such an error).
fn scene_size_priors() -> Result<traffic_bev::SizePriors, DemoError> {
    traffic_detect::RoadUserClass::ALL
        .iter()
        .try_fold(traffic_bev::SizePriors::default(), |p, &c| {
            let [l, w, h] = traffic_sim::class_dimensions_m(c);
            p.with(c, traffic_bev::ClassSize::new(l, w, h))
        })
        .map_err(DemoError::SizePriors)
}

/// The BEV states of a scene's script: its speed limit and close-encounter distance.
fn scene_state_config(events: &SceneEvents, parked_after_s: f64) -> StateConfig {
    StateConfig {
        speed_limit_mps: events.speed_limit_mps,
        collision_distance_m: events.close_encounter_m,
        collision_exit_distance_m: events.close_encounter_m + 0.5,
        parked_after_s,
        ..StateConfig::default()
    }
}

/// The demo's detector: the simulator's truth of each frame, with the options' noise.
fn simulated_detector(
    options: &DemoOptions,
    w: u32,
    h: u32,
) -> Box<dyn crate::pipeline::FrameDetector> {
    let mut sim_detector = SimulatedDetector::builder()
        .miss_rate(options.miss_rate)
        .jitter_px(options.jitter_px)
        .class_confusion(options.class_confusion)
        .false_positives_per_frame(options.false_positives_per_frame)
        .image_size(w, h)
        .seed(options.seed)
        .build();
    Box::new(FnDetector::new(
        "simulated detector",
        move |frame: &Frame| {
            let truth = frame.ground_truth_as::<FrameTruth>().ok_or_else(|| {
                DetectorError::other(format!("frame {} has no ground truth", frame.index))
            })?;
            Ok(sim_detector.detect(truth))
        },
    ))
}

/// Runs the demo and measures it against the ground truth.
pub fn run_demo(options: &DemoOptions, stop: Arc<AtomicBool>) -> Result<DemoReport, DemoError> {
    let mut config = options.scene.config();
    if let Some(size) = options.image_size {
        config.camera.image_size = size;
    }
    let sim = Arc::new(Simulation::new(config, options.seed)?);
    let [w, h] = sim.camera_size();
    let frames = options
        .frames
        .unwrap_or_else(|| sim.frame_count())
        .min(sim.frame_count());
    let (calibration, pairs) =
        hand_calibration(&sim, options.calibration_point_noise_px, options.seed)?;
    let overlay = calibration_overlay(
        sim.background_image(),
        sim.satellite_image(),
        &calibration,
        &pairs,
    );
    let scene_events = sim.events().clone();
    let states = scene_state_config(&scene_events, options.parked_after_s);
    let (cal_median, cal_max) = calibration_error_m(&sim, &calibration);

    let source = SimSource {
        sim: Arc::clone(&sim),
        info: VideoInfo {
            width: w,
            height: h,
            fps: sim.fps(),
            frame_count: Some(frames),
            duration_s: Some(frames as f64 / sim.fps()),
        },
        next: 0,
        end: frames,
        unrendered: (!options.render && !options.videos)
            .then(|| Arc::new(sim.background_image().clone())),
    };
    let detector = simulated_detector(options, w, h);

    let (fps, parked_after_s) = (sim.fps(), options.parked_after_s);
    let (scoring, measured) = Scoring::new(
        scene_events.clone(),
        frames,
        fps,
        parked_after_s,
        vec![
            ("scene".into(), sim.config().name.clone()),
            ("seed".into(), options.seed.to_string()),
            (
                "class sizes (3D boxes)".into(),
                "the scene's (one size per class)".into(),
            ),
            (
                "calibration ground error vs truth (m)".into(),
                format!("median {cal_median:.3}, max {cal_max:.3}"),
            ),
            (
                "parked after (s)".into(),
                format!("{parked_after_s} (a short clip; real runs default to 60)"),
            ),
        ],
    );
    let mut builder = Pipeline::builder(Box::new(source), detector)
        .calibration(calibration.clone())
        .satellite(sim.satellite_image().clone())
        .states(states)
        .size_priors(scene_size_priors()?)
        .calibration_overlay(overlay)
        .videos(options.videos)
        .progress(options.progress)
        .detect_every(options.detect_every)
        .stop_flag(stop)
        .sink(Box::new(scoring))
        .title(&format!(
            "Traffic-Net demo: simulated scene {}",
            sim.config().name
        ));
    if let Some(dir) = &options.out_dir {
        builder = builder.output_dir(dir).counting(
            demo_counting_plan(&sim)?,
            traffic_bev::counting::CountingConfig::default().with_interval_s(DEMO_INTERVAL_S),
            crate::counting::Clock::run_start(),
        );
    }
    let outcome = builder.build()?.run_full()?;
    let counts = match &options.out_dir {
        Some(dir) if !outcome.summary.interrupted => {
            score_counts(&sim, &dir.join(crate::counting::CountFiles::COUNTS), frames)
        }
        _ => Vec::new(),
    };
    let run = outcome.summary;
    let road_iou = outcome
        .road_mask
        .as_ref()
        .map_or(f64::NAN, |mask| carriageway_iou(&sim, mask));
    let m = measured.try_recv().map_err(|_| DemoError::NotMeasured)?;
    Ok(DemoReport {
        run,
        calibration_method: format!(
            "manual: road-marking points over the visible road, clicked with up to ±{} px error, DLT + LM",
            options.calibration_point_noise_px
        ),
        calibration_median_error_m: cal_median,
        calibration_max_error_m: cal_max,
        mota: m.mota,
        idf1: m.idf1,
        id_switches: m.id_switches,
        id_switches_by_class: m.id_switches_by_class,
        speed_coverage: m.speed_samples as f64 / m.samples.len().max(1) as f64,
        samples: m.samples,
        speed_samples: m.speed_samples,
        speed_mae_kmh: m.speed_mae_kmh,
        speed_p95_kmh: m.speed_p95_kmh,
        heading_median_deg: m.heading_median_deg,
        position_median_m: m.position_median_m,
        road_iou,
        parked: m.parked,
        speeding: m.speeding,
        collision_risk: m.collision_risk,
        counts,
    })
}

/// Intersection over union of `mask` with the scene's true carriageway (lanes and parking lanes
/// of every road, from the scene description), on the satellite grid.
fn carriageway_iou(sim: &Simulation, mask: &traffic_bev::RoadMask) -> f64 {
    let (w, h) = mask.dimensions();
    let iota = sim.metres_per_pixel();
    // Per road segment: start, unit direction, length, half widths (forward = right of travel
    // with y down, backward = left).
    let mut segments = Vec::new();
    for road in &sim.config().roads {
        for pair in road.centreline_m.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            let len = (b[0] - a[0]).hypot(b[1] - a[1]);
            if len > 0.0 {
                let u = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
                segments.push((
                    a,
                    u,
                    len,
                    road.half_width_forward_m(),
                    road.half_width_backward_m(),
                ));
            }
        }
    }
    let (mut inter, mut union) = (0u64, 0u64);
    for y in 0..h {
        for x in 0..w {
            let p = [(f64::from(x) + 0.5) * iota, (f64::from(y) + 0.5) * iota];
            let truth = segments.iter().any(|&(a, u, len, fwd, bwd)| {
                let (dx, dy) = (p[0] - a[0], p[1] - a[1]);
                let along = dx * u[0] + dy * u[1];
                let side = u[0] * dy - u[1] * dx;
                (0.0..=len).contains(&along) && side <= fwd && -side <= bwd
            });
            let ours = mask.is_road_px(x, y);
            inter += u64::from(truth && ours);
            union += u64::from(truth || ours);
        }
    }
    if union == 0 {
        f64::NAN
    } else {
        inter as f64 / union as f64
    }
}

/// The demo's numbers against the ground truth.
struct Measured {
    mota: f64,
    idf1: f64,
    id_switches: u64,
    id_switches_by_class: BTreeMap<String, u64>,
    samples: Vec<SpeedSample>,
    speed_samples: usize,
    speed_mae_kmh: f64,
    speed_p95_kmh: f64,
    heading_median_deg: f64,
    position_median_m: f64,
    parked: EventScore,
    speeding: EventScore,
    collision_risk: EventScore,
}

fn measure(
    acc: &MotAccumulator,
    by_class: &BTreeMap<RoadUserClass, MotAccumulator>,
    err: &Errors,
    scene_events: &SceneEvents,
    frames: u64,
    fps: f64,
    parked_after_s: f64,
) -> Measured {
    let m = acc.metrics();
    // Episodes against the scripted events; a track is the truth object it matched most often.
    let identity: HashMap<u64, u64> = err
        .votes
        .iter()
        .filter_map(|(&id, v)| {
            v.iter()
                .max_by_key(|&(&t, &n)| (n, std::cmp::Reverse(t)))
                .map(|(&t, _)| (id, t))
        })
        .collect();
    let last_frame = frames.saturating_sub(1);
    let ours = episodes(&err.events, last_frame);
    let tolerance = fps.round() as u64;
    // A vehicle can only be found parked once it has rested `parked_after_s` (plus the speed
    // filter's warm-up, < 1 s) inside the clip.
    let detectable_after = ((parked_after_s + 1.0) * fps).ceil() as u64;
    let parked_truth: Vec<(u64, u64, u64)> = scene_events
        .parked
        .iter()
        .filter(|p| p.in_view && p.since_frame + detectable_after <= last_frame)
        .map(|p| (p.id, p.since_frame, last_frame))
        .collect();
    let speeding_truth: Vec<(u64, u64, u64)> = scene_events
        .speeding
        .iter()
        .filter(|e| e.start_frame <= last_frame)
        .map(|e| (e.id, e.start_frame, e.end_frame))
        .collect();
    let risk_truth: Vec<(u64, u64, u64)> = scene_events
        .close_encounters
        .iter()
        .filter(|e| e.start_frame <= last_frame)
        .map(|e| (e.pedestrian_id, e.start_frame, e.end_frame))
        .collect();
    // An episode is about the truth object its track showed during it (a track that switched
    // pedestrians is an identity switch, scored as one; the episode is still about the one it
    // showed then); the track's overall identity when none of its frames there matched.
    let during = |id: u64, first: u64, last: u64| {
        let mut votes: HashMap<u64, u32> = HashMap::new();
        for &(f, t) in err.matched.get(&id).into_iter().flatten() {
            if (first..=last).contains(&f) {
                *votes.entry(t).or_default() += 1;
            }
        }
        votes
            .into_iter()
            .max_by_key(|&(t, n)| (n, std::cmp::Reverse(t)))
            .map(|(t, _)| t)
            .or_else(|| identity.get(&id).copied())
    };
    let score =
        |truth: &[(u64, u64, u64)], state| score_events(&ours, truth, state, &during, tolerance);
    Measured {
        mota: m.mota,
        idf1: m.idf1,
        id_switches: m.num_switches,
        id_switches_by_class: by_class
            .iter()
            .map(|(c, a)| (c.name().to_owned(), a.metrics().num_switches))
            .collect(),
        samples: err.samples.clone(),
        speed_samples: err.speed_abs_kmh.len(),
        speed_mae_kmh: mean(&err.speed_abs_kmh),
        speed_p95_kmh: percentile(&mut err.speed_abs_kmh.clone(), 0.95),
        heading_median_deg: percentile(&mut err.heading_abs_deg.clone(), 0.5),
        position_median_m: percentile(&mut err.position_m.clone(), 0.5),
        parked: score(&parked_truth, TrafficState::Parked),
        speeding: score(&speeding_truth, TrafficState::Speeding),
        collision_risk: score(&risk_truth, TrafficState::CollisionRisk),
    }
}

/// A demo scene as a live camera, for `traffic-net serve --demo-scene`: the clip replayed
/// without end (frame numbers and times go on across the repeats, so the tracker and the
/// counters see time move forward), the simulated detector, the hand-picked calibration, the
/// satellite image, the scene's states, class sizes and counting lines.
pub struct LiveDemo {
    /// The endless simulated camera.
    pub source: Box<dyn FrameSource>,
    /// The simulated detector.
    pub detector: Box<dyn crate::pipeline::FrameDetector>,
    /// The hand-picked calibration.
    pub calibration: Calibration,
    /// The satellite image of the calibration.
    pub satellite: image::RgbImage,
    /// The scene's speed limit and encounter distance; parked after `parked_after_s`.
    pub states: StateConfig,
    /// The scene's class sizes.
    pub size_priors: traffic_bev::SizePriors,
    /// A counting line over each carriageway's cross-section, with zones either side.
    pub counting_plan: crate::counting::CountingPlan,
    /// The scene's name.
    pub name: String,
}

/// Builds the [`LiveDemo`] of `scene` (seed, camera size, detector settings and, with
/// neither `render` nor `videos`, frames that show the empty scene, from `options`; its
/// frames, output folder and progress are not used).
///
/// # Errors
/// [`DemoError`] when the scene, its calibration or its counting lines cannot be made.
pub fn live_demo(options: &DemoOptions) -> Result<LiveDemo, DemoError> {
    let mut config = options.scene.config();
    if let Some(size) = options.image_size {
        config.camera.image_size = size;
    }
    let sim = Arc::new(Simulation::new(config, options.seed)?);
    let [w, h] = sim.camera_size();
    let (calibration, _) =
        hand_calibration(&sim, options.calibration_point_noise_px, options.seed)?;
    let scene_events = sim.events().clone();
    let states = scene_state_config(&scene_events, options.parked_after_s);
    let detector = simulated_detector(options, w, h);
    let source = LoopingSimSource {
        info: VideoInfo {
            width: w,
            height: h,
            fps: sim.fps(),
            frame_count: None,
            duration_s: None,
        },
        clip_frames: sim.frame_count().max(1),
        sim: Arc::clone(&sim),
        next: 0,
        unrendered: (!options.render && !options.videos)
            .then(|| Arc::new(sim.background_image().clone())),
    };
    Ok(LiveDemo {
        source: Box::new(source),
        detector,
        calibration,
        satellite: sim.satellite_image().clone(),
        states,
        size_priors: scene_size_priors()?,
        counting_plan: demo_counting_plan(&sim)?,
        name: sim.config().name.clone(),
    })
}

/// The simulated camera of [`live_demo`]: the clip over and over.
struct LoopingSimSource {
    sim: Arc<Simulation>,
    info: VideoInfo,
    clip_frames: u64,
    next: u64,
    /// Without rendering: the empty scene, shown for every frame.
    unrendered: Option<Arc<image::RgbImage>>,
}

impl FrameSource for LoopingSimSource {
    fn info(&self) -> &VideoInfo {
        &self.info
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, VideoError> {
        let i = self.next;
        self.next += 1;
        let unreadable = |e: traffic_sim::SimError| VideoError::Unreadable {
            input: self.name(),
            reason: e.to_string(),
        };
        let (image, truth) = match &self.unrendered {
            Some(empty) => (
                Arc::clone(empty),
                self.sim.truth(i % self.clip_frames).map_err(unreadable)?,
            ),
            None => {
                let f = self.sim.frame(i % self.clip_frames).map_err(unreadable)?;
                (Arc::new(f.camera_image), f.truth)
            }
        };
        Ok(Some(
            Frame::new(i, i as f64 / self.info.fps, image).with_ground_truth(Arc::new(truth)),
        ))
    }

    fn name(&self) -> String {
        format!("simulated scene {} (looped)", self.sim.config().name)
    }
}
