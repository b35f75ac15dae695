//! Counting on traffic-sim scenes against the scripted truth: every crossing of each
//! carriageway's cross-section counted once, in the right direction, lane and class, through
//! the whole chain (simulated detector → tracker → BEV).
//!
//! `counting_spread` (ignored; `cargo test -p traffic-bev --test counting_sim -- --ignored
//! --nocapture counting_spread`) measures the spread over presets, seeds and detector noise,
//! next to a peer-style rule on the same tracks: supervision's `LineZone` (count a track each
//! time all four corners of its box move from one side of the line drawn in the camera image to
//! the other), as `corners` (boxes must lie between the perpendiculars through the line's ends,
//! as supervision checks since 0.20) and `corners∞` (an endless line, as earlier versions or a
//! line drawn past the kerbs). Both are scored as the counter is: each truth crossing the camera
//! saw matches the nearest unused count within 1 s and 3 m (the peer's time is the frame its box
//! changed side, its point the box's ground point brought to the line). A third rule, `pixels`,
//! is the same counter run in camera pixels as a user without a calibration would (traffic-net's
//! camera-pixel counting: each confirmed track's box bottom centre, no speeds or lengths,
//! [`CountingConfig::camera_pixels`]), over the line and lanes drawn in the camera image (the
//! BEV lines densified and mapped through the exact calibration: a polyline, as the lens bends
//! them); its crossing points are brought back to BEV metres through the exact calibration for
//! the matching. `COUNTING_PRESET=name` runs one preset, `COUNTING_NOTES=1` prints what went
//! wrong.

use traffic_bev::BevMapper;
use traffic_bev::counting::{
    CountObservation, Counter, CountingConfig, CountingLine, Journey, LaneShape,
};
use traffic_calib::Point2;
use traffic_detect::{BBox, RoadUserClass};
use traffic_sim::{
    CrossSection, SceneConfig, SimulatedDetector, SimulatedDetectorBuilder, Simulation,
    TruthCrossing,
};
use traffic_testkit::{SimChain, exact_mapper};

type Error = Box<dyn std::error::Error>;

const PRESETS: [&str; 4] = ["urban_straight", "intersection", "curved", "motorway"];

fn counting_line(section: &CrossSection) -> Result<CountingLine, Error> {
    let mut line = CountingLine::new(section.name.clone(), section.points.to_vec())?
        .directions(section.directions[0].clone(), section.directions[1].clone());
    for (id, pts) in &section.lanes {
        line = line.lane(id.clone(), LaneShape::Line(pts.to_vec()))?;
    }
    Ok(line)
}

/// What went wrong on one clip.
#[derive(Debug, Default, Clone, Copy)]
struct Score {
    truth: usize,
    counted: usize,
    missed: usize,
    extra: usize,
    wrong_direction: usize,
    wrong_lane: usize,
    wrong_class: usize,
}

impl Score {
    fn wrong(&self) -> usize {
        self.missed + self.extra + self.wrong_direction + self.wrong_lane + self.wrong_class
    }

    fn add(&mut self, o: &Score) {
        self.truth += o.truth;
        self.counted += o.counted;
        self.missed += o.missed;
        self.extra += o.extra;
        self.wrong_direction += o.wrong_direction;
        self.wrong_lane += o.wrong_lane;
        self.wrong_class += o.wrong_class;
    }

    fn row(&self) -> String {
        format!(
            "{:>5} {:>7} {:>6} {:>5} {:>4} {:>4} {:>5} {:>5}",
            self.truth,
            self.counted,
            self.missed,
            self.extra,
            self.wrong_direction,
            self.wrong_lane,
            self.wrong_class,
            self.wrong()
        )
    }
}

/// One counted crossing, from the counter or from the peer rule.
#[derive(Debug, Clone, Copy)]
struct Counted {
    /// Line index.
    line: usize,
    time_s: f64,
    point: [f64; 2],
    forward: bool,
    lane: Option<usize>,
    class: RoadUserClass,
    /// Journey id (counter) or tracker id (peer).
    id: u64,
    /// Index into the journeys (counter only), for the notes.
    journey: Option<usize>,
}

