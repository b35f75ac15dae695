//! CLEAR-MOT and identity metrics with py-motmetrics' definitions.
//!
//! Per frame, ground-truth objects and hypotheses are paired with the IoU distance `1 − IoU`
//! (pairs with IoU below the threshold, 0.5 by default, may not be paired): first the pairs of
//! the previous frames are kept where still allowed, then the rest is solved by a
//! minimum-distance assignment; a pair that contradicts an object's previous hypothesis is an
//! identity switch. IDF1/IDP/IDR come from the global one-to-one object↔hypothesis assignment
//! that maximises the number of frames in which paired ids overlap enough.
//! [`MotMetrics`] serialises with py-motmetrics' metric names.

use std::collections::HashMap;

use serde::{Deserialize, Serialize};
use traffic_detect::BBox;

use crate::assignment;
use crate::error::{Result, TrackError};
use crate::mot::MotSequence;

/// MOT metrics of one sequence; field names are py-motmetrics' metric names.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MotMetrics {
    /// Frames evaluated.
    pub num_frames: u64,
    /// Identity F1: `2·IDTP / (objects + predictions)`.
    pub idf1: f64,
    /// Identity precision: `IDTP / (IDTP + IDFP)`.
    pub idp: f64,
    /// Identity recall: `IDTP / (IDTP + IDFN)`.
    pub idr: f64,
    /// Detections (matches + switches) over ground-truth objects.
    pub recall: f64,
    /// Detections over detections + false positives.
    pub precision: f64,
    /// Distinct ground-truth ids.
    pub num_unique_objects: u64,
    /// Objects tracked in at least 80 % of their frames.
    pub mostly_tracked: u64,
    /// Objects tracked in 20–80 % of their frames.
    pub partially_tracked: u64,
    /// Objects tracked in less than 20 % of their frames.
    pub mostly_lost: u64,
    /// Hypotheses paired with no object.
    pub num_false_positives: u64,
    /// Objects paired with no hypothesis.
    pub num_misses: u64,
    /// Identity switches.
    pub num_switches: u64,
    /// Times an object's track was interrupted (tracked → missed, within its tracked span).
    pub num_fragmentations: u64,
    /// `1 − (misses + switches + false positives) / objects`.
    pub mota: f64,
    /// Mean distance `1 − IoU` of the paired boxes.
    pub motp: f64,
    /// Pairings whose hypothesis was paired with another object before.
    pub num_transfer: u64,
    /// Switches to a hypothesis never paired before.
    pub num_ascend: u64,
    /// Transfers of a hypothesis to an object never paired before.
    pub num_migrate: u64,
    /// Pairs that continue or start an identity (not switches).
    pub num_matches: u64,
    /// Matches + switches.
    pub num_detections: u64,
    /// Ground-truth boxes over all frames.
    pub num_objects: u64,
    /// Hypothesis boxes over all frames.
    pub num_predictions: u64,
    /// Identity true positives.
    pub idtp: u64,
    /// Identity false negatives.
    pub idfn: u64,
    /// Identity false positives.
    pub idfp: u64,
}

/// Accumulates frame-by-frame pairing events (py-motmetrics' `MOTAccumulator` with IoU
/// distances).
///
/// ```
/// use traffic_detect::BBox;
/// use traffic_track::metrics::MotAccumulator;
/// let mut acc = MotAccumulator::new();
/// let a = BBox::new(0.0, 0.0, 10.0, 20.0);
/// let b = BBox::new(50.0, 0.0, 60.0, 20.0);
/// acc.update(&[(1, a), (2, b)], &[(7, a), (8, BBox::new(52.0, 0.0, 62.0, 20.0))]);
/// acc.update(&[(1, a), (2, b)], &[(7, b), (8, a)]); // the hypotheses swap objects
/// let m = acc.metrics();
/// assert_eq!((m.num_matches, m.num_switches, m.num_misses), (2, 2, 0));
/// assert_eq!(m.mota, 0.5);
/// ```
#[derive(Debug, Clone)]
pub struct MotAccumulator {
    max_distance: f64,
    frame: u64,
    /// Current hypothesis of each object.
    m: HashMap<i64, i64>,
    /// Current object of each hypothesis.
    res_m: HashMap<i64, i64>,
    last_match: HashMap<i64, u64>,
    hyp_history: HashMap<i64, u64>,
    /// Per object, in frame order: whether it was paired (tracked) in that frame.
    object_states: HashMap<i64, Vec<bool>>,
    /// Frames in which each object / hypothesis appears.
    object_frames: HashMap<i64, u64>,
    hypothesis_frames: HashMap<i64, u64>,
    /// Frames in which an object and a hypothesis overlap enough to be paired.
    overlaps: HashMap<(i64, i64), u64>,
    num_matches: u64,
    num_switches: u64,
    num_false_positives: u64,
    num_misses: u64,
    num_transfer: u64,
    num_ascend: u64,
    num_migrate: u64,
    num_objects: u64,
    num_predictions: u64,
    distance_sum: f64,
}

