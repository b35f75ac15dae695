//! Interval tables from finished passages: counts per line, lane, direction and class; the
//! origin–destination matrix; zone figures.

use super::counter::{Journey, ZoneInterval};
use super::geometry::{CountingLine, Zone};
use crate::motion::MPS_TO_KMH;
use std::collections::BTreeMap;
use traffic_detect::RoadUserClass;

/// One row of the counts table: one interval, line, lane, direction and class (or all
/// classes).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CountRow {
    /// Interval start, seconds since the first frame.
    pub interval_start_s: f64,
    /// Interval end, seconds.
    pub interval_end_s: f64,
    /// The line's name.
    pub line: String,
    /// The lane's id (lines without lanes: none).
    pub lane: Option<String>,
    /// The direction's name.
    pub direction: String,
    /// The class; `None` in the row of all classes.
    pub class: Option<RoadUserClass>,
    /// Road users counted.
    pub count: u64,
    /// Mean speed at the line, km/h.
    pub mean_speed_kmh: Option<f64>,
    /// 85th percentile of the speeds at the line (nearest rank), km/h.
    pub p85_speed_kmh: Option<f64>,
    /// Share of the interval during which these road users covered the line, percent.
    pub occupancy_pct: f64,
    /// Mean time since the previous road user over the same line, lane and direction, s.
    pub mean_headway_s: Option<f64>,
    /// Mean distance from the previous road user's rear to this one's front, metres.
    pub mean_gap_m: Option<f64>,
    /// Mean length, metres.
    pub mean_length_m: Option<f64>,
}

/// One cell of the origin–destination matrix.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct OdRow {
    /// Interval start (by the time the road user entered its origin zone), seconds.
    pub interval_start_s: f64,
    /// Interval end, seconds.
    pub interval_end_s: f64,
    /// The origin zone's name (the first zone entered).
    pub origin: String,
    /// The destination zone's name (the last zone entered).
    pub destination: String,
    /// The class.
    pub class: RoadUserClass,
    /// Road users.
    pub count: u64,
}

/// A zone's figures over one interval.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ZoneRow {
    /// Interval start, seconds.
    pub interval_start_s: f64,
    /// Interval end, seconds.
    pub interval_end_s: f64,
    /// The zone's name.
    pub zone: String,
    /// Entries in the interval (road users first seen inside included).
    pub entries: u64,
    /// Mean time in the zone of the visits that began in the interval, seconds.
    pub mean_dwell_s: Option<f64>,
    /// Longest of those, seconds.
    pub max_dwell_s: Option<f64>,
    /// Mean number of road users inside.
    pub mean_occupancy: f64,
    /// Most road users inside at once.
    pub max_occupancy: u32,
    /// Mean queue length, metres (zones with a stop line).
    pub mean_queue_m: Option<f64>,
    /// Longest queue, metres.
    pub max_queue_m: Option<f64>,
}

/// Where the report intervals fall, in seconds since the first frame: interval `k` covers
/// `[origin + k·length, origin + (k+1)·length)`, cut to the run (`[0, end]`). With origin 0 the
/// first interval starts at the first frame; a negative origin (the clock's time past an
/// interval boundary at the first frame) puts the boundaries on the clock's multiples of the
/// length (07:30, 07:45, …), so cameras started at different times report the same intervals
/// and the first one is partial.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intervals {
    length_s: f64,
    origin_s: f64,
}

impl Intervals {
    /// Intervals of `length_s` seconds from the first frame.
    pub fn new(length_s: f64) -> Self {
        Self {
            length_s,
            origin_s: 0.0,
        }
    }

    /// Intervals of `length_s` seconds with a boundary at `origin_s` (taken modulo the length
    /// into `(−length_s, 0]`).
    pub fn aligned(length_s: f64, origin_s: f64) -> Self {
        let mut origin = origin_s.rem_euclid(length_s);
        if origin > 0.0 {
            origin -= length_s;
        }
        if !origin.is_finite() {
            origin = 0.0;
        }
        Self {
            length_s,
            origin_s: origin,
        }
    }

    /// The length, seconds.
    pub fn length_s(&self) -> f64 {
        self.length_s
    }

    /// The boundary at or before the first frame, seconds (`(−length, 0]`).
    pub fn origin_s(&self) -> f64 {
        self.origin_s
    }

    /// The interval `t` (seconds since the first frame) falls in.
    pub fn index(&self, t: f64) -> usize {
        ((t - self.origin_s) / self.length_s).floor().max(0.0) as usize
    }