/// One clip through the chain: the lines, the truth, the counter's journeys and the peer
/// rule's counts.
struct Clip {
    lines: Vec<CountingLine>,
    truth: Vec<Vec<TruthCrossing>>,
    journeys: Vec<Journey>,
    /// The peer rule's counts: with the line's limits (supervision since 0.20) and without
    /// (an endless line, as earlier versions and lines drawn past the kerbs).
    peer: [Vec<Counted>; 2],
    /// The counter's journeys in camera pixels (the `pixels` rule), with their paths and
    /// crossing points brought to BEV metres through the exact calibration.
    pixel_journeys: Vec<Journey>,
}

/// The crossings of `journeys`, one count each.
fn journey_counts(journeys: &[Journey]) -> Vec<Counted> {
    journeys
        .iter()
        .enumerate()
        .flat_map(|(k, j)| {
            j.crossings.iter().map(move |c| Counted {
                line: c.line,
                time_s: c.time_s,
                point: c.point,
                forward: c.forward,
                lane: c.lane,
                class: j.class,
                id: j.id,
                journey: Some(k),
            })
        })
        .collect()
}

impl Clip {
    fn counter_counts(&self) -> Vec<Counted> {
        journey_counts(&self.journeys)
    }

    fn pixel_counts(&self) -> Vec<Counted> {
        journey_counts(&self.pixel_journeys)
    }
}

/// The peer rule (supervision's `LineZone` with its default four corner anchors and
/// `minimum_crossing_threshold` 1): the counting line drawn in the camera image between the
/// projections of its ends; per tracker id, the side all four corners of the box are on (boxes
/// straddling the line, or with a corner beyond the perpendiculars through its ends, change
/// nothing); the first side seen is remembered, each later change of side counts, as often as it
/// happens.
struct PeerLine {
    /// The line in the image, observed pixels.
    a: [f64; 2],
    b: [f64; 2],
    /// The image side (`cross < 0`) that the line's left side (the forward direction's end)
    /// maps to.
    forward_side: bool,
    /// The metric line, for the crossing point.
    metric: [[f64; 2]; 2],
    /// Whether boxes must lie between the perpendiculars through the line's ends (supervision
    /// since 0.20); without, the line is endless (earlier versions).
    limits: bool,
    state: std::collections::HashMap<u64, bool>,
}

fn cross(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}

impl PeerLine {
    fn new(mapper: &BevMapper, metric: [[f64; 2]; 2], limits: bool) -> Result<Self, Error> {
        let cam = |p: [f64; 2]| -> Result<[f64; 2], Error> {
            let q = mapper.metres_to_camera(Point2::new(p[0], p[1]))?;
            Ok([q.x, q.y])
        };
        let [ma, mb] = metric;
        let (a, b) = (cam(ma)?, cam(mb)?);
        // A point 1 m to the metric line's displayed left (y down: cross < 0), mid-line.
        let d = [mb[0] - ma[0], mb[1] - ma[1]];
        let n = d[0].hypot(d[1]);
        let left = [
            0.5 * (ma[0] + mb[0]) + d[1] / n,
            0.5 * (ma[1] + mb[1]) - d[0] / n,
        ];
        let forward_side = cross(a, b, cam(left)?) < 0.0;
        Ok(Self {
            a,
            b,
            forward_side,
            metric,
            limits,
            state: Default::default(),
        })
    }

    /// One tracked box; `Some(forward)` when it counts.
    fn trigger(&mut self, id: u64, bbox: &BBox) -> Option<bool> {
        let anchors = [
            [bbox.x1, bbox.y1],
            [bbox.x2, bbox.y1],
            [bbox.x1, bbox.y2],
            [bbox.x2, bbox.y2],
        ];
        let (a, b) = (self.a, self.b);
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        let u = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
        let perp = [-u[1], u[0]];
        let start_limit = (a, [a[0] + perp[0], a[1] + perp[1]]);
        let end_limit = (b, [b[0] - perp[0], b[1] - perp[1]]);
        let in_limits = anchors.iter().all(|&p| {
            (cross(start_limit.0, start_limit.1, p) > 0.0)
                == (cross(end_limit.0, end_limit.1, p) > 0.0)
        });
        if self.limits && !in_limits {
            return None;
        }
        let triggers: Vec<bool> = anchors.iter().map(|&p| cross(a, b, p) < 0.0).collect();
        let any_left = triggers.iter().any(|&t| t);
        let any_right = triggers.iter().any(|&t| !t);
        if any_left && any_right {
            return None;
        }
        let side = any_left;
        match self.state.insert(id, side) {
            Some(old) if old != side => Some(side == self.forward_side),
            _ => None,
        }
    }

