//! Turning movements and dwell on the traffic-sim junction against the script: a zone on each
//! arm of the intersection, the origin–destination matrix of the vehicles through the whole
//! chain (simulated detector → tracker → BEV → counter) against the one from the scripted
//! trajectories, and each matched vehicle's time in its zones.

use std::collections::BTreeMap;
use traffic_bev::counting::{CountObservation, Counter, CountingConfig, Intervals, Zone, od_rows};
use traffic_detect::RoadUserClass;
use traffic_sim::{SceneConfig, Simulation};
use traffic_testkit::SimChain;

type Error = Box<dyn std::error::Error>;

/// Stays that end this early in the clip are left out of the script's matrix, seconds.
const START_S: f64 = 0.5;

/// The scene's junction arms (roads along y = 50 and x = 50, one 3.5 m lane each way): the
/// carriageway from 2 m to 12 m beyond the crossing road's kerb.
fn arms(sim: &Simulation) -> Result<Vec<Zone>, Error> {
    let arms = sim.junction_arms();
    assert_eq!(arms.len(), 4, "{arms:?}");
    // West arm: x from 50 − 3.5 − 12 to 50 − 3.5 − 2, y within the carriageway.
    let west = arms
        .iter()
        .find(|(n, _)| n == "west arm")
        .ok_or("no west arm")?;
    let xs: Vec<f64> = west.1.iter().map(|p| p[0]).collect();
    assert!(
        xs.iter()
            .all(|x| (x - 34.5).abs() < 1e-9 || (x - 44.5).abs() < 1e-9),
        "{west:?}"
    );
    Ok(arms
        .into_iter()
        .map(|(name, ring)| Zone::new(name, ring))
        .collect::<Result<_, _>>()?)
}