    /// Interval `k`'s start, cut to the first frame.
    pub fn start_s(&self, k: usize) -> f64 {
        (self.origin_s + k as f64 * self.length_s).max(0.0)
    }

    /// Interval `k`'s end, cut to `end_s` (and never before its start).
    pub fn end_s(&self, k: usize, end_s: f64) -> f64 {
        (self.origin_s + (k + 1) as f64 * self.length_s)
            .min(end_s)
            .max(self.start_s(k))
    }

    /// How many intervals a run of `end_s` seconds touches (at least one).
    pub fn count(&self, end_s: f64) -> usize {
        ((end_s - self.origin_s) / self.length_s).ceil().max(1.0) as usize
    }

    /// Every interval of a run of `end_s` seconds, `(start, end)`.
    fn upto(&self, end_s: f64) -> Vec<(f64, f64)> {
        (0..self.count(end_s))
            .map(|k| (self.start_s(k), self.end_s(k, end_s)))
            .collect()
    }
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// 85th percentile by nearest rank.
fn p85(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let rank = (0.85 * v.len() as f64).ceil() as usize;
    Some(v[rank.clamp(1, v.len()) - 1])
}

#[derive(Default)]
struct Cell {
    count: u64,
    speeds: Vec<f64>,
    occupancy_s: f64,
    headways: Vec<f64>,
    gaps: Vec<f64>,
    lengths: Vec<f64>,
}

/// The counts table: for every interval up to `end_s`, line, lane and direction a row of all
/// classes (zero when nothing passed) and a row per class that passed.
pub fn count_rows(
    lines: &[CountingLine],
    journeys: &[Journey],
    intervals: Intervals,
    end_s: f64,
) -> Vec<CountRow> {
    // (line, lane, forward) → crossings in time order: (time, speed, length, class, occupancy).
    type Key = (usize, Option<usize>, bool);
    type Passing = (f64, Option<f64>, f64, RoadUserClass, f64);
    let mut streams: BTreeMap<Key, Vec<Passing>> = BTreeMap::new();
    for j in journeys {
        for c in &j.crossings {
            streams
                .entry((c.line, c.lane, c.forward))
                .or_default()
                .push((c.time_s, c.speed_mps, j.length_m, j.class, c.occupancy_s));
        }
    }
    // (interval, key, class or all) → cell
    let mut cells: BTreeMap<(usize, Key, Option<RoadUserClass>), Cell> = BTreeMap::new();
    for (key, stream) in &mut streams {
        stream.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (i, &(t, speed, length, class, occ)) in stream.iter().enumerate() {
            let leader = i.checked_sub(1).map(|k| stream[k]);
            for class_key in [None, Some(class)] {
                let cell = cells
                    .entry((intervals.index(t), *key, class_key))
                    .or_default();
                cell.count += 1;
                cell.occupancy_s += occ;
                cell.lengths.push(length);
                if let Some(v) = speed {
                    cell.speeds.push(v * MPS_TO_KMH);
                }
                if let Some((tl, _, ll, _, _)) = leader {
                    let headway = t - tl;
                    cell.headways.push(headway);
                    if let Some(v) = speed {
                        cell.gaps.push((headway * v - ll).max(0.0));
                    }
                }
            }
        }
    }
    let mut rows = Vec::new();
    for (k, (start, end)) in intervals.upto(end_s).into_iter().enumerate() {
        for (li, line) in lines.iter().enumerate() {
            let lanes: Vec<Option<usize>> = if line.lanes.is_empty() {
                vec![None]
            } else {
                (0..line.lanes.len()).map(Some).collect()
            };
            for lane in lanes {
                for forward in [true, false] {
                    let key = (li, lane, forward);
                    let classes = std::iter::once(None).chain(
                        RoadUserClass::ALL
                            .iter()
                            .copied()
                            .map(Some)
                            .filter(|c| cells.contains_key(&(k, key, *c))),
                    );
                    let classes: Vec<_> = classes.collect();
                    for class in classes {
                        let mut empty = Cell::default();
                        let cell = cells.get_mut(&(k, key, class)).unwrap_or(&mut empty);
                        rows.push(CountRow {
                            interval_start_s: start,
                            interval_end_s: end,
                            line: line.name.clone(),
                            lane: lane.map(|l| line.lanes[l].id.clone()),
                            direction: line.directions[usize::from(!forward)].clone(),
                            class,
                            count: cell.count,
                            mean_speed_kmh: mean(&cell.speeds),
                            p85_speed_kmh: p85(&mut cell.speeds),
                            // A vehicle standing on the line covers it for longer than
                            // the interval it crossed in: capped at all of it.
                            occupancy_pct: if end > start {
                                (100.0 * cell.occupancy_s / (end - start)).min(100.0)
                            } else {
                                0.0
                            },
                            mean_headway_s: mean(&cell.headways),
                            mean_gap_m: mean(&cell.gaps),
                            mean_length_m: mean(&cell.lengths),
                        });
                    }
                }
            }
        }
    }
    rows
}

/// The origin–destination matrix per interval and class: road users that entered at least
/// two zones, from the first to the last.
pub fn od_rows(zones: &[Zone], journeys: &[Journey], intervals: Intervals) -> Vec<OdRow> {
    let mut cells: BTreeMap<(usize, usize, usize, RoadUserClass), u64> = BTreeMap::new();
    for j in journeys {
        let seq = j.zone_sequence();
        let (Some(&o), Some(&d)) = (seq.first(), seq.last()) else {
            continue;
        };
        if seq.len() < 2 {
            continue;
        }
        let entered = j
            .visits
            .iter()
            .find(|v| v.zone == o)
            .map_or(j.first_s, |v| v.entered_s);
        *cells
            .entry((intervals.index(entered), o, d, j.class))
            .or_default() += 1;
    }
    cells
        .into_iter()
        .map(|((k, o, d, class), count)| OdRow {
            interval_start_s: intervals.start_s(k),
            interval_end_s: intervals.end_s(k, f64::INFINITY),
            origin: zones[o].name.clone(),
            destination: zones[d].name.clone(),
            class,
            count,
        })
        .collect()
}

/// Every zone's figures per interval up to `end_s`.
pub fn zone_rows(
    zones: &[Zone],
    journeys: &[Journey],
    intervals_by_zone: &[BTreeMap<usize, ZoneInterval>],
    intervals: Intervals,
    end_s: f64,
) -> Vec<ZoneRow> {
    let mut dwell: BTreeMap<(usize, usize), Vec<f64>> = BTreeMap::new();
    for j in journeys {
        for v in &j.visits {
            dwell
                .entry((intervals.index(v.entered_s), v.zone))
                .or_default()
                .push(v.dwell_s());
        }
    }
    let mut rows = Vec::new();
    for (k, (start, end)) in intervals.upto(end_s).into_iter().enumerate() {
        for (z, zone) in zones.iter().enumerate() {
            let d = dwell.get(&(k, z)).map(Vec::as_slice).unwrap_or(&[]);
            let fig = intervals_by_zone
                .get(z)
                .and_then(|b| b.get(&k))
                .copied()
                .unwrap_or_default();
            let frames = fig.frames.max(1) as f64;
            let queue = zone.queue_from.is_some();
            rows.push(ZoneRow {
                interval_start_s: start,
                interval_end_s: end,
                zone: zone.name.clone(),
                entries: d.len() as u64,
                mean_dwell_s: mean(d),
                max_dwell_s: d.iter().copied().reduce(f64::max),
                mean_occupancy: fig.occupancy_sum as f64 / frames,
                max_occupancy: fig.occupancy_max,
                mean_queue_m: queue.then(|| fig.queue_sum_m / frames),
                max_queue_m: queue.then_some(fig.queue_max_m),
            });
        }
    }
    rows
}

#[cfg(test)]
mod tests {
    use super::Intervals;

    #[test]
    fn aligned_intervals_start_partial_and_follow_the_clock() {
        // The first frame 80 s past a boundary of 900 s intervals.
        let i = Intervals::aligned(900.0, -80.0);
        assert_eq!(i.origin_s(), -80.0);
        assert_eq!((i.index(0.0), i.index(819.9), i.index(820.0)), (0, 0, 1));
        assert_eq!((i.start_s(0), i.end_s(0, 5000.0)), (0.0, 820.0));
        assert_eq!((i.start_s(1), i.end_s(1, 1000.0)), (820.0, 1000.0));
        assert_eq!((i.count(820.0), i.count(820.5)), (1, 2));
        // Any origin is taken modulo the length: +820 s is the same boundary.
        assert_eq!(Intervals::aligned(900.0, 820.0), i);
        // On a boundary: the intervals of the first frame.
        let plain = Intervals::aligned(60.0, -120.0);
        assert_eq!(plain, Intervals::new(60.0));
        assert_eq!((plain.start_s(2), plain.end_s(2, 1e9)), (120.0, 180.0));
    }
}