    /// Where a box's ground point lies on the metric line (its nearest point).
    fn point(&self, mapper: &BevMapper, bbox: &BBox) -> Option<[f64; 2]> {
        let g = bbox.ground_point();
        let m = mapper.camera_to_metres(Point2::new(g[0], g[1])).ok()?;
        let [a, b] = self.metric;
        let d = [b[0] - a[0], b[1] - a[1]];
        let t = (((m.x - a[0]) * d[0] + (m.y - a[1]) * d[1]) / (d[0] * d[0] + d[1] * d[1]))
            .clamp(0.0, 1.0);
        Some([a[0] + t * d[0], a[1] + t * d[1]])
    }
}

/// Points along the metric segment `a → b` (`n` of them, ends included), each through the exact
/// calibration into observed camera pixels: the segment as drawn in the image (lens distortion
/// bends it, hence a polyline).
fn camera_polyline(
    mapper: &BevMapper,
    [a, b]: [[f64; 2]; 2],
    n: usize,
) -> Result<Vec<[f64; 2]>, Error> {
    (0..n)
        .map(|k| {
            let t = k as f64 / (n - 1) as f64;
            let q = mapper.metres_to_camera(Point2::new(
                a[0] + t * (b[0] - a[0]),
                a[1] + t * (b[1] - a[1]),
            ))?;
            Ok([q.x, q.y])
        })
        .collect()
}

/// Points per line (and per lane sub-line) drawn in the camera image.
const CAMERA_LINE_POINTS: usize = 16;

/// The counting line of `section` as a user without a calibration draws it in the camera image:
/// the line and its lane sub-lines through the exact calibration, point by point; its points in
/// the order that keeps the line's forward direction (right side → left side as displayed)
/// the metric line's, whether or not the image mirrors the ground plane.
fn camera_counting_line(mapper: &BevMapper, section: &CrossSection) -> Result<CountingLine, Error> {
    let mut points = camera_polyline(mapper, section.points, CAMERA_LINE_POINTS)?;
    // The image of a point 1 m to the metric line's displayed left at mid-line: on the pixel
    // line's left (y down: cross < 0) unless the image mirrors the ground plane.
    let [ma, mb] = section.points;
    let d = [mb[0] - ma[0], mb[1] - ma[1]];
    let n = d[0].hypot(d[1]);
    let mid = [0.5 * (ma[0] + mb[0]), 0.5 * (ma[1] + mb[1])];
    let cam = |p: [f64; 2]| -> Result<[f64; 2], Error> {
        let q = mapper.metres_to_camera(Point2::new(p[0], p[1]))?;
        Ok([q.x, q.y])
    };
    let step = 0.05 / n;
    let before = cam([mid[0] - step * d[0], mid[1] - step * d[1]])?;
    let after = cam([mid[0] + step * d[0], mid[1] + step * d[1]])?;
    let left = cam([mid[0] + d[1] / n, mid[1] - d[0] / n])?;
    if cross(before, after, left) > 0.0 {
        points.reverse();
    }
    let mut line = CountingLine::new(section.name.clone(), points)?
        .directions(section.directions[0].clone(), section.directions[1].clone());
    for (id, pts) in &section.lanes {
        let pts = camera_polyline(mapper, *pts, CAMERA_LINE_POINTS)?;
        line = line.lane(id.clone(), LaneShape::Line(pts))?;
    }
    Ok(line)
}