impl Default for MotAccumulator {
    fn default() -> Self {
        Self::new()
    }
}

impl MotAccumulator {
    /// An accumulator with py-motmetrics' MOTChallenge setting: pairs need IoU ≥ 0.5.
    pub fn new() -> Self {
        Self::with_min_iou_unchecked(0.5)
    }

    /// An accumulator whose pairs need IoU ≥ `min_iou`.
    ///
    /// # Errors
    /// [`TrackError::InvalidParameter`] unless `min_iou` is in `[0, 1]`.
    pub fn with_min_iou(min_iou: f64) -> Result<Self> {
        if !(0.0..=1.0).contains(&min_iou) {
            return Err(TrackError::InvalidParameter {
                name: "min_iou",
                value: min_iou.to_string(),
                expected: "a number in [0, 1]",
            });
        }
        Ok(Self::with_min_iou_unchecked(min_iou))
    }

    fn with_min_iou_unchecked(min_iou: f64) -> Self {
        Self {
            max_distance: 1.0 - min_iou,
            frame: 0,
            m: HashMap::new(),
            res_m: HashMap::new(),
            last_match: HashMap::new(),
            hyp_history: HashMap::new(),
            object_states: HashMap::new(),
            object_frames: HashMap::new(),
            hypothesis_frames: HashMap::new(),
            overlaps: HashMap::new(),
            num_matches: 0,
            num_switches: 0,
            num_false_positives: 0,
            num_misses: 0,
            num_transfer: 0,
            num_ascend: 0,
            num_migrate: 0,
            num_objects: 0,
            num_predictions: 0,
            distance_sum: 0.0,
        }
    }

    /// Adds one frame: ground-truth `(id, box)` pairs and hypothesis `(id, box)` pairs.
    pub fn update(&mut self, objects: &[(i64, BBox)], hypotheses: &[(i64, BBox)]) {
        self.frame += 1;
        let frame = self.frame;
        let (no, nh) = (objects.len(), hypotheses.len());
        let mut dist = vec![f64::NAN; no * nh];
        for (i, (_, o)) in objects.iter().enumerate() {
            for (j, (_, h)) in hypotheses.iter().enumerate() {
                let d = 1.0 - motmetrics_iou(o, h);
                if d <= self.max_distance {
                    dist[i * nh + j] = d;
                }
            }
        }
        // Identity bookkeeping from all allowed pairs ("RAW" events in py-motmetrics).
        let mut seen_o: Vec<i64> = objects.iter().map(|o| o.0).collect();
        seen_o.sort_unstable();
        seen_o.dedup();
        for o in seen_o {
            *self.object_frames.entry(o).or_default() += 1;
        }
        let mut seen_h: Vec<i64> = hypotheses.iter().map(|h| h.0).collect();
        seen_h.sort_unstable();
        seen_h.dedup();
        for h in seen_h {
            *self.hypothesis_frames.entry(h).or_default() += 1;
        }
        // Once per id pair and frame, like the id frame counts above: an id repeated in one
        // frame (a broken file) must not count more overlap frames than the id has frames.
        let mut pairs: Vec<(i64, i64)> = Vec::new();
        for i in 0..no {
            for j in 0..nh {
                if dist[i * nh + j].is_finite() {
                    pairs.push((objects[i].0, hypotheses[j].0));
                }
            }
        }
        pairs.sort_unstable();
        pairs.dedup();
        for pair in pairs {
            *self.overlaps.entry(pair).or_default() += 1;
        }
        self.num_objects += no as u64;
        self.num_predictions += nh as u64;

        let mut o_done = vec![false; no];
        let mut h_done = vec![false; nh];
        if no > 0 && nh > 0 {
            // 1. Keep the previous pairings that are still allowed.
            for i in 0..no {
                let o = objects[i].0;
                let Some(&hprev) = self.m.get(&o) else {
                    continue;
                };
                let Some(j) = (0..nh).find(|&j| !h_done[j] && hypotheses[j].0 == hprev) else {
                    continue;
                };
                let d = dist[i * nh + j];
                if d.is_finite() {
                    o_done[i] = true;
                    h_done[j] = true;
                    self.m.insert(o, hprev);
                    self.num_matches += 1;
                    self.distance_sum += d;
                    self.last_match.insert(o, frame);
                    self.hyp_history.insert(hprev, frame);
                }
            }
            // 2. Minimum-distance assignment of the rest.
            let mut rest = dist.clone();
            for i in 0..no {
                for j in 0..nh {
                    if o_done[i] || h_done[j] {
                        rest[i * nh + j] = f64::NAN;
                    }
                }
            }
            let pairs =
                assignment::assignment_allowing_forbidden(&rest, no, nh).unwrap_or_default();
            for (i, j) in pairs {
                let d = rest[i * nh + j];
                let (o, h) = (objects[i].0, hypotheses[j].0);
                // Objects are re-seen every frame they exist, so py-motmetrics' switch window
                // (max_switch_time = ∞) never limits this.
                let is_switch = self.m.get(&o).is_some_and(|&prev| prev != h);
                if is_switch && !self.hyp_history.contains_key(&h) {
                    self.num_ascend += 1;
                }
                let is_transfer = self.res_m.get(&h).is_some_and(|&prev| prev != o);
                if is_transfer {
                    if !self.last_match.contains_key(&o) {
                        self.num_migrate += 1;
                    }
                    self.num_transfer += 1;
                }
                self.hyp_history.insert(h, frame);
                self.last_match.insert(o, frame);
                if is_switch {
                    self.num_switches += 1;
                } else {
                    self.num_matches += 1;
                }
                self.distance_sum += d;
                o_done[i] = true;
                h_done[j] = true;
                self.m.insert(o, h);
                self.res_m.insert(h, o);
            }
        }
        self.num_misses += o_done.iter().filter(|d| !**d).count() as u64;
        self.num_false_positives += h_done.iter().filter(|d| !**d).count() as u64;
        for (i, (o, _)) in objects.iter().enumerate() {
            self.object_states.entry(*o).or_default().push(o_done[i]);
        }
    }

