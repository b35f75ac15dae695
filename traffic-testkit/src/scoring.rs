//! The scores the accuracy tests and diagnostics share: percentiles, the truth object a box
//! shows, and a track's identity by majority vote over the frames it matched.

use std::collections::HashMap;

use traffic_detect::BBox;
use traffic_sim::ObjectTruth;

/// The `q`-quantile (0..=1) of `values` by nearest rank (index `round((n − 1)·q)`), sorting
/// them in place; NaN for an empty slice.
pub fn percentile(values: &mut [f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    values[((values.len() - 1) as f64 * q).round() as usize]
}

/// Mean of `values`; NaN for an empty slice.
pub fn mean(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len() as f64
}

/// The truth object whose visible box overlaps `bbox` most, with that IoU (the last of equal
/// ones); `None` when there are no objects. Callers apply their own IoU bar.
pub fn best_truth_match<'a>(
    objects: impl IntoIterator<Item = &'a ObjectTruth>,
    bbox: &BBox,
) -> Option<(&'a ObjectTruth, f64)> {
    objects
        .into_iter()
        .map(|o| (o, o.bbox.iou(bbox)))
        .max_by(|a, b| a.1.total_cmp(&b.1))
}

/// Which truth object each track is about: the frames a track matched a truth object vote, the
/// majority wins. A tracker id switch shows up as a track with votes for two objects.
#[derive(Debug, Clone, Default)]
pub struct IdentityVotes {
    votes: HashMap<u64, HashMap<u64, u32>>,
    matches: HashMap<(u64, u64), u64>,
}

impl IdentityVotes {
    /// No votes yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Track `track_id` showed truth object `truth_id` in `frame`.
    pub fn record(&mut self, frame: u64, track_id: u64, truth_id: u64) {
        self.matches.insert((frame, track_id), truth_id);
        *self
            .votes
            .entry(track_id)
            .or_default()
            .entry(truth_id)
            .or_default() += 1;
    }

    /// The truth object track `track_id` showed in `frame`, if it matched one.
    pub fn matched(&self, frame: u64, track_id: u64) -> Option<u64> {
        self.matches.get(&(frame, track_id)).copied()
    }

    /// Every (frame, track id) → truth id match recorded.
    pub fn matches(&self) -> &HashMap<(u64, u64), u64> {
        &self.matches
    }

    /// Track id → the truth object it matched most often.
    pub fn identity(&self) -> HashMap<u64, u64> {
        self.votes
            .iter()
            .filter_map(|(&id, v)| v.iter().max_by_key(|&(_, &n)| n).map(|(&t, _)| (id, t)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_is_nearest_rank() {
        let mut v = vec![5.0, 1.0, 3.0, 2.0, 4.0];
        assert_eq!(percentile(&mut v, 0.5), 3.0);
        assert_eq!(percentile(&mut v, 0.95), 5.0);
        assert_eq!(percentile(&mut v, 0.0), 1.0);
        assert!(percentile(&mut [], 0.5).is_nan());
        assert_eq!(mean(&[1.0, 2.0, 6.0]), 3.0);
    }

    #[test]
    fn majority_names_the_identity() {
        let mut v = IdentityVotes::new();
        v.record(0, 1, 10);
        v.record(1, 1, 10);
        v.record(2, 1, 11);
        v.record(2, 2, 11);
        assert_eq!(v.identity()[&1], 10);
        assert_eq!(v.identity()[&2], 11);
        assert_eq!(v.matched(2, 1), Some(11));
        assert_eq!(v.matched(3, 1), None);
    }
}