/// An observed camera pixel → BEV metres through the exact calibration; `None` above the
/// horizon.
fn to_metres(mapper: &BevMapper, p: [f64; 2]) -> Option<[f64; 2]> {
    let m = mapper.camera_to_metres(Point2::new(p[0], p[1])).ok()?;
    Some([m.x, m.y])
}

/// Runs the chain over a clip: the counter on the BEV states and, with `peer`, the box-corner
/// rule on the tracker's boxes (the detections its confirmed tracks took this frame) and the
/// counter in camera pixels on the confirmed tracks' ground points.
fn run_clip(
    scene: SceneConfig,
    seed: u64,
    detector: Option<SimulatedDetectorBuilder>,
    peer: bool,
) -> Result<Clip, Error> {
    let sim = Simulation::new(scene, seed)?;
    let sections = sim.cross_sections();
    let lines: Vec<CountingLine> = sections
        .iter()
        .map(counting_line)
        .collect::<Result<_, _>>()?;
    let mut counter = Counter::new(lines.clone(), vec![], CountingConfig::default())?;
    let truth: Vec<_> = sections
        .iter()
        .map(|s| sim.truth_crossings(&s.points))
        .collect::<Result<_, _>>()?;
    let mapper = exact_mapper(&sim)?;
    // Per variant (limits, endless), per line.
    let mut peers: Vec<Vec<PeerLine>> = Vec::new();
    let mut pixel_counter = None;
    if peer {
        for limits in [true, false] {
            peers.push(
                sections
                    .iter()
                    .map(|s| PeerLine::new(&mapper, s.points, limits))
                    .collect::<Result<_, _>>()?,
            );
        }
        let pixel_lines: Vec<CountingLine> = sections
            .iter()
            .map(|s| camera_counting_line(&mapper, s))
            .collect::<Result<_, _>>()?;
        pixel_counter = Some(Counter::new(
            pixel_lines,
            vec![],
            CountingConfig::camera_pixels(),
        )?);
    }
    let mut builder = SimChain::builder(sim);
    if let Some(d) = detector {
        builder = builder.detector(d);
    }
    let mut chain = builder.build()?;
    let fps = chain.sim().fps();
    let mut peer_counts = [Vec::new(), Vec::new()];
    while let Some(f) = chain.next_frame()? {
        let t = f.frame as f64 / fps;
        let obs: Vec<CountObservation> = f.states.iter().map(CountObservation::from).collect();
        counter.update(t, &obs);
        if let Some(pc) = pixel_counter.as_mut() {
            // As traffic-net counts in camera pixels.
            let obs: Vec<CountObservation> = f
                .tracks
                .iter()
                .map(|track| CountObservation {
                    id: track.id,
                    class: track.class,
                    position: track.ground_point(),
                    speed_mps: None,
                    length_m: None,
                    predicted: track.detection.is_none(),
                })
                .collect();
            pc.update(t, &obs);
        }
        for track in &f.tracks {
            let bbox = track.detection.as_ref().map_or(track.bbox, |d| d.bbox);
            for (variant, lines_of) in peers.iter_mut().enumerate() {
                for (li, pl) in lines_of.iter_mut().enumerate() {
                    let Some(forward) = pl.trigger(track.id, &bbox) else {
                        continue;
                    };
                    let Some(point) = pl.point(&mapper, &bbox) else {
                        continue;
                    };
                    peer_counts[variant].push(Counted {
                        line: li,
                        time_s: t,
                        point,
                        forward,
                        lane: lines[li].lane_at(point),
                        class: track.class,
                        id: track.id,
                        journey: None,
                    });
                }
            }
        }
    }
    // The pixel counter's journeys in BEV metres (a crossing above the horizon, which the
    // lines never reach, would stay unmatched).
    let pixel_journeys = pixel_counter
        .map(|mut pc| pc.finish())
        .unwrap_or_default()
        .into_iter()
        .map(|mut j| {
            j.path = j
                .path
                .iter()
                .filter_map(|&(t, p)| Some((t, to_metres(&mapper, p)?)))
                .collect();
            for c in &mut j.crossings {
                c.point = to_metres(&mapper, c.point).unwrap_or([f64::NAN; 2]);
            }
            j
        })
        .collect();
    Ok(Clip {
        lines,
        truth,
        journeys: counter.finish(),
        peer: peer_counts,
        pixel_journeys,
    })
}