    /// The metrics of everything accumulated so far.
    pub fn metrics(&self) -> MotMetrics {
        let num_detections = self.num_matches + self.num_switches;
        let (mut mt, mut pt, mut ml, mut frag) = (0, 0, 0, 0);
        for states in self.object_states.values() {
            let tracked = states.iter().filter(|s| **s).count();
            let ratio = tracked as f64 / states.len() as f64;
            if ratio >= 0.8 {
                mt += 1;
            } else if ratio >= 0.2 {
                pt += 1;
            } else {
                ml += 1;
            }
            if let (Some(first), Some(last)) = (
                states.iter().position(|s| *s),
                states.iter().rposition(|s| *s),
            ) {
                frag += states[first..=last]
                    .windows(2)
                    .filter(|w| w[0] && !w[1])
                    .count() as u64;
            }
        }

        // Global identity assignment: maximise frames of overlap over one-to-one id pairs.
        let mut oids: Vec<i64> = self.object_frames.keys().copied().collect();
        let mut hids: Vec<i64> = self.hypothesis_frames.keys().copied().collect();
        oids.sort_unstable();
        hids.sort_unstable();
        let o_index: HashMap<i64, usize> = oids.iter().enumerate().map(|(i, o)| (*o, i)).collect();
        let h_index: HashMap<i64, usize> = hids.iter().enumerate().map(|(i, h)| (*h, i)).collect();
        let (no, nh) = (oids.len(), hids.len());
        let mut weights = vec![0.0; no * nh];
        for (&(o, h), &count) in &self.overlaps {
            weights[o_index[&o] * nh + h_index[&h]] = -(count as f64);
        }
        let idtp_pairs: u64 = if no > 0 && nh > 0 {
            assignment::solve(weights.clone(), no, nh)
                .unwrap_or_default()
                .into_iter()
                .map(|(i, j)| (-weights[i * nh + j]) as u64)
                .sum()
        } else {
            0
        };
        let object_frames: u64 = self.object_frames.values().sum();
        let hypothesis_frames: u64 = self.hypothesis_frames.values().sum();
        let idfn = object_frames.saturating_sub(idtp_pairs);
        let idfp = hypothesis_frames.saturating_sub(idtp_pairs);
        let idtp = self.num_objects.saturating_sub(idfn);

        let div = |a: f64, b: f64| a / b;
        MotMetrics {
            num_frames: self.frame,
            idf1: div(
                2.0 * idtp as f64,
                (self.num_objects + self.num_predictions) as f64,
            ),
            idp: div(idtp as f64, (idtp + idfp) as f64),
            idr: div(idtp as f64, (idtp + idfn) as f64),
            recall: div(num_detections as f64, self.num_objects as f64),
            precision: div(
                num_detections as f64,
                (self.num_false_positives + num_detections) as f64,
            ),
            num_unique_objects: self.object_states.len() as u64,
            mostly_tracked: mt,
            partially_tracked: pt,
            mostly_lost: ml,
            num_false_positives: self.num_false_positives,
            num_misses: self.num_misses,
            num_switches: self.num_switches,
            num_fragmentations: frag,
            mota: 1.0
                - div(
                    (self.num_misses + self.num_switches + self.num_false_positives) as f64,
                    self.num_objects as f64,
                ),
            motp: div(self.distance_sum, num_detections as f64),
            num_transfer: self.num_transfer,
            num_ascend: self.num_ascend,
            num_migrate: self.num_migrate,
            num_matches: self.num_matches,
            num_detections,
            num_objects: self.num_objects,
            num_predictions: self.num_predictions,
            idtp,
            idfn,
            idfp,
        }
    }
}

