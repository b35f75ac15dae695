//! Descriptor matching: exact nearest neighbours over SIFT (128-D) or XFeat (64-D) descriptors,
//! Lowe's ratio test
//! and the mutual (cross) check [§Feature Matching].
//!
//! The nearest-neighbour search is exact and brute force, but written as a matrix product
//! `|q − t|² = |q|² + |t|² − 2 q·t`: the dot products go through faer's blocked SGEMM (SIMD
//! chosen at run time), which is several times faster than a loop of distance evaluations and
//! needs no index; both directions of the mutual check come out of one pass. (faer measured
//! 1.24× faster than nalgebra → matrixmultiply on a SIFT tile against 8000 satellite
//! descriptors, 1.14× on XFeat's 64-D: `cargo bench -p benches --bench linalg`.)

use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

#[cfg(test)]
use super::features::DESCRIPTOR_LEN;
use super::features::Features;

/// Query descriptors per block of the product (bounds the block's memory at 4·256·n bytes).
const TILE: usize = 256;

/// Matching settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatchOptions {
    /// Lowe's ratio: keep a match when its distance is below `ratio` × the second-best
    /// distance (on true, not squared, distances). 1.0 disables the test.
    pub ratio: f32,
    /// Keep only mutual nearest neighbours.
    pub mutual: bool,
}

impl Default for MatchOptions {
    fn default() -> Self {
        Self {
            ratio: 0.8,
            mutual: true,
        }
    }
}

/// A tentative correspondence between keypoint `query` of one set and `train` of the other.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Match {
    /// Index into the query features.
    pub query: usize,
    /// Index into the train features.
    pub train: usize,
    /// Descriptor distance (Euclidean, 0..255-scaled descriptors).
    pub distance: f32,
    /// Distance divided by the second-best distance (1.0 when there was no second candidate).
    pub ratio: f32,
}

struct Block {
    row_best: Vec<(u32, f32, f32)>,
    col_best: Vec<(f32, u32)>,
}

fn norms(d: &[f32], dim: usize) -> Vec<f32> {
    d.chunks_exact(dim)
        .map(|r| r.iter().map(|v| v * v).sum())
        .collect()
}

