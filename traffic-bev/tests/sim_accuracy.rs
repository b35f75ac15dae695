//! Accuracy on traffic-sim ground truth: the simulated detector (jitter, misses) through the real
//! MOMCT tracker into the BEV stage, scored against the exact BEV truth.

use std::collections::HashMap;

use traffic_bev::{
    CuboidBuilder, Episode, RoadMask, RoadSegmenter, RoadUserState, TrafficEvent, TrafficState,
    floor_corners_m, wrap_deg,
};
use traffic_calib::Point2;
use traffic_sim::{FrameTruth, SceneConfig, Simulation};
use traffic_testkit::{
    IdentityVotes, SimChain, best_truth_match, mean, percentile, sim_size_priors,
};

struct Run {
    sim: Simulation,
    /// Per frame: our states and the truth.
    frames: Vec<(Vec<RoadUserState>, FrameTruth)>,
    events: Vec<TrafficEvent>,
    road_seeds: Vec<Point2<f64>>,
    /// Track id → truth id (majority of per-frame IoU matches).
    identity: HashMap<u64, u64>,
    /// (frame, track id) → truth id of that frame's match.
    matches: HashMap<(u64, u64), u64>,
}

fn run(mut scene: SceneConfig, seconds: f64, seed: u64) -> Run {
    scene.duration_s = seconds;
    let priors = sim_size_priors().unwrap();
    let mut chain = SimChain::scene(scene, seed)
        .unwrap()
        .analyser(move |b| b.cuboids(CuboidBuilder::new().priors(priors)))
        .build()
        .unwrap();
    let mut frames = Vec::new();
    let mut events = Vec::new();
    let mut votes = IdentityVotes::new();
    while let Some(f) = chain.next_frame().unwrap() {
        for s in &f.states {
            // Scored by the track's own (filtered) box.
            let Some(t) = f.tracks.iter().find(|t| t.id == s.id) else {
                continue;
            };
            if let Some((o, _)) =
                best_truth_match(&f.truth.objects, &t.bbox).filter(|&(_, iou)| iou > 0.5)
            {
                votes.record(f.frame, s.id, o.id);
            }
        }
        events.extend(f.events);
        frames.push((f.states, f.truth));
    }
    Run {
        road_seeds: chain.analyser().road_seeds().to_vec(),
        events,
        sim: chain.into_sim(),
        frames,
        identity: votes.identity(),
        matches: votes.matches().clone(),
    }
}

struct Scores {
    speed_samples: usize,
    speed_mean_kmh: f64,
    speed_p95_kmh: f64,
    heading_median_deg: f64,
    corner_median: f64,
    road_iou: f64,
    events: HashMap<TrafficState, (f64, f64, usize, usize)>,
}

/// The goals of issue 6 §7 on the urban street (30 s, seed 11): speed over vehicles moving
/// faster than 10 km/h, mean |error| ≤ 1 km/h and 95th percentile ≤ 3 km/h; heading median ≤ 5°; worst
/// floor corner within 5% of the vehicle length (median); road mask IoU ≥ 0.9; parked,
/// speeding and collision-risk episodes with precision and recall ≥ 0.95.
#[test]
fn urban_straight_issue_goals() {
    let s = score_urban_straight();
    assert!(s.speed_samples > 500, "{} speed samples", s.speed_samples);
    assert!(
        s.speed_mean_kmh <= 1.0,
        "mean speed error {} km/h",
        s.speed_mean_kmh
    );
    assert!(
        s.speed_p95_kmh <= 3.0,
        "p95 speed error {} km/h",
        s.speed_p95_kmh
    );
    assert!(
        s.heading_median_deg <= 5.0,
        "median heading error {}°",
        s.heading_median_deg
    );
    assert!(
        s.corner_median <= 0.05,
        "median floor corner error {} of the length",
        s.corner_median
    );
    assert!(s.road_iou >= 0.9, "road IoU {}", s.road_iou);
    for (state, (p, r, ours, truth)) in &s.events {
        assert!(
            *p >= 0.95 && *r >= 0.95,
            "{}: precision {p} recall {r} ({ours} episodes, {truth} true)",
            state.name()
        );
    }
    assert!(
        s.events[&TrafficState::Speeding].3 >= 2 && s.events[&TrafficState::CollisionRisk].3 >= 3
    );
}