/// Evaluates a result sequence against ground truth over every frame present in either,
/// as `motmetrics.utils.compare_to_groundtruth(gt, hyp, "iou", distth=0.5)`.
///
/// ```
/// use traffic_track::{metrics::evaluate, mot::MotSequence};
/// let gt = MotSequence::parse_with_ids("1,1,0,0,10,20,1\n2,1,0,0,10,20,1\n", "gt")?;
/// let hyp = MotSequence::parse_with_ids("1,5,1,0,10,20,1\n", "hyp")?;
/// let m = evaluate(&gt, &hyp);
/// assert_eq!((m.num_matches, m.num_misses, m.num_false_positives), (1, 1, 0));
/// assert_eq!(m.recall, 0.5);
/// # Ok::<(), traffic_track::TrackError>(())
/// ```
pub fn evaluate(ground_truth: &MotSequence, results: &MotSequence) -> MotMetrics {
    let mut frames = ground_truth.frame_numbers();
    frames.extend(results.frame_numbers());
    frames.sort_unstable();
    frames.dedup();
    let mut acc = MotAccumulator::new();
    for f in frames {
        let objects: Vec<(i64, BBox)> = ground_truth
            .frame(f)
            .iter()
            .map(|r| (r.id, r.bbox))
            .collect();
        let hyps: Vec<(i64, BBox)> = results.frame(f).iter().map(|r| (r.id, r.bbox)).collect();
        acc.update(&objects, &hyps);
    }
    acc.metrics()
}

/// py-motmetrics' `boxiou`: sizes clamped at 0, and exactly 0 when the boxes do not overlap.
fn motmetrics_iou(a: &BBox, b: &BBox) -> f64 {
    let iw = (a.x2.min(b.x2) - a.x1.max(b.x1)).max(0.0);
    let ih = (a.y2.min(b.y2) - a.y1.max(b.y1)).max(0.0);
    let inter = iw * ih;
    if inter == 0.0 {
        return 0.0;
    }
    let area_a = (a.x2 - a.x1).max(0.0) * (a.y2 - a.y1).max(0.0);
    let area_b = (b.x2 - b.x1).max(0.0) * (b.y2 - b.y1).max(0.0);
    inter / (area_a + area_b - inter)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(x: f64) -> BBox {
        BBox::new(x, 0.0, x + 10.0, 10.0)
    }

    #[test]
    fn fragmentation_counts_interruptions_inside_tracked_span() {
        let mut acc = MotAccumulator::new();
        // Object 1: tracked, missed, tracked, missed, missed: only the gap inside the tracked span
        // counts, not the trailing misses.
        for present in [true, false, true, false, false] {
            let hyps: Vec<(i64, BBox)> = if present { vec![(9, b(0.0))] } else { vec![] };
            acc.update(&[(1, b(0.0))], &hyps);
        }
        let m = acc.metrics();
        assert_eq!(m.num_fragmentations, 1);
        assert_eq!(m.num_misses, 3);
        assert_eq!(m.partially_tracked, 1);
        assert_eq!(m.idtp, 2);
        assert!((m.idf1 - 4.0 / 7.0).abs() < 1e-12);
        assert_eq!(m.motp, 0.0);
    }

    #[test]
    fn low_overlap_is_a_miss_and_a_false_positive() {
        let mut acc = MotAccumulator::new();
        // IoU of boxes offset by 4 px: 6/14 < 0.5.
        acc.update(&[(1, b(0.0))], &[(2, b(4.0))]);
        let m = acc.metrics();
        assert_eq!(
            (m.num_misses, m.num_false_positives, m.num_matches),
            (1, 1, 0)
        );
        assert_eq!(m.mota, -1.0);
        assert_eq!(m.mostly_lost, 1);
    }

    #[test]
    fn rejects_bad_min_iou() {
        assert!(MotAccumulator::with_min_iou(-0.1).is_err());
        assert!(MotAccumulator::with_min_iou(0.3).is_ok());
    }
}