/// Matches `query` against `train`: each query's nearest train descriptor, kept if it passes
/// the ratio test and (optionally) the mutual check. With the mutual check each train keypoint
/// is used at most once, which also removes the duplicates ASIFT produces when one physical
/// point is found in several simulated views. Sorted by query index.
pub fn match_features(query: &Features, train: &Features, options: &MatchOptions) -> Vec<Match> {
    let (nq, nt) = (query.len(), train.len());
    let dim = query.dimension();
    if nq == 0 || nt == 0 || train.dimension() != dim {
        return Vec::new();
    }
    let tn = norms(train.descriptors(), dim);
    let qn = norms(query.descriptors(), dim);
    // Row-major n×dim is column-major dim×n: the train matrix needs no copy.
    let t = MatRef::from_column_major_slice(train.descriptors(), dim, nt);
    let blocks: Vec<Block> = (0..nq.div_ceil(TILE))
        .into_par_iter()
        .map(|b| {
            let i0 = b * TILE;
            let m = TILE.min(nq - i0);
            let q = MatRef::from_row_major_slice(
                &query.descriptors()[i0 * dim..(i0 + m) * dim],
                m,
                dim,
            );
            let mut s = vec![0.0f32; m * nt];
            faer::linalg::matmul::matmul(
                MatMut::from_column_major_slice_mut(&mut s, m, nt),
                Accum::Replace,
                q,
                t,
                1.0,
                Par::Seq,
            );
            let mut row_best = vec![(u32::MAX, f32::MAX, f32::MAX); m];
            let mut col_best = vec![(f32::MAX, u32::MAX); nt];
            // Column-major: walk each train column's contiguous run of queries.
            for (j, col) in s.chunks_exact(m).enumerate() {
                let tj = tn[j];
                let cb = &mut col_best[j];
                for (i, &dot) in col.iter().enumerate() {
                    let d = (qn[i0 + i] + tj - 2.0 * dot).max(0.0);
                    let rb = &mut row_best[i];
                    if d < rb.1 {
                        rb.2 = rb.1;
                        rb.1 = d;
                        rb.0 = j as u32;
                    } else if d < rb.2 {
                        rb.2 = d;
                    }
                    if d < cb.0 {
                        *cb = (d, (i0 + i) as u32);
                    }
                }
            }
            Block { row_best, col_best }
        })
        .collect();
    let mut col_best = vec![(f32::MAX, u32::MAX); nt];
    for b in &blocks {
        for (c, &bc) in col_best.iter_mut().zip(&b.col_best) {
            if bc.0 < c.0 {
                *c = bc;
            }
        }
    }
    let ratio2 = options.ratio * options.ratio;
    let mut out = Vec::new();
    for (bi, b) in blocks.iter().enumerate() {
        for (k, &(j, best, second)) in b.row_best.iter().enumerate() {
            let i = bi * TILE + k;
            if j == u32::MAX {
                continue;
            }
            let has_second = second < f32::MAX;
            if options.ratio < 1.0 && has_second && best >= ratio2 * second {
                continue;
            }
            if options.mutual && col_best[j as usize].1 as usize != i {
                continue;
            }
            out.push(Match {
                query: i,
                train: j as usize,
                distance: best.sqrt(),
                ratio: if has_second && second > 0.0 {
                    (best / second).sqrt()
                } else {
                    1.0
                },
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::auto::features::Keypoint;

    fn features(desc: &[[f32; 2]]) -> Features {
        let kp = Keypoint {
            x: 0.0,
            y: 0.0,
            size: 1.0,
            angle_deg: 0.0,
            response: 0.0,
            view: 0,
        };
        let mut d = Vec::new();
        for v in desc {
            let mut row = [0f32; DESCRIPTOR_LEN];
            row[0] = v[0];
            row[1] = v[1];
            d.extend_from_slice(&row);
        }
        Features::new(vec![kp; desc.len()], d).unwrap()
    }

    /// The exact brute-force answer the product form must reproduce.
    fn brute(q: &Features, t: &Features, i: usize) -> (usize, f32, f32) {
        let mut d: Vec<(f32, usize)> = (0..t.len())
            .map(|j| {
                let s: f32 = q
                    .descriptor(i)
                    .iter()
                    .zip(t.descriptor(j))
                    .map(|(a, b)| (a - b) * (a - b))
                    .sum();
                (s, j)
            })
            .collect();
        d.sort_by(|a, b| a.0.total_cmp(&b.0));
        (d[0].1, d[0].0.sqrt(), d[1].0.sqrt())
    }

    #[test]
    fn ratio_and_mutual_checks() {
        let train = features(&[[0.0, 0.0], [100.0, 0.0], [0.0, 100.0]]);
        // q0 is clearly t1; q1 is ambiguous between t0 and t2; q2 also near t1 but farther.
        let query = features(&[[98.0, 1.0], [50.0, 49.0], [90.0, 10.0]]);
        let all = match_features(
            &query,
            &train,
            &MatchOptions {
                ratio: 1.0,
                mutual: false,
            },
        );
        assert_eq!(all.len(), 3);
        let strict = match_features(&query, &train, &MatchOptions::default());
        assert_eq!(strict.len(), 1);
        assert_eq!((strict[0].query, strict[0].train), (0, 1));
        let (j, d1, d2) = brute(&query, &train, 0);
        assert_eq!(j, 1);
        assert!((strict[0].distance - d1).abs() < 1e-2);
        assert!((strict[0].ratio - d1 / d2).abs() < 1e-4);
    }

    #[test]
    fn product_form_agrees_with_brute_force_across_blocks() {
        // Pseudo-random descriptors (LCG), more queries than one block.
        let mut state = 12345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 33) % 256) as f32
        };
        let mk = |n: usize, next: &mut dyn FnMut() -> f32| {
            let kp = Keypoint {
                x: 0.0,
                y: 0.0,
                size: 1.0,
                angle_deg: 0.0,
                response: 0.0,
                view: 0,
            };
            let d: Vec<f32> = (0..n * DESCRIPTOR_LEN).map(|_| next()).collect();
            Features::new(vec![kp; n], d).unwrap()
        };
        let q = mk(300, &mut next);
        let t = mk(40, &mut next);
        let m = match_features(
            &q,
            &t,
            &MatchOptions {
                ratio: 1.0,
                mutual: false,
            },
        );
        assert_eq!(m.len(), 300);
        for mm in &m {
            let (j, d1, _) = brute(&q, &t, mm.query);
            assert_eq!(mm.train, j, "query {}", mm.query);
            assert!((mm.distance - d1).abs() < 0.05 * d1.max(1.0) / 100.0 + 0.05);
        }
    }
}