fn score_urban_straight() -> Scores {
    // BEV_SEED overrides the seed (diagnostics on other clips).
    let seed = std::env::var("BEV_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(11);
    let r = run(SceneConfig::urban_straight(), 30.0, seed);
    let (mut speed_err, mut heading_err, mut corner_err) = (Vec::new(), Vec::new(), Vec::new());
    let mut z_scores = Vec::new();
    for (out, truth) in &r.frames {
        for s in out {
            if let (Some(v), Ok(want)) = (s.speed, std::env::var("BEV_TRACK"))
                && want.split(',').any(|w| w == s.id.to_string())
            {
                // Diagnostics: BEV_TRACK=id,id prints these tracks frame by frame.
                let tid = r.identity.get(&s.id);
                let o = truth.objects.iter().find(|o| Some(&o.id) == tid);
                eprintln!(
                    "track {} f{} est {:.1}±{:.1} pred {} pos {:.2?} matched {} truth {:?}",
                    s.id,
                    truth.frame,
                    v.kmh(),
                    v.sigma_kmh(),
                    s.predicted,
                    s.position_m,
                    r.matches.contains_key(&(truth.frame, s.id)),
                    o.map(|o| (o.speed_mps * 3.6, o.occlusion, o.truncation, o.position_m))
                );
            }
            let Some(&tid) = r.matches.get(&(truth.frame, s.id)) else {
                continue;
            };
            let Some(o) = truth.objects.iter().find(|o| o.id == tid) else {
                continue;
            };
            if !o.class.is_vehicle()
                || o.speed_mps * 3.6 <= 10.0
                || o.occlusion > 0.2
                || o.truncation > 0.0
            {
                continue;
            }
            if let Some(v) = s.speed {
                speed_err.push((v.kmh() - o.speed_mps * 3.6).abs());
                z_scores.push(((v.mps - o.speed_mps) / v.sigma_mps.max(1e-9)).abs());
                if std::env::var("BEV_DIAG").is_ok() && (v.kmh() - o.speed_mps * 3.6).abs() > 8.0 {
                    eprintln!(
                        "diag f{} id{} tid{} est {:.1}±{:.1} truth {:.1} pred {} occ {:.2} class {:?} pos {:.2?} truthpos {:.2?} centre_mode {:?}",
                        truth.frame,
                        s.id,
                        tid,
                        v.kmh(),
                        v.sigma_kmh(),
                        o.speed_mps * 3.6,
                        s.predicted,
                        o.occlusion,
                        o.class,
                        s.position_m,
                        o.position_m,
                        s.cuboid.map(|c| c.roof_image[0][0] != c.floor_image[0][0])
                    );
                }
            }
            if let Some(hd) = s.heading_deg {
                heading_err.push(wrap_deg(hd - o.heading_deg).abs());
            }
            if let Some(c) = &s.cuboid {
                let want = floor_corners_m(
                    o.position_m,
                    o.heading_deg,
                    o.dimensions_m[0],
                    o.dimensions_m[1],
                );
                let worst = c
                    .floor_m
                    .iter()
                    .zip(&want)
                    .map(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1]))
                    .fold(0.0, f64::max);
                corner_err.push(worst / o.dimensions_m[0]);
            }
        }
    }
    let n = speed_err.len();
    let within = |k: f64| z_scores.iter().filter(|&&z| z <= k).count() as f64 / n as f64;
    eprintln!(
        "sim urban_straight: speed errors within 1σ {:.2}, 2σ {:.2}, 3σ {:.2} of the reported σ",
        within(1.0),
        within(2.0),
        within(3.0)
    );
    let mean = mean(&speed_err);
    let p95 = percentile(&mut speed_err, 0.95);
    let heading_median = percentile(&mut heading_err, 0.5);
    let corner_median = percentile(&mut corner_err, 0.5);
    let corner_p90 = percentile(&mut corner_err, 0.9);
    eprintln!(
        "sim urban_straight: {n} speed samples, mean |e| {mean:.3} km/h, p95 {p95:.3} km/h; \
         heading median {heading_median:.2}°; worst floor corner / length median {corner_median:.3}, p90 {corner_p90:.3}"
    );
    // Road segmentation from the trajectory seeds against the true carriageway.
    let sat = r.sim.satellite_image();
    let road = RoadSegmenter::builder()
        .build()
        .unwrap()
        .segment(sat, &r.road_seeds)
        .unwrap();
    if let Ok(dir) = std::env::var("BEV_DIAG_DIR") {
        road.to_image()
            .save(format!("{dir}/road_mask.png"))
            .unwrap();
        sat.save(format!("{dir}/satellite.png")).unwrap();
    }
    let cfg = &r.sim.config().roads[0];
    let iota = r.sim.metres_per_pixel();
    let (a, b) = (
        cfg.centreline_m[0],
        cfg.centreline_m[cfg.centreline_m.len() - 1],
    );
    let (w, h) = sat.dimensions();
    let truth = RoadMask::from_vec(
        w,
        h,
        (0..w * h)
            .map(|i| {
                let p = [
                    (f64::from(i % w) + 0.5) * iota,
                    (f64::from(i / w) + 0.5) * iota,
                ];
                let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
                let len = dx.hypot(dy);
                // Signed distance: right of travel (y down) is the forward side.
                let side = (dx * (p[1] - a[1]) - dy * (p[0] - a[0])) / len;
                (side >= 0.0 && side <= cfg.half_width_forward_m())
                    || (side < 0.0 && -side <= cfg.half_width_backward_m())
            })
            .collect(),
    )
    .unwrap();
    let iou = road.iou(&truth).unwrap();
    eprintln!(
        "sim urban_straight: road mask IoU {iou:.4} from {} seeds",
        r.road_seeds.len()
    );
    let events = summarise_events(&r);
    Scores {
        speed_samples: n,
        speed_mean_kmh: mean,
        speed_p95_kmh: p95,
        heading_median_deg: heading_median,
        corner_median,
        road_iou: iou,
        events,
    }
}

