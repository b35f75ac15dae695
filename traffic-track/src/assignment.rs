//! Optimal (linear sum) assignment on rectangular `f64` cost matrices.
//!
//! The solver is the `lsap` crate: a translation of scipy's `linear_sum_assignment`
//! (Crouse's shortest-augmenting-path variant of Jonker–Volgenant), so it finds the same optimum
//! and, on ties, the same pairs as the scipy call the reference SORT and py-motmetrics make.
//! `pathfinding`'s Kuhn–Munkres needs integer weights and a rows ≤ columns matrix, which would
//! force a lossy scaling of IoU costs; `lsap` takes `f64` and any shape directly.

use crate::error::{Result, TrackError};

/// Pairs `(row, column)` of a minimum-cost assignment of the row-major `rows × cols` matrix
/// `costs`: `min(rows, cols)` pairs, sorted by row.
///
/// Every entry must be finite; use [`assignment_allowing_forbidden`] for do-not-pair entries.
///
/// # Errors
/// [`TrackError::Assignment`] when `costs.len() != rows * cols` or an entry is NaN or infinite.
///
/// ```
/// use traffic_track::assignment::linear_sum_assignment;
/// // Two workers, three jobs; the optimum takes (0, 1) and (1, 0) for a total of 1 + 2.
/// let costs = [4.0, 1.0, 3.0,
///              2.0, 0.0, 5.0];
/// assert_eq!(linear_sum_assignment(&costs, 2, 3)?, vec![(0, 1), (1, 0)]);
/// # Ok::<(), traffic_track::TrackError>(())
/// ```
pub fn linear_sum_assignment(
    costs: &[f64],
    rows: usize,
    cols: usize,
) -> Result<Vec<(usize, usize)>> {
    check_shape(costs, rows, cols)?;
    if rows == 0 || cols == 0 {
        return Ok(Vec::new());
    }
    if let Some(bad) = costs.iter().find(|c| !c.is_finite()) {
        return Err(TrackError::Assignment {
            rows,
            cols,
            problem: format!(
                "entry {bad} is not finite; use assignment_allowing_forbidden for do-not-pair entries"
            ),
        });
    }
    solve(costs.to_vec(), rows, cols)
}

/// Like [`linear_sum_assignment`], but NaN and ±∞ entries mark pairs that must not be made.
///
/// The result is a minimum-cost assignment among those with the largest number of allowed pairs,
/// and contains allowed pairs only (py-motmetrics' rule: forbidden entries become a constant so
/// large that using one is always worse than any assignment of allowed ones).
///
/// # Errors
/// [`TrackError::Assignment`] when `costs.len() != rows * cols`.
///
/// ```
/// use traffic_track::assignment::assignment_allowing_forbidden;
/// let nan = f64::NAN;
/// let costs = [0.1, nan,
///              0.2, nan];
/// // Column 1 can take no one; row 0 gets column 0 because it is cheaper.
/// assert_eq!(assignment_allowing_forbidden(&costs, 2, 2)?, vec![(0, 0)]);
/// # Ok::<(), traffic_track::TrackError>(())
/// ```
pub fn assignment_allowing_forbidden(
    costs: &[f64],
    rows: usize,
    cols: usize,
) -> Result<Vec<(usize, usize)>> {
    check_shape(costs, rows, cols)?;
    if rows == 0 || cols == 0 {
        return Ok(Vec::new());
    }
    let valid_max = costs
        .iter()
        .filter(|c| c.is_finite())
        .fold(None, |m: Option<f64>, c| {
            Some(m.map_or(c.abs(), |m| m.max(c.abs())))
        });
    let Some(max_abs) = valid_max else {
        return Ok(Vec::new());
    };
    // l > (2r − 1)c makes one forbidden edge cost more than any r allowed ones could save.
    let r = rows.min(cols) as f64;
    let c = max_abs + 1.0;
    let large = 2.0 * r * c + 1.0;
    let finite: Vec<f64> = costs
        .iter()
        .map(|&v| if v.is_finite() { v } else { large })
        .collect();
    let pairs = solve(finite, rows, cols)?;
    Ok(pairs
        .into_iter()
        .filter(|&(i, j)| costs[i * cols + j].is_finite())
        .collect())
}