#[test]
fn junction_turning_movements_and_dwell_match_the_script() -> Result<(), Error> {
    let sim = Simulation::new(SceneConfig::intersection(), 11)?;
    let zones = arms(&sim)?;
    // The script: every vehicle's zones in order of entry, and each stay.
    let mut truth_visits: BTreeMap<u64, Vec<(usize, f64, f64)>> = BTreeMap::new();
    let mut truth_class = BTreeMap::new();
    for (k, z) in zones.iter().enumerate() {
        for v in sim.truth_visits(z.ring())? {
            if v.class != RoadUserClass::Pedestrian {
                truth_visits
                    .entry(v.id)
                    .or_default()
                    .push((k, v.entered_s, v.exited_s));
                truth_class.insert(v.id, v.class);
            }
        }
    }
    let mut truth_od: BTreeMap<(usize, usize), u32> = BTreeMap::new();
    for visits in truth_visits.values_mut() {
        // A stay over before the tracker can have confirmed anyone (its first frames) is not
        // one the camera can report.
        visits.retain(|v| v.2 > START_S);
        visits.sort_by(|a, b| a.1.total_cmp(&b.1));
        if let (Some(first), Some(last)) = (visits.first(), visits.last())
            && visits.len() >= 2
        {
            *truth_od.entry((first.0, last.0)).or_default() += 1;
        }
    }
    let mut counter = Counter::new(vec![], zones.clone(), CountingConfig::default())?;
    let mut chain = SimChain::builder(sim).build()?;
    let fps = chain.sim().fps();
    while let Some(f) = chain.next_frame()? {
        let obs: Vec<CountObservation> = f.states.iter().map(CountObservation::from).collect();
        counter.update(f.frame as f64 / fps, &obs);
    }
    let journeys = counter.finish();
    let chain_sim = chain.into_sim();
    let mut counted_od: BTreeMap<(usize, usize), u32> = BTreeMap::new();
    for r in od_rows(&zones, &journeys, Intervals::new(1e6)) {
        if r.class == RoadUserClass::Pedestrian {
            continue;
        }
        let index = |name: &str| zones.iter().position(|z| z.name() == name).unwrap_or(99);
        *counted_od
            .entry((index(&r.origin), index(&r.destination)))
            .or_default() += r.count as u32;
    }
    eprintln!("truth OD {truth_od:?}\ncounted OD {counted_od:?}");
    if std::env::var_os("OD_NOTES").is_some() {
        for (id, v) in &truth_visits {
            if v.len() >= 2 {
                let seen: Vec<bool> = v
                    .iter()
                    .map(|&(_, a, b)| {
                        let f = (((a + b) / 2.0) * fps) as u64;
                        chain_sim
                            .road_users(f)
                            .ok()
                            .and_then(|u| u.into_iter().find(|u| u.id == *id))
                            .is_some_and(|u| u.in_view)
                    })
                    .collect();
                eprintln!(
                    "truth {id} {:?} {v:?} in view {seen:?}",
                    truth_class.get(id)
                );
            }
        }
        for j in &journeys {
            if j.visits.len() >= 2
                || (j.class == RoadUserClass::Bus && j.first_s < 33.0 && j.last_s > 29.0)
            {
                eprintln!(
                    "journey {} {:?} {:?} {:.1}..{:.1} path {:?}",
                    j.id,
                    j.class,
                    j.visits
                        .iter()
                        .map(|v| (v.zone, v.entered_s, v.exited_s))
                        .collect::<Vec<_>>(),
                    j.first_s,
                    j.last_s,
                    j.path
                        .iter()
                        .filter(|(t, _)| (29.0..33.0).contains(t))
                        .map(|(t, p)| format!("{t:.1}:{:.1},{:.1}", p[0], p[1]))
                        .collect::<Vec<_>>()
                );
            }
        }
    }
    let movements: u32 = truth_od.values().sum();
    assert!(
        movements >= 20,
        "the scene has movements through the junction: {truth_od:?}"
    );
    // Measured: 28 of the 30 scripted movements, none invented (29 before the motion filter
    // stopped extrapolating accelerations through misses: one vehicle either way, 2 → 1 now
    // missed; with the decay but not the re-synchronisation, 1 invented). Seeds 23, 37 and 5
    // (not asserted): 30 of 33, 26 of 28, 23 of 24, none invented, as before; the misses start on the east arm,
    // at the image's edge, where vehicles are first tracked after they have left it. The miss is a bus (west → east,
    // 29.6–32.8 s) whose BEV position, until its heading is known at 30.8 s, is its box's
    // ground point 1.2 m off the carriageway, and by then it has left the west arm's zone.
    let wrong: u32 = truth_od
        .keys()
        .chain(counted_od.keys())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .map(|k| {
            truth_od
                .get(k)
                .copied()
                .unwrap_or(0)
                .abs_diff(counted_od.get(k).copied().unwrap_or(0))
        })
        .sum();
    let invented: u32 = counted_od
        .iter()
        .map(|(k, n)| n.saturating_sub(truth_od.get(k).copied().unwrap_or(0)))
        .sum();
    assert_eq!(invented, 0, "counted {counted_od:?}, script {truth_od:?}");
    assert!(wrong <= 2, "counted {counted_od:?}, script {truth_od:?}");

    // Dwell: each scripted stay of a vehicle matched by the counted stay in the same zone that
    // overlaps it most; its entry and exit times against the script's.
    let mut errors = Vec::new();
    for visits in truth_visits.values() {
        for &(zone, entered, exited) in visits {
            let best = journeys
                .iter()
                .filter(|j| j.class != RoadUserClass::Pedestrian)
                .flat_map(|j| j.visits.iter())
                .filter(|v| v.zone == zone)
                .map(|v| {
                    (
                        v,
                        (v.exited_s.min(exited) - v.entered_s.max(entered)).max(0.0),
                    )
                })
                .filter(|(_, overlap)| *overlap > 0.0)
                .max_by(|a, b| a.1.total_cmp(&b.1));
            let Some((v, _)) = best else {
                panic!(
                    "no counted stay in {} at {entered:.2}–{exited:.2} s",
                    zones[zone].name()
                );
            };
            errors.push((v.entered_s - entered).abs());
            errors.push((v.exited_s - exited).abs());
        }
    }
    errors.sort_by(f64::total_cmp);
    let median = errors[errors.len() / 2];
    let worst = errors.last().copied().unwrap_or(0.0);
    let p90 = errors[errors.len() * 9 / 10];
    eprintln!(
        "dwell ends: {} compared, median {median:.3} s, 90th percentile {p90:.3} s, max {worst:.3} s",
        errors.len()
    );
    // Measured: median 0.025 s, 90th percentile 0.5 s, max 1.5 s; the tail is vehicles first
    // tracked (or first given a 3D box) after they entered an arm near the image's far edge.
    assert!(median <= 1.0 / fps, "median {median}");
    assert!(p90 <= 0.6, "90th percentile {p90}");
    assert!(worst <= 2.0, "max {worst}");
    Ok(())
}