/// Precision and recall of our state episodes against the scripted events, per state.
fn summarise_events(r: &Run) -> HashMap<TrafficState, (f64, f64, usize, usize)> {
    let fps = r.sim.fps();
    let last_frame = r.frames.len() as u64;
    let ours = traffic_bev::episodes(&r.events);
    let end = |m: &Episode| m.end_frame.unwrap_or(last_frame);
    let ev = r.sim.events();
    let tol = (fps * 1.0) as u64;
    let truth: Vec<(TrafficState, u64, u64, u64)> = ev
        .speeding
        .iter()
        .map(|s| (TrafficState::Speeding, s.id, s.start_frame, s.end_frame))
        .chain(
            ev.parked
                .iter()
                .filter(|p| p.in_view)
                .map(|p| (TrafficState::Parked, p.id, p.since_frame, last_frame)),
        )
        .chain(ev.close_encounters.iter().map(|c| {
            (
                TrafficState::CollisionRisk,
                c.pedestrian_id,
                c.start_frame,
                c.end_frame,
            )
        }))
        .collect();
    let overlaps = |a: (u64, u64), b: (u64, u64)| a.0 <= b.1 + tol && b.0 <= a.1 + tol;
    let mut out = HashMap::new();
    for state in [
        TrafficState::Speeding,
        TrafficState::Parked,
        TrafficState::CollisionRisk,
    ] {
        let mine: Vec<_> = ours.iter().filter(|e| e.state == state).collect();
        let theirs: Vec<_> = truth.iter().filter(|e| e.0 == state).collect();
        // Who an episode is about: the truth objects its track matched during the episode
        // (a tracker id switch hands a track to another road user), else the track's identity.
        let about = |m: &Episode, truth_id: u64| {
            let during = (m.start_frame..=end(m).min(last_frame.saturating_sub(1)))
                .filter_map(|f| r.matches.get(&(f, m.id)))
                .collect::<Vec<_>>();
            if during.is_empty() {
                r.identity.get(&m.id) == Some(&truth_id)
            } else {
                during.contains(&&truth_id)
            }
        };
        let tp_ours = mine
            .iter()
            .filter(|m| {
                theirs
                    .iter()
                    .any(|t| about(m, t.1) && overlaps((m.start_frame, end(m)), (t.2, t.3)))
            })
            .count();
        let tp_truth = theirs
            .iter()
            .filter(|t| {
                mine.iter()
                    .any(|m| about(m, t.1) && overlaps((m.start_frame, end(m)), (t.2, t.3)))
            })
            .count();
        let precision = if mine.is_empty() {
            1.0
        } else {
            tp_ours as f64 / mine.len() as f64
        };
        let recall = if theirs.is_empty() {
            1.0
        } else {
            tp_truth as f64 / theirs.len() as f64
        };
        if std::env::var("BEV_DIAG").is_ok() {
            for m in &mine {
                eprintln!(
                    "  ours {} track {} truth {:?} frames {}..{}",
                    state.name(),
                    m.id,
                    r.identity.get(&m.id),
                    m.start_frame,
                    end(m)
                );
            }
            for t in &theirs {
                eprintln!(
                    "  truth {} id {} frames {}..{}",
                    state.name(),
                    t.1,
                    t.2,
                    t.3
                );
            }
        }
        eprintln!(
            "events {}: ours {} truth {} precision {precision:.3} recall {recall:.3}",
            state.name(),
            mine.len(),
            theirs.len()
        );
        out.insert(state, (precision, recall, mine.len(), theirs.len()));
    }
    out
}