fn check_shape(costs: &[f64], rows: usize, cols: usize) -> Result<()> {
    if rows.checked_mul(cols) != Some(costs.len()) {
        return Err(TrackError::Assignment {
            rows,
            cols,
            problem: format!("has {} entries, expected rows × cols", costs.len()),
        });
    }
    Ok(())
}

/// Solves a matrix already checked to be finite and non-empty.
pub(crate) fn solve(costs: Vec<f64>, rows: usize, cols: usize) -> Result<Vec<(usize, usize)>> {
    let (r, c) = lsap::solve(rows, cols, &costs, false).map_err(|e| TrackError::Assignment {
        rows,
        cols,
        problem: format!("solver failed ({e:?})"),
    })?;
    let mut pairs: Vec<(usize, usize)> = r.into_iter().zip(c).collect();
    pairs.sort_unstable();
    Ok(pairs)
}

/// Maximum-total-weight assignment for non-negative `weights` where zero-weight pairs do not
/// matter (they are discarded by the caller): pairs `(row, column)` sorted by row, possibly
/// including zero-weight pairs from components that could not avoid them.
///
/// The total weight decomposes over the connected components of the bipartite graph of
/// positive-weight pairs, so each component is solved on its own: most components of a
/// tracking frame are a single detection–track pair, and the dense solver's cubic cost only
/// applies to the few real conflicts.
pub(crate) fn maximise_positive_weight(
    weights: &[f64],
    rows: usize,
    cols: usize,
    scratch: &mut ComponentScratch,
) -> Vec<(usize, usize)> {
    let n = rows + cols;
    let parent = &mut scratch.parent;
    parent.clear();
    parent.extend(0..n);
    fn find(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    for r in 0..rows {
        for c in 0..cols {
            if weights[r * cols + c] > 0.0 {
                let (a, b) = (find(parent, r), find(parent, rows + c));
                if a != b {
                    parent[a.max(b)] = a.min(b);
                }
            }
        }
    }
    // Group rows and columns by component root.
    let members = &mut scratch.members;
    members.clear();
    for i in 0..n {
        let root = find(parent, i);
        members.push((root, i));
    }
    members.sort_unstable();
    let mut pairs = Vec::new();
    let mut start = 0;
    while start < members.len() {
        let root = members[start].0;
        let mut end = start;
        while end < members.len() && members[end].0 == root {
            end += 1;
        }
        let group = &members[start..end];
        start = end;
        let comp_rows: Vec<usize> = group.iter().map(|m| m.1).filter(|&i| i < rows).collect();
        let comp_cols: Vec<usize> = group
            .iter()
            .map(|m| m.1)
            .filter(|&i| i >= rows)
            .map(|i| i - rows)
            .collect();
        match (comp_rows.len(), comp_cols.len()) {
            (0, _) | (_, 0) => {}
            (1, 1) => pairs.push((comp_rows[0], comp_cols[0])),
            (nr, nc) => {
                let mut costs = Vec::with_capacity(nr * nc);
                for &r in &comp_rows {
                    for &c in &comp_cols {
                        costs.push(-weights[r * cols + c]);
                    }
                }
                // Finite, non-empty: the solver cannot fail; an error would only lose matches.
                for (i, j) in solve(costs, nr, nc).unwrap_or_default() {
                    pairs.push((comp_rows[i], comp_cols[j]));
                }
            }
        }
    }
    pairs.sort_unstable();
    pairs
}

/// Reusable buffers for [`maximise_positive_weight`].
#[derive(Debug, Clone, Default)]
pub(crate) struct ComponentScratch {
    parent: Vec<usize>,
    members: Vec<(usize, usize)>,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Exhaustive minimum over all injective maps of the smaller side, for checking optimality.
    fn brute_force_min(costs: &[f64], rows: usize, cols: usize) -> f64 {
        fn go(costs: &[f64], rows: usize, cols: usize, i: usize, used: &mut Vec<bool>) -> f64 {
            if i == rows {
                return 0.0;
            }
            let mut best = f64::INFINITY;
            for j in 0..cols {
                if !used[j] {
                    used[j] = true;
                    best = best.min(costs[i * cols + j] + go(costs, rows, cols, i + 1, used));
                    used[j] = false;
                }
            }
            best
        }
        if rows <= cols {
            go(costs, rows, cols, 0, &mut vec![false; cols])
        } else {
            let mut t = vec![0.0; rows * cols];
            for i in 0..rows {
                for j in 0..cols {
                    t[j * rows + i] = costs[i * cols + j];
                }
            }
            go(&t, cols, rows, 0, &mut vec![false; rows])
        }
    }

    #[test]
    fn matches_brute_force_on_random_rectangles() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..200 {
            let rows = rng.random_range(1..6);
            let cols = rng.random_range(1..6);
            let costs: Vec<f64> = (0..rows * cols)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let pairs = linear_sum_assignment(&costs, rows, cols).unwrap();
            assert_eq!(pairs.len(), rows.min(cols));
            let total: f64 = pairs.iter().map(|&(i, j)| costs[i * cols + j]).sum();
            assert!((total - brute_force_min(&costs, rows, cols)).abs() < 1e-12);
        }
    }

    #[test]
    fn components_give_the_global_optimum_on_sparse_weights() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut scratch = ComponentScratch::default();
        for _ in 0..300 {
            let rows = rng.random_range(1..7);
            let cols = rng.random_range(1..7);
            let w: Vec<f64> = (0..rows * cols)
                .map(|_| {
                    if rng.random_bool(0.3) {
                        rng.random_range(0.01..1.0)
                    } else {
                        0.0
                    }
                })
                .collect();
            let total = |p: &[(usize, usize)]| p.iter().map(|&(i, j)| w[i * cols + j]).sum::<f64>();
            let neg: Vec<f64> = w.iter().map(|v| -v).collect();
            let global = linear_sum_assignment(&neg, rows, cols).unwrap();
            let local = maximise_positive_weight(&w, rows, cols, &mut scratch);
            assert!((total(&global) - total(&local)).abs() < 1e-12);
            let positive = |p: &[(usize, usize)]| {
                let mut v: Vec<_> = p
                    .iter()
                    .copied()
                    .filter(|&(i, j)| w[i * cols + j] > 0.0)
                    .collect();
                v.sort_unstable();
                v
            };
            // Same positive pairs unless the optimum is tied.
            if positive(&global) != positive(&local) {
                assert!((total(&global) - total(&local)).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn tall_matrix_pairs_are_sorted_by_row() {
        let costs = [5.0, 1.0, 0.0, 9.0, 9.0, 9.0];
        assert_eq!(
            linear_sum_assignment(&costs, 3, 2).unwrap(),
            vec![(0, 1), (1, 0)]
        );
    }

    #[test]
    fn rejects_wrong_length_and_nan() {
        assert!(linear_sum_assignment(&[1.0, 2.0, 3.0], 2, 2).is_err());
        assert!(linear_sum_assignment(&[1.0, f64::NAN], 1, 2).is_err());
    }

    #[test]
    fn forbidden_entries_maximise_cardinality_first() {
        let nan = f64::NAN;
        // Cheapest is (0,0) alone (0.0) but two pairs (0,1)+(1,0) are possible and preferred.
        let costs = [0.0, 0.4, 0.3, nan];
        assert_eq!(
            assignment_allowing_forbidden(&costs, 2, 2).unwrap(),
            vec![(0, 1), (1, 0)]
        );
        assert!(
            assignment_allowing_forbidden(&[nan, nan], 1, 2)
                .unwrap()
                .is_empty()
        );
    }
}
