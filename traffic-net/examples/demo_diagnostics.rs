//! Diagnostics of the demo's errors (printed only): the demo's chain — simulated
//! detector, tracker, traffic-bev — on the scene's truth without rendering (fast), with each
//! difference to traffic-bev's own accuracy test switchable by environment variables:
//!
//! - `DIAG_SCENE` (urban-straight, intersection, curved, motorway), `DIAG_W`, `DIAG_H`
//!   (480×270), `DIAG_FRAMES` (240), `DIAG_SEED` (7);
//! - `DIAG_CAL=hand|exact` (hand: the demo's clicked road points with 0.5 px error);
//! - `DIAG_PRIORS=default|sim` (traffic-bev's size priors or the simulator's exact sizes);
//! - `DIAG_TRACKS=tracker|truth` (truth: detections carry the true identity, no tracker);
//! - `DIAG_DET=demo|bev` (the demo's detector settings or traffic-bev's test's);
//! - `DIAG_MAX_AGE`, `DIAG_GATE` (the tracker's max_age and centre gate);
//! - `DIAG_MARGIN` (traffic-bev's border margin), `DIAG_NO_CAMERA=1` (bottom-centre reading);
//! - `DIAG_TRACK=id,..` / `DIAG_TRUTH=id,..` print those tracks / truth objects frame by frame;
//! - `DIAG_LIST=1` lists the largest speed errors, id switches and state episodes.
//!
//! `cargo run --release -p traffic-net --example demo_diagnostics`

use std::collections::{BTreeMap, HashMap};

use traffic_bev::{BevMapper, TrafficState, Transition};
use traffic_calib::Point2;
use traffic_sim::{SceneConfig, SimulatedDetector, Simulation};
use traffic_testkit::{SimChain, best_truth_match, exact_mapper, percentile, sim_size_priors};
use traffic_track::{MotAccumulator, Tracker};

fn env<T: std::str::FromStr>(k: &str, d: T) -> T {
    std::env::var(k)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(d)
}

fn env_s(k: &str, d: &str) -> String {
    std::env::var(k).unwrap_or_else(|_| d.to_string())
}

fn summary(name: &str, v: &[f64]) {
    let mut s = v.to_vec();
    let mean = s.iter().map(|e| e.abs()).sum::<f64>() / s.len().max(1) as f64;
    let bias = s.iter().sum::<f64>() / s.len().max(1) as f64;
    for e in s.iter_mut() {
        *e = e.abs();
    }
    eprintln!(
        "  {name:<34} n {:>6}  MAE {:>6.2}  bias {bias:>+6.2}  p95 {:>6.2}  max {:>6.1}",
        s.len(),
        mean,
        percentile(&mut s, 0.95),
        percentile(&mut s, 1.0)
    );
}

