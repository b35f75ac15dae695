//! The counter's rules on scripted observations, with expectations worked out by hand from
//! the rules documented on [`Counter`] (default settings: 0.5 m hysteresis, 0.5 s
//! confirmation, stitching within 2 s and 3 m, queues at ≤ 5 km/h with gaps ≤ 8 m).
//!
//! Most scenes use the line `x = 10` drawn from `(10, -5)` to `(10, 5)`: on the map as
//! displayed (y down) it points south, so a road user driving east (+x) crosses it from its
//! right side to its left, the line's *forward* direction. Frames are 25 per second.

use proptest::prelude::*;
use traffic_bev::BevError;
use traffic_bev::counting::{
    CountObservation, Counter, CountingConfig, CountingLine, Intervals, Journey, LaneShape, Zone,
    count_rows, od_rows, zone_rows,
};
use traffic_detect::RoadUserClass;

type Error = Box<dyn std::error::Error>;

const FPS: f64 = 25.0;
const FRAME_S: f64 = 1.0 / FPS;

fn t(k: i32) -> f64 {
    f64::from(k) / FPS
}

fn obs(id: u64, class: RoadUserClass, position: [f64; 2]) -> CountObservation {
    CountObservation {
        id,
        class,
        position,
        speed_mps: Some(10.0),
        length_m: None,
        predicted: false,
    }
}

fn car(id: u64, position: [f64; 2]) -> CountObservation {
    obs(id, RoadUserClass::Car, position)
}

/// The line `x = 10`, `y ∈ [-5, 5]`, pointing south: eastbound traffic is forward.
fn line_x10() -> Result<CountingLine, BevError> {
    CountingLine::new("x10", vec![[10.0, -5.0], [10.0, 5.0]])
}

