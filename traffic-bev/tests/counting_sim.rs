//! Counting on traffic-sim scenes against the scripted truth: every crossing of each
//! carriageway's cross-section counted once, in the right direction, lane and class, through
//! the whole chain (simulated detector → tracker → BEV); zone dwell times against the script.

use traffic_bev::counting::{CountObservation, Counter, CountingConfig, CountingLine, LaneShape};
use traffic_sim::{CrossSection, SceneConfig, SimulatedDetectorBuilder, Simulation};
use traffic_testkit::SimChain;

type Error = Box<dyn std::error::Error>;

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
}

/// Runs the chain over a clip and scores the counts against the truth.
fn score_clip(
    scene: SceneConfig,
    seed: u64,
    detector: Option<SimulatedDetectorBuilder>,
) -> Result<(Score, Vec<String>), Error> {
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
    let mut builder = SimChain::builder(sim);
    if let Some(d) = detector {
        builder = builder.detector(d);
    }
    let mut chain = builder.build()?;
    let fps = chain.sim().fps();
    while let Some(f) = chain.next_frame()? {
        let obs: Vec<CountObservation> = f.states.iter().map(CountObservation::from).collect();
        counter.update(f.frame as f64 / fps, &obs);
    }
    let journeys = counter.finish();
    let mut score = Score::default();
    let mut notes = Vec::new();
    for (li, line) in lines.iter().enumerate() {
        let all_truth = &truth;
        let truth: Vec<_> = truth[li].iter().filter(|t| t.in_view).collect();
        let mut counted: Vec<_> = journeys
            .iter()
            .flat_map(|j| {
                j.crossings
                    .iter()
                    .filter(|c| c.line == li)
                    .map(move |c| (j, c))
            })
            .collect();
        counted.sort_by(|a, b| a.1.time_s.total_cmp(&b.1.time_s));
        score.truth += truth.len();
        score.counted += counted.len();
        let mut used = vec![false; counted.len()];
        for t in &truth {
            let best = counted
                .iter()
                .enumerate()
                .filter(|(k, (_, c))| {
                    !used[*k]
                        && (c.time_s - t.time_s).abs() <= 1.0
                        && (c.point[0] - t.point[0]).hypot(c.point[1] - t.point[1]) <= 3.0
                })
                .min_by(|a, b| {
                    (a.1.1.time_s - t.time_s)
                        .abs()
                        .total_cmp(&(b.1.1.time_s - t.time_s).abs())
                });
            let Some((k, (j, c))) = best else {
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
            if c.lane != line_lane(line, t.point) {
                score.wrong_lane += 1;
                notes.push(format!(
                    "{}: id {} lane {:?} vs truth {:?}",
                    line.name(),
                    t.id,
                    c.lane,
                    line_lane(line, t.point)
                ));
            }
            if j.class != t.class {
                score.wrong_class += 1;
                notes.push(format!(
                    "{}: id {} counted as {} (is {})",
                    line.name(),
                    t.id,
                    j.class,
                    t.class
                ));
            }
        }
        for (k, (j, c)) in counted.iter().enumerate() {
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
                notes.push(format!("{}: extra count of journey {} ({}) at {:.2} s at {:?}; truth near: {near:?}; path {:?}", line.name(), j.id, j.class, c.time_s, c.point, &j.path[..j.path.len().min(6)]));
            }
        }
    }
    Ok((score, notes))
}

/// The lane the truth point lies in (the nearest lane sub-line, as the counter decides).
fn line_lane(line: &CountingLine, p: [f64; 2]) -> Option<usize> {
    line.lane_at(p)
}

#[test]
fn every_preset_counts_its_crossings() -> Result<(), Error> {
    let mut total = 0;
    for name in ["urban_straight", "intersection", "curved", "motorway"] {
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