/// Scores `counts` against the truth crossings seen by the camera: each truth crossing matches
/// the nearest unused count within 1 s and 3 m; unmatched truth is missed, unmatched counts are
/// extra; matched ones are checked for direction, lane and class. `journeys` (paths in BEV
/// metres) are what the notes show and what [`Counted::journey`] indexes.
fn score(clip: &Clip, journeys: &[Journey], counts: &[Counted]) -> (Score, Vec<String>) {
    let mut score = Score::default();
    let mut notes = Vec::new();
    for (li, line) in clip.lines.iter().enumerate() {
        let all_truth = &clip.truth;
        let truth: Vec<_> = clip.truth[li].iter().filter(|t| t.in_view).collect();
        let mut counted: Vec<&Counted> = counts.iter().filter(|c| c.line == li).collect();
        counted.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
        score.truth += truth.len();
        score.counted += counted.len();
        let mut used = vec![false; counted.len()];
        for t in &truth {
            let best = counted
                .iter()
                .enumerate()
                .filter(|(k, c)| {
                    !used[*k]
                        && (c.time_s - t.time_s).abs() <= 1.0
                        && (c.point[0] - t.point[0]).hypot(c.point[1] - t.point[1]) <= 3.0
                })
                .min_by(|a, b| {
                    (a.1.time_s - t.time_s)
                        .abs()
                        .total_cmp(&(b.1.time_s - t.time_s).abs())
                });
            let Some((k, c)) = best else {
                score.missed += 1;
                let near: Vec<String> = journeys
                    .iter()
                    .filter(|j| j.first_s <= t.time_s + 1.0 && j.last_s >= t.time_s - 1.0)
                    .filter(|j| {
                        j.path
                            .iter()
                            .any(|(_, p)| (p[0] - t.point[0]).hypot(p[1] - t.point[1]) < 8.0)
                    })
                    .map(|j| {
                        format!(
                            "journey {} {} {:.2}..{:.2} s path {:?}",
                            j.id,
                            j.class,
                            j.first_s,
                            j.last_s,
                            j.path
                                .iter()
                                .filter(|(tt, _)| (tt - t.time_s).abs() < 0.7)
                                .map(|(tt, p)| (
                                    format!("{tt:.2}"),
                                    format!("{:.1},{:.1}", p[0], p[1])
                                ))
                                .collect::<Vec<_>>()
                        )
                    })
                    .collect();
                notes.push(format!(
                    "{}: missed id {} ({}) at {:.2} s at {:?}; near {near:?}",
                    line.name(),
                    t.id,
                    t.class,
                    t.time_s,
                    t.point
                ));
                continue;
            };
            used[k] = true;
            if c.forward != t.forward {
                score.wrong_direction += 1;
            }
            if c.lane != line.lane_at(t.point) {
                score.wrong_lane += 1;
                notes.push(format!(
                    "{}: id {} lane {:?} vs truth {:?}",
                    line.name(),
                    t.id,
                    c.lane,
                    line.lane_at(t.point)
                ));
            }
            if c.class != t.class {
                score.wrong_class += 1;
                notes.push(format!(
                    "{}: id {} counted as {} (is {})",
                    line.name(),
                    t.id,
                    c.class,
                    t.class
                ));
            }
        }
        for (k, c) in counted.iter().enumerate() {
            if !used[k] {
                score.extra += 1;
                let near: Vec<_> = all_truth[li]
                    .iter()
                    .filter(|t| (t.time_s - c.time_s).abs() < 2.0)
                    .map(|t| {
                        format!(
                            "id {} {:.2} s in view {} at {:?}",
                            t.id, t.time_s, t.in_view, t.point
                        )
                    })
                    .collect();
                let path = c
                    .journey
                    .map(|j| {
                        let p = &journeys[j].path;
                        format!("; path {:?}", &p[..p.len().min(6)])
                    })
                    .unwrap_or_default();
                notes.push(format!(
                    "{}: extra count of {} ({}) at {:.2} s at {:?}; truth near: {near:?}{path}",
                    line.name(),
                    c.id,
                    c.class,
                    c.time_s,
                    c.point
                ));
            }
        }
    }
    (score, notes)
}