fn counter(lines: Vec<CountingLine>, zones: Vec<Zone>) -> Result<Counter, BevError> {
    Counter::new(lines, zones, CountingConfig::default())
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

// ---------------------------------------------------------------------------------------------
// (a) Flicker on the line.

/// A car at 10 m/s (0.4 m a frame) east along `y = 0` up to `x = 10 − amplitude` (frame 24),
/// then 3 s (75 frames) alternating every frame between `10 + amplitude` (even offsets) and
/// `10 − amplitude`, ending on `10 + amplitude` (frame 99), then on east at 10 m/s for 1.2 s.
///
/// The first crossing is the step from frame 24 to frame 25, half-way (the line is exactly
/// between the two positions): at (24 + 0.5) / 25 = 0.98 s.
fn flicker(amplitude: f64) -> Vec<(f64, [f64; 2])> {
    let mut out = Vec::new();
    for k in 0..=24 {
        out.push((t(k), [10.0 - amplitude - 0.4 * f64::from(24 - k), 0.0]));
    }
    for k in 25..=99 {
        let x = if (k - 25) % 2 == 0 {
            10.0 + amplitude
        } else {
            10.0 - amplitude
        };
        out.push((t(k), [x, 0.0]));
    }
    for k in 100..=130 {
        out.push((t(k), [10.0 + amplitude + 0.4 * f64::from(k - 99), 0.0]));
    }
    out
}

fn run_one(lines: Vec<CountingLine>, path: &[(f64, [f64; 2])]) -> Result<Vec<Journey>, BevError> {
    let mut c = counter(lines, vec![])?;
    for &(time, p) in path {
        c.update(time, &[car(1, p)]);
    }
    Ok(c.finish())
}

#[test]
fn flicker_within_the_hysteresis_counts_once_forward() -> Result<(), Error> {
    let journeys = run_one(vec![line_x10()?], &flicker(0.3))?;
    assert_eq!(journeys.len(), 1);
    let crossings = &journeys[0].crossings;
    assert_eq!(crossings.len(), 1, "{crossings:?}");
    assert!(crossings[0].forward);
    assert_eq!(crossings[0].line, 0);
    // The crossing happened somewhere in the flicker, on the line.
    assert!(crossings[0].time_s >= 0.98 - 1e-9 && crossings[0].time_s <= t(99));
    assert!(close(crossings[0].point[0], 10.0) && close(crossings[0].point[1], 0.0));
    Ok(())
}

/// The documented rule: "a box flickering on the line counts once, at the time it first
/// crossed" (0.98 s), not at its last step across (3.94 s, what the counter reported before the
/// first crossing was kept through the flicker).
#[test]
fn flicker_within_the_hysteresis_counts_at_the_first_crossing_time() -> Result<(), Error> {
    let journeys = run_one(vec![line_x10()?], &flicker(0.3))?;
    let c = &journeys[0].crossings[0];
    assert!(
        close(c.time_s, 0.98),
        "counted at {} s, not 0.98 s",
        c.time_s
    );
    Ok(())
}

#[test]
fn flicker_beyond_the_hysteresis_still_counts_once() -> Result<(), Error> {
    // 8.5 ↔ 11.5: the first step across already ends 1.5 m past the line and counts at once;
    // the 74 later sign changes are the same road user over the same line.
    let journeys = run_one(vec![line_x10()?], &flicker(1.5))?;
    assert_eq!(journeys.len(), 1);
    let crossings = &journeys[0].crossings;
    assert_eq!(crossings.len(), 1, "{crossings:?}");
    assert!(crossings[0].forward);
    assert!(close(crossings[0].time_s, 0.98), "{}", crossings[0].time_s);
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// (b) Identity switches.

/// Track 1 at 0.4 m a frame east along `y = 0` from `x = 0`, last seen at frame 22
/// (`x = 8.8`, 3 frames before the line); then `second` at frames 26.. (4 frames later) at
/// `x = 8.8 + 0.4·(k − 22)` (10.4 first, already past the line), offset by `offset`.
fn switch(second: CountObservation, offset: [f64; 2]) -> Result<Vec<Journey>, BevError> {
    let mut c = counter(
        vec![CountingLine::new("x10", vec![[10.0, -20.0], [10.0, 20.0]])?],
        vec![],
    )?;
    for k in 0..=40 {
        let x = 0.4 * f64::from(k);
        let frame: Vec<CountObservation> = match k {
            0..=22 => vec![car(1, [x, 0.0])],
            23..=25 => vec![],
            _ => vec![CountObservation {
                position: [x + offset[0], offset[1]],
                ..second
            }],
        };
        c.update(t(k), &frame);
    }
    Ok(c.finish())
}

#[test]
fn an_identity_switch_across_the_line_is_one_road_user_and_one_count() -> Result<(), Error> {
    let journeys = switch(car(2, [0.0, 0.0]), [0.0, 0.0])?;
    assert_eq!(journeys.len(), 1, "{journeys:?}");
    let j = &journeys[0];
    assert_eq!(j.id, 1);
    assert_eq!(j.track_ids, vec![1, 2]);
    assert_eq!(j.crossings.len(), 1);
    assert!(j.crossings[0].forward);
    // The step 8.8 (0.88 s) → 10.4 (1.04 s) crosses x = 10 at 3/4 of the way: 1.00 s.
    assert!(
        close(j.crossings[0].time_s, 1.0),
        "{}",
        j.crossings[0].time_s
    );
    assert!(close(j.first_s, 0.0) && close(j.last_s, t(40)));
    Ok(())
}

#[test]
fn a_new_track_in_another_lane_is_another_road_user() -> Result<(), Error> {
    // 10 m to the side of where track 1 is predicted (gate 3 m + 0.2·10 m/s·0.16 s = 3.32 m).
    let journeys = switch(car(2, [0.0, 0.0]), [0.0, 10.0])?;
    assert_eq!(journeys.len(), 2, "{journeys:?}");
    for j in &journeys {
        assert_eq!(j.track_ids.len(), 1);
        // Track 1 never reached the line; track 2 was first seen 0.4 m past it.
        assert!(j.crossings.is_empty(), "{:?}", j.crossings);
    }
    Ok(())
}

#[test]
fn a_pedestrian_where_a_car_was_lost_is_another_road_user() -> Result<(), Error> {
    let ped = obs(2, RoadUserClass::Pedestrian, [0.0, 0.0]);
    let journeys = switch(ped, [0.0, 0.0])?;
    assert_eq!(journeys.len(), 2, "{journeys:?}");
    let classes: Vec<_> = journeys.iter().map(|j| (j.id, j.class)).collect();
    assert!(classes.contains(&(1, RoadUserClass::Car)));
    assert!(classes.contains(&(2, RoadUserClass::Pedestrian)));
    assert!(journeys.iter().all(|j| j.crossings.is_empty()));
    Ok(())
}

#[test]
fn the_class_is_the_one_seen_most_often_over_the_whole_passage() -> Result<(), Error> {
    // 0.5 m a frame east over frames 1..=22, crossing x = 10 between frames 19 and 20.
    // Road user 1: a car on frames 1..=12, a work van on 13..=22 (the crossing among them):
    // 12 against 10, a car. Road user 2: a car on frames divisible by 3 (7), a pickup on the
    // others (15): a pickup.
    let mut c = counter(vec![line_x10()?], vec![])?;
    c.update(0.0, &[]);
    for k in 1..=22 {
        let first = if k <= 12 {
            RoadUserClass::Car
        } else {
            RoadUserClass::WorkVan
        };
        let second = if k % 3 == 0 {
            RoadUserClass::Car
        } else {
            RoadUserClass::PickupTruck
        };
        let x = 0.5 * f64::from(k) + 0.25;
        c.update(t(k), &[obs(1, first, [x, -3.0]), obs(2, second, [x, 3.0])]);
    }
    let journeys = c.finish();
    let class = |id: u64| journeys.iter().find(|j| j.id == id).map(|j| j.class);
    assert_eq!(class(1), Some(RoadUserClass::Car));
    assert_eq!(class(2), Some(RoadUserClass::PickupTruck));
    assert!(journeys.iter().all(|j| j.crossings.len() == 1));
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// (c) Directions and lanes.

#[test]
fn reverse_direction_and_lanes_from_the_sub_lines() -> Result<(), Error> {
    let line = line_x10()?
        .directions("eastbound", "westbound")
        .lane("north", LaneShape::Line(vec![[10.0, -5.0], [10.0, 0.0]]))?
        .lane("south", LaneShape::Line(vec![[10.0, 0.0], [10.0, 5.0]]))?;
    let mut c = counter(vec![line.clone()], vec![])?;
    c.update(0.0, &[]);
    for k in 1..=40 {
        let s = 0.5 * f64::from(k);
        c.update(
            t(k),
            &[
                // West along y = −2.5 from x = 20: at x = 10 on frame 20.
                car(1, [20.0 - s, -2.5]),
                // East along y = 2.5 from x = 0: at x = 10 on frame 20.
                car(2, [s, 2.5]),
                // East along y = −0.2, just north of the lane border.
                car(3, [s - 0.25, -0.2]),
            ],
        );
    }
    let journeys = c.finish();
    let by_id = |id: u64| journeys.iter().find(|j| j.id == id);
    let west = &by_id(1).ok_or("no such journey")?.crossings;
    let east = &by_id(2).ok_or("no such journey")?.crossings;
    let border = &by_id(3).ok_or("no such journey")?.crossings;
    assert_eq!((west.len(), east.len(), border.len()), (1, 1, 1));
    assert!(!west[0].forward);
    assert_eq!(west[0].lane, Some(0));
    assert!(close(west[0].time_s, t(20)));
    assert!(east[0].forward);
    assert_eq!(east[0].lane, Some(1));
    assert!(close(east[0].time_s, t(20)));
    assert!(border[0].forward);
    assert_eq!(border[0].lane, Some(0));
    // x = 0.5k − 0.25 reaches 10 half-way from frame 20 to 21.
    assert!(close(border[0].time_s, 20.5 / FPS));

    let rows = count_rows(&[line], &journeys, Intervals::new(60.0), 60.0);
    let row = |lane: &str, dir: &str| {
        rows.iter()
            .find(|r| r.class.is_none() && r.lane.as_deref() == Some(lane) && r.direction == dir)
            .map(|r| r.count)
    };
    assert_eq!(row("north", "westbound"), Some(1));
    assert_eq!(row("north", "eastbound"), Some(1));
    assert_eq!(row("south", "eastbound"), Some(1));
    assert_eq!(row("south", "westbound"), Some(0));
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// (d) Around the end of a line.

#[test]
fn passing_around_the_end_of_a_line_does_not_count() -> Result<(), Error> {
    let mut c = counter(vec![line_x10()?], vec![])?;
    c.update(0.0, &[]);
    // (5, 0) → (5, 8) → (15, 8) → (15, 0): right of the line, past its south end (y = 5),
    // left of it; and a second car east along y = 6, beside its end.
    let mut path = Vec::new();
    for i in 0..=16 {
        path.push([5.0, 0.5 * f64::from(i)]);
    }
    for i in 1..=20 {
        path.push([5.0 + 0.5 * f64::from(i), 8.0]);
    }
    for i in 1..=16 {
        path.push([15.0, 8.0 - 0.5 * f64::from(i)]);
    }
    for (k, p) in path.iter().enumerate() {
        let k = k as i32 + 1;
        c.update(t(k), &[car(1, *p), car(2, [0.5 * f64::from(k), 6.0])]);
    }
    let journeys = c.finish();
    assert_eq!(journeys.len(), 2);
    for j in &journeys {
        assert!(j.crossings.is_empty(), "{}: {:?}", j.id, j.crossings);
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// (e) In view at the start.

#[test]
fn straddling_at_the_start_does_not_count_but_a_later_new_track_does() -> Result<(), Error> {
    let mut c = counter(vec![line_x10()?], vec![])?;
    for k in 0..=30 {
        let mut frame = vec![CountObservation {
            // In the very first frame, its centre 1.5 m before the line (a 4.5 m car straddles
            // it), on at 0.4 m a frame: over the line between frames 3 and 4.
            length_m: Some(4.5),
            ..car(1, [8.5 + 0.4 * f64::from(k), -3.0])
        }];
        if k >= 10 {
            // A new track (the image edge) the same way from frame 10: first seen 1.5 m before
            // the line, over it at 3.75 frames later, 0.4 + 0.15 = 0.55 s.
            frame.push(CountObservation {
                length_m: Some(4.5),
                ..car(2, [8.5 + 0.4 * f64::from(k - 10), 3.0])
            });
        }
        if k >= 12 {
            // Another new track first seen 0.2 m before the line: not the hysteresis away on
            // the side it came from, so it does not count.
            frame.push(car(3, [9.8 + 0.4 * f64::from(k - 12), 0.0]));
        }
        c.update(t(k), &frame);
    }
    let journeys = c.finish();
    assert_eq!(journeys.len(), 3);
    let crossings = |id: u64| {
        journeys
            .iter()
            .find(|j| j.id == id)
            .map(|j| j.crossings.clone())
            .unwrap_or_default()
    };
    assert!(crossings(1).is_empty(), "{:?}", crossings(1));
    let late = crossings(2);
    assert_eq!(late.len(), 1);
    assert!(late[0].forward);
    assert!(close(late[0].time_s, 0.55), "{}", late[0].time_s);
    assert!(crossings(3).is_empty(), "{:?}", crossings(3));
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// (f) A line at the edge of the view.

/// East at 0.4 m a frame from `x = 0.2`; the last position is 10.2 (frame 25), 0.2 m past the
/// line: crossed half-way from frame 24 (9.8) to 25, at 0.98 s.
fn to_the_edge(c: &mut Counter) {
    for k in 0..=25 {
        c.update(t(k), &[car(1, [0.2 + 0.4 * f64::from(k), 0.0])]);
    }
}

#[test]
fn last_seen_just_past_a_line_counts_when_the_journey_closes() -> Result<(), Error> {
    let mut c = counter(vec![line_x10()?], vec![])?;
    to_the_edge(&mut c);
    // Lost at 1.00 s: still open 1.8 s later, closed once more than 2 s have passed.
    for k in 26..=70 {
        c.update(t(k), &[]);
    }
    assert!(c.drain_finished().is_empty());
    for k in 71..=80 {
        c.update(t(k), &[]);
    }
    let journeys = c.drain_finished();
    assert_eq!(journeys.len(), 1);
    let crossings = &journeys[0].crossings;
    assert_eq!(crossings.len(), 1, "{crossings:?}");
    assert!(crossings[0].forward);
    assert!(close(crossings[0].time_s, 0.98), "{}", crossings[0].time_s);
    assert!(c.finish().is_empty());

    // The same when the clip ends first.
    let mut c = counter(vec![line_x10()?], vec![])?;
    to_the_edge(&mut c);
    let journeys = c.finish();
    assert_eq!(journeys[0].crossings.len(), 1);
    assert!(close(journeys[0].crossings[0].time_s, 0.98));
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Confirmation, predicted frames and occupancy.

/// East at 0.4 m a frame from `x = 0.3` to 10.3 (frame 25; over the line a quarter of the way
/// from 9.9, at 0.97 s), stopped there up to frame `stay`, then back west at 0.4 m a frame.
fn stop_past_the_line(stay: i32) -> Result<Vec<Journey>, BevError> {
    let mut c = counter(vec![line_x10()?], vec![])?;
    c.update(0.0, &[]);
    for k in 1..=stay + 40 {
        let x = match k {
            ..=25 => 0.3 + 0.4 * f64::from(k),
            _ if k <= stay => 10.3,
            _ => 10.3 - 0.4 * f64::from(k - stay),
        };
        c.update(t(k), &[car(1, [x, 0.0])]);
    }
    Ok(c.finish())
}

#[test]
fn staying_confirm_s_within_the_hysteresis_past_the_line_counts() -> Result<(), Error> {
    // 0.3 m past the line from 0.97 s: on frame 37 (1.48 s) it has been there 0.51 s, and
    // counts; turning back afterwards counts nothing more.
    let journeys = stop_past_the_line(37)?;
    let crossings = &journeys[0].crossings;
    assert_eq!(crossings.len(), 1, "{crossings:?}");
    assert!(crossings[0].forward);
    assert!(close(crossings[0].time_s, 0.97), "{}", crossings[0].time_s);
    // Back before 0.5 s (frame 36 is 0.47 s after the crossing): no count.
    let journeys = stop_past_the_line(36)?;
    assert!(
        journeys[0].crossings.is_empty(),
        "{:?}",
        journeys[0].crossings
    );
    Ok(())
}

#[test]
fn predicted_positions_move_nothing() -> Result<(), Error> {
    let coast = |back: bool| -> Result<Vec<Journey>, BevError> {
        let mut c = counter(vec![line_x10()?], vec![])?;
        c.update(0.0, &[]);
        for k in 1..=40 {
            let x = 0.4 * f64::from(k);
            let predicted = (23..=25).contains(&k) || (!back && k > 25);
            c.update(
                t(k),
                &[CountObservation {
                    predicted,
                    ..car(1, [x, 0.0])
                }],
            );
        }
        Ok(c.finish())
    };
    // Observed up to 8.8 m (frame 22), then only the filter's prediction across the line.
    let journeys = coast(false)?;
    assert!(
        journeys[0].crossings.is_empty(),
        "{:?}",
        journeys[0].crossings
    );
    assert!(close(journeys[0].last_s, t(22)));
    // Observed again at 10.4 m (frame 26): crossed between the two observations, at 1.00 s.
    let journeys = coast(true)?;
    assert_eq!(journeys[0].crossings.len(), 1);
    assert!(close(journeys[0].crossings[0].time_s, 1.0));
    Ok(())
}

#[test]
fn occupancy_is_the_time_the_length_covers_the_line() -> Result<(), Error> {
    // A 4 m car at 10 m/s (x = 0.2 + 0.4k): its centre within 2 m of the line on frames 20
    // (8.2 m) to 29 (11.8 m), ten steps of 0.04 s: 0.4 s = 4 m / 10 m/s.
    let mut c = counter(vec![line_x10()?], vec![])?;
    c.update(0.0, &[]);
    for k in 1..=50 {
        c.update(
            t(k),
            &[CountObservation {
                length_m: Some(4.0),
                ..car(1, [0.2 + 0.4 * f64::from(k), 0.0])
            }],
        );
    }
    let journeys = c.finish();
    let x = &journeys[0].crossings[0];
    assert!(close(x.occupancy_s, 0.4), "{}", x.occupancy_s);
    assert_eq!(x.speed_mps, Some(10.0));
    assert_eq!(journeys[0].length_m, 4.0);
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// (g) Dwell.

#[test]
fn a_zone_visit_is_timed_at_the_border_crossings() -> Result<(), Error> {
    let zone = Zone::new(
        "box",
        vec![[20.0, -5.0], [30.0, -5.0], [30.0, 5.0], [20.0, 5.0]],
    )?;
    let mut c = counter(vec![], vec![zone.clone()])?;
    // East at 0.5 m a frame from x = 10.25: over x = 20 half-way from frame 19 to 20 (0.78 s);
    // waits at 25.25 from frame 30 to 130; on at 0.5 m a frame: over x = 30 half-way from
    // frame 139 to 140 (5.58 s); last frame 160.
    let x = |k: i32| match k {
        ..=30 => 10.25 + 0.5 * f64::from(k),
        31..=130 => 25.25,
        _ => 25.25 + 0.5 * f64::from(k - 130),
    };
    let mut occupancy = Vec::new();
    for k in 0..=160 {
        let speed = if (31..=130).contains(&k) { 0.0 } else { 12.5 };
        let o = CountObservation {
            speed_mps: Some(speed),
            ..car(1, [x(k), 0.0])
        };
        occupancy.push(c.update(t(k), &[o])[0].occupancy);
    }
    // Inside once 0.5 m in (frame 21, x = 20.75) until 0.5 m out (frame 141, x = 30.75).
    let inside: Vec<usize> = (0..occupancy.len())
        .filter(|&k| occupancy[k] == 1)
        .collect();
    assert_eq!(inside.first(), Some(&21));
    assert_eq!(inside.last(), Some(&140));
    assert_eq!(inside.len(), 120);
    let intervals = c.zone_intervals().to_vec();
    let journeys = c.finish();
    let visits = &journeys[0].visits;
    assert_eq!(visits.len(), 1);
    let v = &visits[0];
    assert!(
        (v.entered_s - 0.78).abs() <= FRAME_S,
        "entered {}",
        v.entered_s
    );
    assert!(
        (v.exited_s - 5.58).abs() <= FRAME_S,
        "exited {}",
        v.exited_s
    );
    // The rule says "at the time it crossed the border": interpolated, so exactly.
    assert!(close(v.entered_s, 0.78) && close(v.exited_s, 5.58), "{v:?}");
    assert!(close(v.dwell_s(), 4.8));
    assert!(!v.inside_when_first_seen && !v.inside_when_last_seen);

    let rows = zone_rows(
        &[zone],
        &journeys,
        &intervals,
        Intervals::new(900.0),
        t(160),
    );
    assert_eq!(rows.len(), 1);
    let r = &rows[0];
    assert_eq!(r.entries, 1);
    assert!(close(r.mean_dwell_s.unwrap_or(f64::NAN), 4.8));
    assert!(close(r.max_dwell_s.unwrap_or(f64::NAN), 4.8));
    assert!(close(r.mean_occupancy, 120.0 / 161.0));
    assert_eq!(r.max_occupancy, 1);
    assert_eq!(r.mean_queue_m, None);
    Ok(())
}

#[test]
fn visits_first_or_last_seen_inside_are_marked() -> Result<(), Error> {
    let zone = Zone::new(
        "box",
        vec![[20.0, -5.0], [30.0, -5.0], [30.0, 5.0], [20.0, 5.0]],
    )?;
    let mut c = counter(vec![], vec![zone])?;
    for k in 0..=20 {
        // Car 1 inside from the first frame (x = 25.25, 0.5 m a frame east: out over x = 30
        // half-way from frame 9 to 10, 0.38 s); car 2 in over x = 20 half-way from frame 9
        // to 10, last seen inside at frame 20 (0.80 s).
        let x = 0.5 * f64::from(k);
        c.update(t(k), &[car(1, [25.25 + x, 0.0]), car(2, [15.25 + x, 0.0])]);
    }
    let journeys = c.finish();
    let visit = |id: u64| {
        journeys
            .iter()
            .find(|j| j.id == id)
            .map(|j| j.visits.clone())
            .unwrap_or_default()
    };
    let v1 = visit(1);
    assert_eq!(v1.len(), 1);
    assert!(v1[0].inside_when_first_seen && !v1[0].inside_when_last_seen);
    assert!(
        close(v1[0].entered_s, 0.0) && close(v1[0].exited_s, 0.38),
        "{v1:?}"
    );
    let v2 = visit(2);
    assert_eq!(v2.len(), 1);
    assert!(!v2[0].inside_when_first_seen && v2[0].inside_when_last_seen);
    assert!(
        close(v2[0].entered_s, 0.38) && close(v2[0].exited_s, 0.8),
        "{v2:?}"
    );
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// (h) Queue length.

#[test]
fn the_queue_ends_at_the_last_car_within_the_gap() -> Result<(), Error> {
    let zone = Zone::new(
        "approach",
        vec![[0.0, -2.0], [60.0, -2.0], [60.0, 2.0], [0.0, 2.0]],
    )?
    .queue_from([0.0, 0.0])?;
    let mut c = counter(vec![], vec![zone])?;
    let stopped =
        |id: u64, class: RoadUserClass, x: f64, length: f64, speed: f64| CountObservation {
            id,
            class,
            position: [x, 0.0],
            speed_mps: Some(speed),
            length_m: Some(length),
            predicted: false,
        };
    use RoadUserClass::{Car, Pedestrian};
    let frame = |k: i32| {
        vec![
            // 1..5 m: 1 m from the stop line.
            stopped(1, Car, 3.0, 4.0, 0.0),
            // 8.5..13.5 m: 3.5 m gap.
            stopped(2, Car, 11.0, 5.0, 0.0),
            // 18..22 m: 4.5 m gap; the queue ends here.
            stopped(3, Car, 20.0, 4.0, 0.0),
            // 42..46 m: a 20 m gap.
            stopped(4, Car, 44.0, 4.0, 0.0),
            // Moving (10 m/s): not queued, though 30..34 m would bridge to the fourth car.
            stopped(5, Car, 32.0 + 0.4 * f64::from(k), 4.0, 10.0),
            // Standing but not a vehicle: 29.75..30.25 m would extend the queue.
            stopped(6, Pedestrian, 30.0, 0.5, 0.0),
        ]
    };
    for k in 0..2 {
        let z = c.update(t(k), &frame(k))[0];
        assert_eq!(z.occupancy, 6);
        assert_eq!(z.queue_m, Some(22.0));
    }
    let iv = c.zone_intervals()[0][&0];
    assert_eq!(iv.frames, 2);
    assert_eq!(iv.occupancy_sum, 12);
    assert_eq!(iv.occupancy_max, 6);
    assert_eq!(iv.queue_max_m, 22.0);
    assert_eq!(iv.queue_sum_m, 44.0);

    // The nearest car's front 9 m from the stop line (more than the 8 m gap): no queue.
    let far = Zone::new(
        "approach",
        vec![[0.0, -2.0], [60.0, -2.0], [60.0, 2.0], [0.0, 2.0]],
    )?
    .queue_from([0.0, 0.0])?;
    let mut c = counter(vec![], vec![far])?;
    let z = c.update(
        0.0,
        &[
            stopped(1, Car, 11.0, 4.0, 0.0),
            stopped(2, Car, 17.0, 4.0, 0.0),
        ],
    )[0];
    assert_eq!((z.occupancy, z.queue_m), (2, Some(0.0)));
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// (i) Tables.

fn journey(
    id: u64,
    class: RoadUserClass,
    length_m: f64,
    crossing: Option<(bool, f64, Option<f64>, f64)>,
) -> Journey {
    use traffic_bev::counting::Crossing;
    Journey {
        id,
        track_ids: vec![id],
        class,
        first_s: 0.0,
        last_s: 0.0,
        length_m,
        path: Vec::new(),
        crossings: crossing
            .map(|(forward, time_s, speed_mps, occupancy_s)| Crossing {
                line: 0,
                lane: None,
                forward,
                time_s,
                point: [10.0, 0.0],
                speed_mps,
                occupancy_s,
            })
            .into_iter()
            .collect(),
        visits: Vec::new(),
    }
}

#[test]
fn count_rows_by_hand() -> Result<(), Error> {
    use RoadUserClass::{Bus, Car};
    let journeys = vec![
        // forward, time, speed m/s, occupancy s
        journey(1, Car, 4.0, Some((true, 10.0, Some(10.0), 0.4))),
        journey(2, Car, 5.0, Some((true, 12.0, Some(20.0), 0.25))),
        journey(3, Bus, 12.0, Some((true, 20.0, Some(5.0), 2.4))),
        journey(4, Car, 4.0, Some((true, 50.0, None, 0.0))),
        journey(5, Car, 4.5, Some((true, 130.0, Some(15.0), 0.3))),
        journey(6, Car, 4.0, Some((false, 30.0, Some(10.0), 0.4))),
        journey(7, Car, 4.0, None),
    ];
    // Intervals of 60 s up to 170 s: [0, 60), [60, 120), [120, 170).
    let rows = count_rows(&[line_x10()?], &journeys, Intervals::new(60.0), 170.0);
    // 0: forward all + bus + car, reverse all + car; 1: forward all, reverse all;
    // 2: forward all + car, reverse all.
    assert_eq!(rows.len(), 10);
    let find = |start: f64, dir: &str, class: Option<RoadUserClass>| {
        rows.iter()
            .find(|r| r.interval_start_s == start && r.direction == dir && r.class == class)
            .unwrap_or_else(|| panic!("no row {start} {dir} {class:?}"))
    };
    let f0 = find(0.0, "forward", None);
    assert_eq!((f0.interval_end_s, f0.count), (60.0, 4));
    assert_eq!(f0.lane, None);
    assert_eq!(f0.line, "x10");
    // 36, 72, 18 km/h (journey 4 has no speed).
    assert!(close(f0.mean_speed_kmh.unwrap_or(f64::NAN), 42.0));
    // Nearest rank: ⌈0.85·3⌉ = 3rd of 18, 36, 72.
    assert!(close(f0.p85_speed_kmh.unwrap_or(f64::NAN), 72.0));
    // (0.4 + 0.25 + 2.4 + 0) s of 60 s.
    assert!(close(f0.occupancy_pct, 100.0 * 3.05 / 60.0));
    // Headways 2, 8, 30 s (the first has no leader).
    assert!(close(f0.mean_headway_s.unwrap_or(f64::NAN), 40.0 / 3.0));
    // Gaps: 2 s·20 m/s − 4 m = 36 m; 8 s·5 m/s − 5 m = 35 m; journey 4 has no speed.
    assert!(close(f0.mean_gap_m.unwrap_or(f64::NAN), 35.5));
    assert!(close(f0.mean_length_m.unwrap_or(f64::NAN), 25.0 / 4.0));

    let car0 = find(0.0, "forward", Some(Car));
    assert_eq!(car0.count, 3);
    assert!(close(car0.mean_speed_kmh.unwrap_or(f64::NAN), 54.0));
    assert!(close(car0.p85_speed_kmh.unwrap_or(f64::NAN), 72.0));
    assert!(close(car0.occupancy_pct, 100.0 * 0.65 / 60.0));
    // The leader is whoever crossed before in the same line, lane and direction: journey 4's
    // is the bus (30 s).
    assert!(close(car0.mean_headway_s.unwrap_or(f64::NAN), 16.0));
    assert!(close(car0.mean_gap_m.unwrap_or(f64::NAN), 36.0));

    let bus0 = find(0.0, "forward", Some(Bus));
    assert_eq!(bus0.count, 1);
    assert!(close(bus0.mean_speed_kmh.unwrap_or(f64::NAN), 18.0));
    assert!(close(bus0.mean_headway_s.unwrap_or(f64::NAN), 8.0));
    assert!(close(bus0.mean_gap_m.unwrap_or(f64::NAN), 35.0));
    assert!(close(bus0.occupancy_pct, 4.0));
    assert!(close(bus0.mean_length_m.unwrap_or(f64::NAN), 12.0));

    let r0 = find(0.0, "reverse", None);
    assert_eq!(r0.count, 1);
    assert!(close(r0.mean_speed_kmh.unwrap_or(f64::NAN), 36.0));
    assert_eq!(r0.mean_headway_s, None);
    assert_eq!(r0.mean_gap_m, None);

    // The empty interval: zero rows, nothing averaged.
    for dir in ["forward", "reverse"] {
        let e = find(60.0, dir, None);
        assert_eq!((e.interval_end_s, e.count), (120.0, 0));
        assert_eq!(e.occupancy_pct, 0.0);
        assert_eq!(
            (
                e.mean_speed_kmh,
                e.p85_speed_kmh,
                e.mean_headway_s,
                e.mean_gap_m,
                e.mean_length_m
            ),
            (None, None, None, None, None)
        );
    }
    assert!(
        !rows
            .iter()
            .any(|r| r.interval_start_s == 60.0 && r.class.is_some())
    );

    // The last interval is cut at 170 s; its one car follows journey 4 (50 s) by 80 s.
    let f2 = find(120.0, "forward", None);
    assert_eq!((f2.interval_end_s, f2.count), (170.0, 1));
    assert!(close(f2.mean_speed_kmh.unwrap_or(f64::NAN), 54.0));
    assert!(close(f2.occupancy_pct, 100.0 * 0.3 / 50.0));
    assert!(close(f2.mean_headway_s.unwrap_or(f64::NAN), 80.0));
    assert!(close(f2.mean_gap_m.unwrap_or(f64::NAN), 80.0 * 15.0 - 4.0));
    assert_eq!(find(120.0, "reverse", None).count, 0);
    Ok(())
}

#[test]
fn the_85th_percentile_is_the_nearest_rank() -> Result<(), Error> {
    // 20 cars at 1..=20 m/s: rank ⌈0.85·20⌉ = 17 → 17 m/s = 61.2 km/h (interpolating would
    // give 17.15 m/s).
    let journeys: Vec<Journey> = (1..=20)
        .map(|i| {
            let v = f64::from(i);
            journey(
                i as u64,
                RoadUserClass::Car,
                4.0,
                Some((true, v, Some(v), 0.0)),
            )
        })
        .collect();
    let rows = count_rows(&[line_x10()?], &journeys, Intervals::new(60.0), 60.0);
    let all = rows
        .iter()
        .find(|r| r.class.is_none() && r.direction == "forward")
        .ok_or("no such journey")?;
    assert_eq!(all.count, 20);
    assert!(close(all.p85_speed_kmh.unwrap_or(f64::NAN), 61.2));
    assert!(close(all.mean_speed_kmh.unwrap_or(f64::NAN), 10.5 * 3.6));
    // One second apart: headway 1 s; gap 1 s·v − 4 m, none below 0 (2, 3 and 4 m/s give 0),
    // 1 + 2 + … + 16 = 136 m over 19 followers.
    assert!(close(all.mean_headway_s.unwrap_or(f64::NAN), 1.0));
    assert!(close(all.mean_gap_m.unwrap_or(f64::NAN), 136.0 / 19.0));
    Ok(())
}

#[test]
fn od_rows_from_the_first_and_last_zone() -> Result<(), Error> {
    use RoadUserClass::{Bus, Car};
    use traffic_bev::counting::ZoneVisit;
    let zone = |name: &str, x: f64| Zone::new(name, vec![[x, 0.0], [x + 1.0, 0.0], [x, 1.0]]);
    let zones = vec![zone("A", 0.0)?, zone("B", 10.0)?, zone("C", 20.0)?];
    let with_visits = |id: u64, class: RoadUserClass, visits: &[(usize, f64)]| {
        let mut j = journey(id, class, 4.5, None);
        j.visits = visits
            .iter()
            .map(|&(zone, entered_s)| ZoneVisit {
                zone,
                entered_s,
                exited_s: entered_s + 2.0,
                inside_when_first_seen: false,
                inside_when_last_seen: false,
            })
            .collect();
        j
    };
    let journeys = vec![
        with_visits(1, Car, &[(0, 10.0), (1, 15.0)]),
        with_visits(2, Car, &[(0, 20.0), (2, 25.0)]),
        with_visits(3, Car, &[(0, 30.0), (1, 35.0)]),
        with_visits(4, Bus, &[(0, 40.0), (1, 45.0)]),
        // One zone only: no movement.
        with_visits(5, Car, &[(0, 41.0)]),
        // Entered its origin at 59 s, its destination in the next interval: counted in the
        // interval of the origin.
        with_visits(6, Car, &[(1, 59.0), (0, 64.0)]),
        // A, B, A: from A to A (a U-turn).
        with_visits(7, Car, &[(0, 70.0), (1, 75.0), (0, 80.0)]),
        // The same zone twice in a row is one zone: no movement.
        with_visits(8, Car, &[(2, 90.0), (2, 95.0)]),
    ];
    let rows = od_rows(&zones, &journeys, Intervals::new(60.0));
    let mut got: Vec<(f64, f64, &str, &str, RoadUserClass, u64)> = rows
        .iter()
        .map(|r| {
            (
                r.interval_start_s,
                r.interval_end_s,
                r.origin.as_str(),
                r.destination.as_str(),
                r.class,
                r.count,
            )
        })
        .collect();
    got.sort_by(|a, b| format!("{a:?}").cmp(&format!("{b:?}")));
    let mut want = vec![
        (0.0, 60.0, "A", "B", Car, 2),
        (0.0, 60.0, "A", "B", Bus, 1),
        (0.0, 60.0, "A", "C", Car, 1),
        (0.0, 60.0, "B", "A", Car, 1),
        (60.0, 120.0, "A", "A", Car, 1),
    ];
    want.sort_by(|a, b| format!("{a:?}").cmp(&format!("{b:?}")));
    assert_eq!(got, want);
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// (j) Random straight trajectories with jitter below the hysteresis.

/// A bell-shaped jitter bounded by ±0.4 m (the sum of four uniforms in ±0.1 m): below the
/// 0.5 m hysteresis.
fn jitter(u: &[f64; 4]) -> f64 {
    u.iter().sum::<f64>() * 0.1
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn straight_jittered_trajectories_cross_at_most_once(
        x0 in -30.0..30.0f64, y0 in -20.0..20.0f64,
        x1 in -30.0..30.0f64, y1 in -20.0..20.0f64,
        frames in 10usize..150,
        noise in proptest::collection::vec(([-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64],
            [-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64], 0.0..1.0f64), 150),
    ) {
        // The line x = 0, long enough that the trajectories stay alongside it.
        let line = CountingLine::new("x0", vec![[0.0, -100.0], [0.0, 100.0]])
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        let mut c = counter(vec![line], vec![]).map_err(|e| TestCaseError::fail(e.to_string()))?;
        // An empty first frame: the road user is not one already in view at the start.
        c.update(0.0, &[]);
        for (k, (nx, ny, drop)) in noise.iter().enumerate().take(frames) {
            let s = k as f64 / (frames - 1) as f64;
            // A few frames without the road user (each with probability 0.1, never the first
            // or last): it stays the same passage.
            if *drop < 0.1 && k > 0 && k + 1 < frames {
                c.update(t(k as i32 + 1), &[]);
                continue;
            }
            let p = [x0 + s * (x1 - x0) + jitter(nx), y0 + s * (y1 - y0) + jitter(ny)];
            c.update(t(k as i32 + 1), &[car(1, p)]);
        }
        let journeys = c.finish();
        prop_assert_eq!(journeys.len(), 1);
        let crossings = &journeys[0].crossings;
        prop_assert!(crossings.len() <= 1, "{:?}", crossings);
        for x in crossings {
            prop_assert!(x.point[0].abs() < 1e-9);
            prop_assert!(x.time_s > 0.0 && x.time_s <= t(frames as i32));
        }
        if (x0 <= -2.0 && x1 >= 2.0) || (x0 >= 2.0 && x1 <= -2.0) {
            prop_assert_eq!(crossings.len(), 1);
            prop_assert_eq!(crossings[0].forward, x0 < 0.0);
        }
        if (x0 <= -2.0 && x1 <= -2.0) || (x0 >= 2.0 && x1 >= 2.0) {
            prop_assert!(crossings.is_empty());
        }
    }
}

/// Times a caller may pass by mistake: not finite, far in the future, or going back. None
/// panics or allocates per interval skipped; a step back or a non-finite time is ignored.
#[test]
fn odd_times_are_ignored_or_cost_nothing() -> Result<(), Error> {
    let zone = Zone::new(
        "z",
        vec![[0.0, -5.0], [20.0, -5.0], [20.0, 5.0], [0.0, 5.0]],
    )?;
    let mut c = Counter::new(vec![line_x10()?], vec![zone], CountingConfig::default())?;
    let car = |x: f64| CountObservation {
        id: 1,
        class: RoadUserClass::Car,
        position: [x, 0.0],
        speed_mps: Some(10.0),
        length_m: None,
        predicted: false,
    };
    c.update(0.0, &[car(5.0)]);
    c.update(f64::NAN, &[car(15.0)]);
    c.update(-3.0, &[car(15.0)]);
    c.update(f64::INFINITY, &[car(15.0)]);
    // 1e15 s is 10^12 fifteen-minute intervals: one entry, not a vector of them.
    c.update(1e15, &[car(6.0)]);
    assert_eq!(c.zone_intervals()[0].len(), 2);
    let journeys = c.finish();
    // Only the frames at 0 s and 1e15 s were taken, both before the line: no crossing.
    assert!(journeys.iter().all(|j| j.crossings.is_empty()));
    Ok(())
}

/// Two tracks on one car (a detector's double box, tracked twice: seen on a real street video)
/// cross together and count once; two cars side by side in adjacent lanes, or one lane 1 s apart,
/// count twice.
#[test]
fn a_car_tracked_twice_counts_once_but_neighbours_count_apart() -> Result<(), Error> {
    let count = |second: (f64, f64)| -> Result<usize, Error> {
        let (dy, dt_frames) = second;
        let mut c = Counter::new(
            vec![CountingLine::new("l", vec![[10.0, -8.0], [10.0, 8.0]])?],
            vec![],
            CountingConfig::default(),
        )?;
        for k in 0..80i32 {
            let car = |id: u64, y: f64, lag: f64| CountObservation {
                id,
                class: RoadUserClass::Car,
                position: [0.4 * (f64::from(k) - lag), y],
                speed_mps: Some(10.0),
                length_m: None,
                predicted: false,
            };
            c.update(t(k), &[car(1, 0.0, 0.0), car(2, dy, dt_frames)]);
        }
        Ok(c.finish().iter().map(|j| j.crossings.len()).sum())
    };
    assert_eq!(count((0.2, 0.0))?, 1, "the same car twice");
    assert_eq!(count((0.2, 2.0))?, 1, "two tracks 2 frames (0.08 s) apart");
    assert_eq!(count((3.5, 0.0))?, 2, "side by side, lanes 3.5 m apart");
    assert_eq!(count((0.0, 25.0))?, 2, "one lane, 1 s apart");
    Ok(())
}