struct Sample {
    frame: u64,
    track: u64,
    truth: u64,
    err: f64,
    est: f64,
    true_kmh: f64,
    occlusion: f64,
    truncation: f64,
    /// Frames since this track's first BEV state.
    track_age: u64,
    observed: bool,
    truth_class: traffic_detect::RoadUserClass,
    track_class: traffic_detect::RoadUserClass,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (w, h) = (env("DIAG_W", 480u32), env("DIAG_H", 270u32));
    let seed = env("DIAG_SEED", 7u64);
    let cal = env_s("DIAG_CAL", "hand");
    let priors = env_s("DIAG_PRIORS", "default");
    let tracks_mode = env_s("DIAG_TRACKS", "tracker");
    let det_mode = env_s("DIAG_DET", "demo");
    let list = std::env::var("DIAG_LIST").is_ok();
    let mut scene = match env_s("DIAG_SCENE", "urban-straight").as_str() {
        "intersection" => SceneConfig::intersection(),
        "curved" => SceneConfig::curved(),
        "motorway" => SceneConfig::motorway(),
        _ => SceneConfig::urban_straight(),
    };
    scene.camera.image_size = [w, h];
    let sim = Simulation::new(scene, seed)?;
    let frames = env("DIAG_FRAMES", 240u64).min(sim.frame_count());
    let mapper = if cal == "exact" {
        exact_mapper(&sim)?
    } else {
        let (c, _) = traffic_net::demo::hand_calibration(&sim, 0.5, seed)?;
        BevMapper::new(c.camera_to_satellite, c.distortion, c.metres_per_pixel)?
    };
    {
        // Local scale of the calibration along the road: true ground points along each lane
        // through the exact camera into the calibration used.
        let exact = exact_mapper(&sim)?;
        let road = &sim.config().roads[0];
        eprintln!(
            "  road half widths fwd {} bwd {}",
            road.half_width_forward_m(),
            road.half_width_backward_m()
        );
        if std::env::var("DIAG_PROJ").is_ok() {
            for y in [34.0, 40.0, 46.0] {
                let mut line = format!("  camera px of y={y}: ");
                for x in (0..=130).step_by(10) {
                    if let Ok(c) = exact.metres_to_camera(Point2::new(f64::from(x), y)) {
                        line += &format!("x{x}:({:.0},{:.0}) ", c.x, c.y);
                    }
                }
                eprintln!("{line}");
            }
        }
        for y in [38.25, 41.75] {
            let mut line = format!("  calibration scale error along y={y}: ");
            let mut x = 20.0;
            while x <= 80.0 {
                let est = |xm: f64| {
                    exact
                        .metres_to_camera(Point2::new(xm, y))
                        .ok()
                        .filter(|c| {
                            c.x >= 0.0 && c.y >= 0.0 && c.x < f64::from(w) && c.y < f64::from(h)
                        })
                        .and_then(|c| mapper.camera_to_metres(c).ok())
                };
                if let (Some(a), Some(b)) = (est(x), est(x + 5.0)) {
                    line += &format!("x{x:.0}:{:+.2}% ", ((b - a).norm() / 5.0 - 1.0) * 100.0);
                }
                x += 5.0;
            }
            eprintln!("{line}");
        }
    }
    let ev = sim.events().clone();
    let margin_px: Option<f64> = match std::env::var("DIAG_MARGIN") {
        Ok(m) => Some(m.parse()?),
        Err(_) => None,
    };
    let no_camera = std::env::var("DIAG_NO_CAMERA").is_ok();
    let sim_priors = if priors == "sim" {
        Some(sim_size_priors()?)
    } else {
        None
    };
    let detector = if det_mode == "bev" {
        SimulatedDetector::builder().miss_rate(0.05).jitter_px(1.0)
    } else {
        SimulatedDetector::builder()
            .miss_rate(0.05)
            .jitter_px(1.0)
            .class_confusion(0.05)
            .false_positives_per_frame(0.05)
    };
    let mut chain = SimChain::builder(sim)
        .mapper(mapper)
        .detector(detector)
        .tracker(
            Tracker::builder()
                .max_age(env("DIAG_MAX_AGE", 8u32))
                .centre_gate(env("DIAG_GATE", 0.5f64)),
        )
        .truth_identities(tracks_mode == "truth")
        .frames(frames)
        .analyser(move |mut b| {
            if let Some(m) = margin_px {
                b = b.border_margin_px(m);
            }
            if no_camera {
                b = b.camera_model(None);
            }
            if let Some(p) = sim_priors {
                b = b.cuboids(traffic_bev::CuboidBuilder::new().priors(p));
            }
            b
        })
        .build()?;
    let mut acc = MotAccumulator::new();
    let mut samples = Vec::new();
    let mut first_seen: HashMap<u64, u64> = HashMap::new();
    let mut votes: HashMap<u64, HashMap<u64, u32>> = HashMap::new();
    let mut events = Vec::new();
    // truth id -> (frame, hyp id) sequence
    let mut assigned: BTreeMap<u64, Vec<(u64, u64)>> = BTreeMap::new();
    // (truth id, frame) -> (visible, detected, occlusion, class)
    let mut seen: HashMap<(u64, u64), (bool, bool, f64, traffic_detect::RoadUserClass)> =
        HashMap::new();
    while let Some(frame) = chain.next_frame()? {
        let (f, truth, dets) = (frame.frame, &frame.truth, &frame.detections);
        // The boxes the BEV stage saw, by identity: the tracks', or the truth-labelled
        // detections'.
        let boxes: Vec<(u64, traffic_detect::BBox)> = if tracks_mode == "truth" {
            frame.observations.iter().map(|o| (o.id, o.bbox)).collect()
        } else {
            frame.tracks.iter().map(|t| (t.id, t.bbox)).collect()
        };
        for o in &truth.objects {
            let det = dets.iter().any(|d| d.bbox.iou(&o.bbox) > 0.5);
            let vis = o.occlusion < 0.5
                && o.truncation < 0.5
                && o.bbox.height() >= 8.0
                && o.bbox.width() >= 4.0;
            seen.insert((o.id, f), (vis, det, o.occlusion, o.class));
        }
        if let Ok(want) = std::env::var("DIAG_TRUTH") {
            let r =
                |b: &traffic_detect::BBox| [b.x1.round(), b.y1.round(), b.x2.round(), b.y2.round()];
            for o in truth
                .objects
                .iter()
                .filter(|o| want.split(',').any(|x| x == o.id.to_string()))
            {
                let d: Vec<_> = dets
                    .iter()
                    .filter(|d| d.bbox.iou(&o.bbox) > 0.1)
                    .map(|d| (r(&d.bbox), format!("{:.2}", d.bbox.iou(&o.bbox))))
                    .collect();
                let t: Vec<_> = boxes
                    .iter()
                    .filter(|(_, b)| b.iou(&o.bbox) > 0.1)
                    .map(|(id, b)| (*id, r(b)))
                    .collect();
                let others: Vec<_> = truth
                    .objects
                    .iter()
                    .filter(|x| x.id != o.id && x.full_bbox.iou(&o.full_bbox) > 0.0)
                    .map(|x| {
                        (
                            x.id,
                            x.class,
                            r(&x.bbox),
                            boxes.iter().any(|(_, b)| b.iou(&x.bbox) > 0.5),
                        )
                    })
                    .collect();
                eprintln!("      overlapping truth {others:?}");
                let live: Vec<u64> = (1..400)
                    .filter(|&id| chain.tracker().is_some_and(|t| t.trajectory(id).is_some()))
                    .collect();
                eprintln!(
                    "    f{f} truth {} box {:?} occ {:.2} trunc {:.2} dets {:?} tracks {:?} live {:?}",
                    o.id,
                    r(&o.bbox),
                    o.occlusion,
                    o.truncation,
                    d,
                    t,
                    live
                );
            }
        }
        let (obs, out) = (&frame.observations, &frame.states);
        events.extend(frame.events.iter().cloned());
        let visible = |o: &&traffic_sim::ObjectTruth| {
            o.occlusion < 0.5
                && o.truncation < 0.5
                && o.bbox.height() >= 8.0
                && o.bbox.width() >= 4.0
        };
        let objects: Vec<(i64, traffic_detect::BBox)> = truth
            .objects
            .iter()
            .filter(visible)
            .map(|o| (o.id as i64, o.bbox))
            .collect();
        let hyps: Vec<(i64, traffic_detect::BBox)> =
            boxes.iter().map(|&(id, b)| (id as i64, b)).collect();
        acc.update(&objects, &hyps);
        for s in out {
            let Some(&(_, tb)) = boxes.iter().find(|(id, _)| *id == s.id) else {
                continue;
            };
            let first = *first_seen.entry(s.id).or_insert(f);
            let best =
                best_truth_match(truth.objects.iter().filter(visible), &tb).filter(|m| m.1 >= 0.5);
            let Some((o, _)) = best else { continue };
            *votes.entry(s.id).or_default().entry(o.id).or_default() += 1;
            assigned.entry(o.id).or_default().push((f, s.id));
            let true_kmh = o.speed_mps * 3.6;
            if o.class.is_vehicle()
                && true_kmh > 10.0
                && let Some(v) = s.speed
            {
                samples.push(Sample {
                    frame: f,
                    track: s.id,
                    truth: o.id,
                    err: (v.kmh() - true_kmh).abs(),
                    est: v.kmh(),
                    true_kmh,
                    occlusion: o.occlusion,
                    truncation: o.truncation,
                    track_age: f - first,
                    observed: !s.predicted,
                    truth_class: o.class,
                    track_class: s.class,
                });
                if std::env::var("DIAG_TRACK")
                    .is_ok_and(|v| v.split(',').any(|x| x == s.id.to_string()))
                {
                    let ob = obs.iter().find(|ob| ob.id == s.id);
                    eprintln!(
                        "    f{f} track {} {:?} truth {} {:?} est {:.1}±{:.1} true {:.1} occ {:.2} trunc {:.2} pred {} box {:?} truthbox {:?} pos {:.2?} truthpos {:.2?}",
                        s.id,
                        s.class,
                        o.id,
                        o.class,
                        v.kmh(),
                        v.sigma_kmh(),
                        true_kmh,
                        o.occlusion,
                        o.truncation,
                        s.predicted,
                        ob.map(|b| [
                            b.bbox.x1.round(),
                            b.bbox.y1.round(),
                            b.bbox.x2.round(),
                            b.bbox.y2.round()
                        ]),
                        [
                            o.bbox.x1.round(),
                            o.bbox.y1.round(),
                            o.bbox.x2.round(),
                            o.bbox.y2.round()
                        ],
                        s.position_m,
                        o.position_m
                    );
                }
            }
        }
    }
    let m = acc.metrics();
    eprintln!(
        "\n== {w}x{h} seed {seed} frames {frames} cal {cal} priors {priors} tracks {tracks_mode} det {det_mode}"
    );
    eprintln!(
        "  MOTA {:.3} IDF1 {:.3} switches {} fragmentations {} FP {} misses {}",
        m.mota, m.idf1, m.num_switches, m.num_fragmentations, m.num_false_positives, m.num_misses
    );
    let e = |f: &dyn Fn(&Sample) -> bool| -> Vec<f64> {
        samples
            .iter()
            .filter(|s| f(s))
            .map(|s| s.est - s.true_kmh)
            .collect()
    };
    summary("all (demo filter)", &e(&|_| true));
    summary(
        "bev-test filter (occ<=.2, trunc 0)",
        &e(&|s| s.occlusion <= 0.2 && s.truncation == 0.0),
    );
    summary("occluded > 0.2", &e(&|s| s.occlusion > 0.2));
    summary("truncated > 0", &e(&|s| s.truncation > 0.0));
    summary("track age < 15 frames", &e(&|s| s.track_age < 15));
    summary("track age >= 15", &e(&|s| s.track_age >= 15));
    summary(
        "clean: age>=15, occ<=.2, trunc 0",
        &e(&|s| s.track_age >= 15 && s.occlusion <= 0.2 && s.truncation == 0.0),
    );
    summary("predicted", &e(&|s| !s.observed));
    // Per truth vehicle.
    let mut per: BTreeMap<u64, Vec<&Sample>> = BTreeMap::new();
    for s in &samples {
        per.entry(s.truth).or_default().push(s);
    }
    eprintln!("  per vehicle: truth id, tracks, n, MAE, max, mean true km/h");
    for (t, v) in &per {
        let mut tracks: Vec<(u64, traffic_detect::RoadUserClass)> =
            v.iter().map(|s| (s.track, s.track_class)).collect();
        tracks.dedup();
        let mae = v.iter().map(|s| s.err).sum::<f64>() / v.len() as f64;
        let bias = v.iter().map(|s| s.est - s.true_kmh).sum::<f64>() / v.len() as f64;
        let max = v.iter().map(|s| s.err).fold(0.0, f64::max);
        let tk = v.iter().map(|s| s.true_kmh).sum::<f64>() / v.len() as f64;
        eprintln!(
            "    {t:>4} {:?} {tracks:?} n {:>4} MAE {mae:>5.2} bias {bias:>+5.2} max {max:>5.1} true {tk:>5.1}",
            v[0].truth_class,
            v.len()
        );
    }
    // Identity switches per truth vehicle: where its matched track id changes.
    let mut switches = 0;
    for (t, seq) in &assigned {
        for w2 in seq.windows(2) {
            if w2[0].1 != w2[1].1 {
                switches += 1;
                if list {
                    let gap: Vec<_> = ((w2[0].0 + 1)..w2[1].0)
                        .filter_map(|f| seen.get(&(*t, f)))
                        .collect();
                    let vis = gap.iter().filter(|g| g.0).count();
                    let det = gap.iter().filter(|g| g.1).count();
                    let occ = gap.iter().map(|g| g.2).fold(0.0, f64::max);
                    let class = seen.get(&(*t, w2[1].0)).map(|g| g.3);
                    eprintln!(
                        "    truth {t} {class:?}: track {} (f{}) -> {} (f{}) gap {} visible {vis} detected {det} max occ {occ:.2}",
                        w2[0].1,
                        w2[0].0,
                        w2[1].1,
                        w2[1].0,
                        gap.len()
                    );
                }
            }
        }
    }
    eprintln!("  track changes along truth vehicles (BEV-state matching): {switches}");
    if list {
        let mut worst: Vec<&Sample> = samples.iter().collect();
        worst.sort_by(|a, b| b.err.total_cmp(&a.err));
        for s in worst.iter().take(25) {
            eprintln!(
                "    f{} track {} truth {} est {:.1} true {:.1} occ {:.2} trunc {:.2} age {} obs {}",
                s.frame,
                s.track,
                s.truth,
                s.est,
                s.true_kmh,
                s.occlusion,
                s.truncation,
                s.track_age,
                s.observed
            );
        }
    }
    // Episodes.
    let identity: HashMap<u64, u64> = votes
        .iter()
        .filter_map(|(&id, v)| v.iter().max_by_key(|&(_, &n)| n).map(|(&t, _)| (id, t)))
        .collect();
    let mut open: HashMap<(TrafficState, u64), u64> = HashMap::new();
    let mut eps = Vec::new();
    for e in &events {
        match e.transition {
            Transition::Entered => {
                open.entry((e.state, e.id)).or_insert(e.frame);
            }
            Transition::Left => {
                if let Some(s) = open.remove(&(e.state, e.id)) {
                    eps.push((e.state, e.id, s, e.frame));
                }
            }
        }
    }
    eps.extend(open.into_iter().map(|((s, id), f)| (s, id, f, frames - 1)));
    eps.sort_by_key(|e| (e.2, e.1));
    eprintln!(
        "  scripted speeding: {:?}",
        ev.speeding
            .iter()
            .map(|s| (s.id, s.start_frame, s.end_frame))
            .collect::<Vec<_>>()
    );
    eprintln!(
        "  scripted parked: {:?}",
        ev.parked
            .iter()
            .map(|p| (p.id, p.since_frame, p.in_view))
            .collect::<Vec<_>>()
    );
    eprintln!(
        "  scripted risk: {:?}",
        ev.close_encounters
            .iter()
            .map(|c| (
                c.pedestrian_id,
                c.vehicle_id,
                c.start_frame,
                c.end_frame,
                (c.min_gap_m * 100.0).round() / 100.0
            ))
            .collect::<Vec<_>>()
    );
    for (st, id, a, z) in &eps {
        if *st == TrafficState::Congested {
            continue;
        }
        let tid = identity.get(id);
        let ests: Vec<String> = samples
            .iter()
            .filter(|s| s.track == *id && (*a..=*z).contains(&s.frame))
            .step_by(10)
            .map(|s| format!("{:.0}/{:.0}", s.est, s.true_kmh))
            .collect();
        eprintln!(
            "  ours {} track {id} truth {tid:?} frames {a}..{z} est/true {}",
            st.name(),
            ests.join(" ")
        );
    }
    Ok(())
}