/// The counter's score on one clip.
fn score_clip(
    scene: SceneConfig,
    seed: u64,
    detector: Option<SimulatedDetectorBuilder>,
) -> Result<(Score, Vec<String>), Error> {
    let clip = run_clip(scene, seed, detector, false)?;
    Ok(score(&clip, &clip.journeys, &clip.counter_counts()))
}

/// Seed 11 only: a second seed doubles the run (about 40 s a seed in the test profile on two
/// cores, so two would take well over a minute); `counting_spread` runs three.
#[test]
fn every_preset_counts_its_crossings() -> Result<(), Error> {
    let mut total = 0;
    for name in PRESETS {
        let scene = SceneConfig::preset(name)?;
        let (score, notes) = score_clip(scene, 11, None)?;
        eprintln!("{name}: {score:?}");
        for n in notes.iter().take(12) {
            eprintln!("  {n}");
        }
        assert!(score.truth > 5, "{name}: the scene has crossings to count");
        total += score.wrong();
    }
    assert_eq!(total, 0);
    Ok(())
}

/// Heavier detector noise than the demo's: four times the misses, three times the jitter,
/// occluded objects lost sooner, more class confusion and false positives.
fn heavy_noise() -> SimulatedDetectorBuilder {
    SimulatedDetector::builder()
        .miss_rate(0.2)
        .jitter_px(3.0)
        .max_occlusion(0.6)
        .class_confusion(0.2)
        .false_positives_per_frame(0.3)
}

#[test]
#[ignore = "a measurement (24 clips, a few minutes): run with --ignored --nocapture"]
fn counting_spread() -> Result<(), Error> {
    let noises: [(&str, Option<SimulatedDetectorBuilder>); 2] =
        [("demo", None), ("heavy", Some(heavy_noise()))];
    eprintln!(
        "{:<15} {:>4} {:<5} {:<8} {:>5} {:>7} {:>6} {:>5} {:>4} {:>4} {:>5} {:>5}",
        "preset",
        "seed",
        "noise",
        "rule",
        "truth",
        "counted",
        "missed",
        "extra",
        "dir",
        "lane",
        "class",
        "wrong"
    );
    let mut totals: Vec<(String, Score)> = Vec::new();
    for (noise, detector) in &noises {
        // COUNTING_PRESET=name runs one preset only.
        let only = std::env::var("COUNTING_PRESET").ok();
        for name in PRESETS
            .into_iter()
            .filter(|p| only.as_deref().is_none_or(|o| o == *p))
        {
            for seed in [11u64, 23, 37] {
                let clip = run_clip(SceneConfig::preset(name)?, seed, detector.clone(), true)?;
                let [limited, endless] = clip.peer.clone();
                for (rule, journeys, counts) in [
                    ("counter", &clip.journeys, clip.counter_counts()),
                    ("corners", &clip.journeys, limited),
                    ("corners∞", &clip.journeys, endless),
                    ("pixels", &clip.pixel_journeys, clip.pixel_counts()),
                ] {
                    let (s, notes) = score(&clip, journeys, &counts);
                    eprintln!("{name:<15} {seed:>4} {noise:<5} {rule:<8} {}", s.row());
                    if std::env::var_os("COUNTING_NOTES").is_some() {
                        for n in notes.iter().take(8) {
                            eprintln!("    {n}");
                        }
                    }
                    let key = format!("{noise} {rule}");
                    match totals.iter_mut().find(|(k, _)| *k == key) {
                        Some((_, t)) => t.add(&s),
                        None => totals.push((key, s)),
                    }
                }
            }
        }
    }
    for (key, s) in &totals {
        eprintln!("{:<15} {:>4} {key:<14} {}", "all", "", s.row());
    }
    Ok(())
}
