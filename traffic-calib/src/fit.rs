//! Fitting a homography to point correspondences: normalised DLT (Hartley), the closed-form
//! four-point solver that RANSAC samples with, and Levenberg–Marquardt on the transfer error.

use nalgebra::{Matrix2, Matrix3, SMatrix, SVector, SymmetricEigen, Vector3};

use crate::{CalibError, Homography, Point2};

/// Points whose triangle is flatter than this (twice its area over its longest edge squared) count
/// as collinear in a four-point fit.
const COLLINEAR_TRIPLE_TOL: f64 = 1e-6;
/// A point set whose second principal axis is shorter than this fraction of the first counts as
/// collinear.
const COLLINEAR_SPREAD_TOL: f64 = 1e-6;
/// The DLT system must have a one-dimensional null space: the second-smallest eigenvalue of AᵀA
/// (relative to the largest) must exceed this, else the solution is not unique.
const DLT_RANK_TOL: f64 = 1e-13;

/// Options of the Levenberg–Marquardt refinement.
const LM_MAX_ITERATIONS: usize = 50;

type Mat9 = SMatrix<f64, 9, 9>;
type Vec9 = SVector<f64, 9>;

/// Hartley's normalising similarity: centroid to the origin, mean distance √2.
pub(crate) fn normalising_transform(points: &[Point2<f64>]) -> Matrix3<f64> {
    let n = points.len() as f64;
    let (mut cx, mut cy) = (0.0, 0.0);
    for p in points {
        cx += p.x;
        cy += p.y;
    }
    cx /= n;
    cy /= n;
    let mean_dist = points
        .iter()
        .map(|p| (p.x - cx).hypot(p.y - cy))
        .sum::<f64>()
        / n;
    let s = if mean_dist > 0.0 {
        std::f64::consts::SQRT_2 / mean_dist
    } else {
        1.0
    };
    Matrix3::new(s, 0.0, -s * cx, 0.0, s, -s * cy, 0.0, 0.0, 1.0)
}

fn transform(t: &Matrix3<f64>, p: &Point2<f64>) -> Point2<f64> {
    // Similarity: no division needed.
    Point2::new(t[(0, 0)] * p.x + t[(0, 2)], t[(1, 1)] * p.y + t[(1, 2)])
}

fn check_inputs(src: &[Point2<f64>], dst: &[Point2<f64>]) -> Result<(), CalibError> {
    if src.len() != dst.len() {
        return Err(CalibError::LengthMismatch {
            what: "homography correspondences",
            left: src.len(),
            right: dst.len(),
        });
    }
    if src.len() < 4 {
        return Err(CalibError::TooFewPoints {
            what: "point correspondences for a homography",
            needed: 4,
            got: src.len(),
        });
    }
    check_finite_pairs(src, dst)?;
    Ok(())
}

/// Flatness of the triangle `a b c`: twice its area over its longest edge squared (0 = collinear).
pub(crate) fn flatness(a: &Point2<f64>, b: &Point2<f64>, c: &Point2<f64>) -> f64 {
    let (ab, ac, bc) = (b - a, c - a, c - b);
    let longest = ab
        .norm_squared()
        .max(ac.norm_squared())
        .max(bc.norm_squared());
    if longest == 0.0 {
        return 0.0;
    }
    (ab.x * ac.y - ab.y * ac.x).abs() / longest
}

/// Ratio of the minor to the major principal spread of a point set (0 = all on one line).
fn spread_ratio(points: &[Point2<f64>]) -> f64 {
    let n = points.len() as f64;
    let c = points
        .iter()
        .fold(nalgebra::Vector2::zeros(), |acc, p| acc + p.coords)
        / n;
    let mut s = Matrix2::zeros();
    for p in points {
        let d = p.coords - c;
        s += d * d.transpose();
    }
    let eig = s.symmetric_eigenvalues();
    let (lo, hi) = (eig.min(), eig.max());
    if hi <= 0.0 {
        return 0.0;
    }
    (lo.max(0.0) / hi).sqrt()
}

fn check_collinear(what: &'static str, points: &[Point2<f64>]) -> Result<(), CalibError> {
    let ratio = spread_ratio(points);
    if ratio < COLLINEAR_SPREAD_TOL {
        return Err(CalibError::Collinear { what, ratio });
    }
    if points.len() == 4 {
        for (i, j, k) in [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)] {
            let ratio = flatness(&points[i], &points[j], &points[k]);
            if ratio < COLLINEAR_TRIPLE_TOL {
                return Err(CalibError::Collinear { what, ratio });
            }
        }
    }
    Ok(())
}

/// Fails when the points are not all on the same side of `h`'s horizon.
pub(crate) fn check_orientation(h: &Homography, src: &[Point2<f64>]) -> Result<(), CalibError> {
    let positive = src.iter().filter(|p| h.depth_sign(**p) > 0.0).count();
    let flipped = positive.min(src.len() - positive);
    if flipped > 0 {
        return Err(CalibError::OrientationFlip {
            flipped,
            total: src.len(),
        });
    }
    Ok(())
}

/// Normalised DLT: returns the homography in normalised coordinates and the smallest and
/// second-smallest eigenvalues of AᵀA relative to the largest.
fn dlt_normalised(src: &[Point2<f64>], dst: &[Point2<f64>]) -> (Matrix3<f64>, f64) {
    let mut ata = Mat9::zeros();
    for (p, q) in src.iter().zip(dst) {
        let (x, y, u, v) = (p.x, p.y, q.x, q.y);
        let r1 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
        let r2 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
        for r in [r1, r2] {
            for a in 0..9 {
                if r[a] == 0.0 {
                    continue;
                }
                for b in a..9 {
                    ata[(a, b)] += r[a] * r[b];
                }
            }
        }
    }
    for a in 0..9 {
        for b in 0..a {
            ata[(a, b)] = ata[(b, a)];
        }
    }
    let eig = SymmetricEigen::new(ata);
    let mut order: [usize; 9] = std::array::from_fn(|i| i);
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let h = eig.eigenvectors.column(order[0]);
    let largest = eig.eigenvalues[order[8]].max(f64::MIN_POSITIVE);
    let second = eig.eigenvalues[order[1]] / largest;
    (
        Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]),
        second,
    )
}

/// The homography mapping the canonical projective basis e1, e2, e3, (1,1,1) onto four points.
fn basis_to_points(p: &[Point2<f64>; 4]) -> Option<Matrix3<f64>> {
    let m = Matrix3::new(
        p[0].x, p[1].x, p[2].x, p[0].y, p[1].y, p[2].y, 1.0, 1.0, 1.0,
    );
    let lambda = m.lu().solve(&Vector3::new(p[3].x, p[3].y, 1.0))?;
    Some(Matrix3::from_columns(&[
        m.column(0) * lambda[0],
        m.column(1) * lambda[1],
        m.column(2) * lambda[2],
    ]))
}

/// The exact homography through four correspondences (no degeneracy checks beyond solvability).
/// Used for RANSAC's minimal samples: two 3×3 solves instead of an SVD.
pub(crate) fn four_point(src: &[Point2<f64>; 4], dst: &[Point2<f64>; 4]) -> Option<Matrix3<f64>> {
    let a = basis_to_points(src)?;
    let b = basis_to_points(dst)?;
    let a_inv = a.try_inverse()?;
    Some(b * a_inv)
}

/// Levenberg–Marquardt on Σ |π(H pᵢ) − qᵢ|² (the forward transfer error) over the 9 entries of H
/// in normalised coordinates, starting from `h`. Returns the refined (normalised-frame) matrix.
fn lm_normalised(
    mut h: Matrix3<f64>,
    src: &[Point2<f64>],
    dst: &[Point2<f64>],
    weights: Option<&[f64]>,
) -> Matrix3<f64> {
    let weight = |i: usize| weights.map_or(1.0, |w| w[i]);
    let cost_of = |h: &Matrix3<f64>| -> f64 {
        let mut c = 0.0;
        for (i, (p, q)) in src.iter().zip(dst).enumerate() {
            let w = h[(2, 0)] * p.x + h[(2, 1)] * p.y + h[(2, 2)];
            let u = (h[(0, 0)] * p.x + h[(0, 1)] * p.y + h[(0, 2)]) / w;
            let v = (h[(1, 0)] * p.x + h[(1, 1)] * p.y + h[(1, 2)]) / w;
            c += weight(i) * ((u - q.x).powi(2) + (v - q.y).powi(2));
        }
        if c.is_finite() { c } else { f64::INFINITY }
    };
    h /= h.norm();
    let mut cost = cost_of(&h);
    let mut lambda = 1e-3;
    for _ in 0..LM_MAX_ITERATIONS {
        let mut jtj = Mat9::zeros();
        let mut jtr = Vec9::zeros();
        for (i, (p, q)) in src.iter().zip(dst).enumerate() {
            let wi = weight(i);
            let x = [p.x, p.y, 1.0];
            let w = h[(2, 0)] * x[0] + h[(2, 1)] * x[1] + h[(2, 2)];
            let iw = 1.0 / w;
            let u = (h[(0, 0)] * x[0] + h[(0, 1)] * x[1] + h[(0, 2)]) * iw;
            let v = (h[(1, 0)] * x[0] + h[(1, 1)] * x[1] + h[(1, 2)]) * iw;
            let mut ju = Vec9::zeros();
            let mut jv = Vec9::zeros();
            for k in 0..3 {
                ju[k] = x[k] * iw;
                ju[6 + k] = -u * x[k] * iw;
                jv[3 + k] = x[k] * iw;
                jv[6 + k] = -v * x[k] * iw;
            }
            let (ru, rv) = (u - q.x, v - q.y);
            jtj.syger(wi, &ju, &ju, 1.0);
            jtj.syger(wi, &jv, &jv, 1.0);
            jtr += (ju * ru + jv * rv) * wi;
        }
        jtj.fill_upper_triangle_with_lower_triangle();
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj;
            for k in 0..9 {
                // Marquardt scaling plus a small constant keeps the gauge direction (scaling of
                // H, along which the cost is flat) from making the system singular.
                a[(k, k)] += lambda * (jtj[(k, k)] + 1e-9);
            }
            let Some(chol) = a.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let delta = chol.solve(&(-jtr));
            let step = Matrix3::new(
                delta[0], delta[1], delta[2], delta[3], delta[4], delta[5], delta[6], delta[7],
                delta[8],
            );
            let mut candidate = h + step;
            candidate /= candidate.norm();
            let new_cost = cost_of(&candidate);
            if new_cost < cost {
                let rel = (cost - new_cost) / cost.max(f64::MIN_POSITIVE);
                h = candidate;
                cost = new_cost;
                lambda = (lambda * 0.1).max(1e-12);
                improved = rel > 1e-12;
                break;
            }
            lambda *= 10.0;
        }
        if !improved || cost == 0.0 {
            break;
        }
    }
    h
}

fn normalise_all(points: &[Point2<f64>], t: &Matrix3<f64>) -> Vec<Point2<f64>> {
    points.iter().map(|p| transform(t, p)).collect()
}

fn denormalise(
    h_n: &Matrix3<f64>,
    t_src: &Matrix3<f64>,
    t_dst: &Matrix3<f64>,
) -> Option<Matrix3<f64>> {
    // T_dst⁻¹ of a similarity in closed form.
    let s = t_dst[(0, 0)];
    let t_dst_inv = Matrix3::new(
        1.0 / s,
        0.0,
        -t_dst[(0, 2)] / s,
        0.0,
        1.0 / s,
        -t_dst[(1, 2)] / s,
        0.0,
        0.0,
        1.0,
    );
    let m = t_dst_inv * h_n * t_src;
    m.iter().all(|v| v.is_finite()).then_some(m)
}

impl Homography {
    /// Fits `G` with `G·srcᵢ ≈ dstᵢ` by the normalised direct linear transform (Hartley): the
    /// algebraic least-squares solution, exact for exact correspondences.
    ///
    /// Fails with a typed error on fewer than 4 pairs, non-finite coordinates, (near-)collinear
    /// points, a non-unique solution, points on both sides of the fitted horizon
    /// ([`CalibError::OrientationFlip`]) or a singular result.
    pub fn from_correspondences(
        src: &[Point2<f64>],
        dst: &[Point2<f64>],
    ) -> Result<Self, CalibError> {
        check_inputs(src, dst)?;
        check_collinear("source points", src)?;
        check_collinear("target points", dst)?;
        let (t_src, t_dst) = (normalising_transform(src), normalising_transform(dst));
        let (src_n, dst_n) = (normalise_all(src, &t_src), normalise_all(dst, &t_dst));
        let (h_n, second) = dlt_normalised(&src_n, &dst_n);
        if second < DLT_RANK_TOL {
            return Err(CalibError::Collinear {
                what: "correspondences (the linear system has no unique solution)",
                ratio: second.max(0.0).sqrt(),
            });
        }
        let m = denormalise(&h_n, &t_src, &t_dst)
            .ok_or_else(|| CalibError::NonFinite("DLT result".into()))?;
        let h = Homography::from_matrix(m)?;
        check_orientation(&h, src)?;
        Ok(h)
    }

    /// Fits `G` by normalised DLT, then refines it by Levenberg–Marquardt on the geometric
    /// transfer error Σ |G·srcᵢ − dstᵢ|² (the maximum-likelihood estimate for Gaussian noise on
    /// the target points). Same errors as [`Homography::from_correspondences`].
    pub fn fit(src: &[Point2<f64>], dst: &[Point2<f64>]) -> Result<Self, CalibError> {
        Self::from_correspondences(src, dst)?.refine(src, dst)
    }

    /// Refines this homography by Levenberg–Marquardt on the transfer error of the given pairs.
    /// Keeps the starting point if refinement would not lower the error.
    pub fn refine(&self, src: &[Point2<f64>], dst: &[Point2<f64>]) -> Result<Self, CalibError> {
        self.refine_weighted(src, dst, None)
    }

    /// [`Homography::refine`] with a non-negative weight per pair (weighted least squares).
    pub(crate) fn refine_weighted(
        &self,
        src: &[Point2<f64>],
        dst: &[Point2<f64>],
        weights: Option<&[f64]>,
    ) -> Result<Self, CalibError> {
        check_inputs(src, dst)?;
        let (t_src, t_dst) = (normalising_transform(src), normalising_transform(dst));
        let (src_n, dst_n) = (normalise_all(src, &t_src), normalise_all(dst, &t_dst));
        // Starting point in the normalised frame: T_dst · G · T_src⁻¹.
        let s = t_src[(0, 0)];
        let t_src_inv = Matrix3::new(
            1.0 / s,
            0.0,
            -t_src[(0, 2)] / s,
            0.0,
            1.0 / s,
            -t_src[(1, 2)] / s,
            0.0,
            0.0,
            1.0,
        );
        let h0 = t_dst * self.matrix() * t_src_inv;
        let h_n = lm_normalised(h0, &src_n, &dst_n, weights);
        let m = denormalise(&h_n, &t_src, &t_dst)
            .ok_or_else(|| CalibError::NonFinite("Levenberg–Marquardt result".into()))?;
        let refined = Homography::from_matrix(m)?;
        check_orientation(&refined, src)?;
        Ok(refined)
    }

    /// The transfer error `|G·src − dst|` in target units; infinite when `src` maps to infinity.
    pub fn transfer_error(&self, src: Point2<f64>, dst: Point2<f64>) -> f64 {
        self.apply(src).map_or(f64::INFINITY, |p| (p - dst).norm())
    }

    /// The Jacobian ∂G(p)/∂p (2×2, rows = output x, y) of the mapping at `p`: how a small
    /// displacement of the input moves the output, e.g. to propagate pixel noise to metres.
    pub fn jacobian(&self, p: Point2<f64>) -> Result<Matrix2<f64>, CalibError> {
        let h = self.matrix();
        let q = self.apply(p)?;
        let w = h[(2, 0)] * p.x + h[(2, 1)] * p.y + h[(2, 2)];
        Ok(Matrix2::new(
            (h[(0, 0)] - q.x * h[(2, 0)]) / w,
            (h[(0, 1)] - q.x * h[(2, 1)]) / w,
            (h[(1, 0)] - q.y * h[(2, 0)]) / w,
            (h[(1, 1)] - q.y * h[(2, 1)]) / w,
        ))
    }
}

/// Fails with the index of the first source or target point that has a NaN or infinite coordinate.
pub(crate) fn check_finite_pairs(
    src: &[Point2<f64>],
    dst: &[Point2<f64>],
) -> Result<(), CalibError> {
    for (what, set) in [("source point", src), ("target point", dst)] {
        if let Some((index, p)) = set
            .iter()
            .enumerate()
            .find(|(_, p)| !(p.x.is_finite() && p.y.is_finite()))
        {
            return Err(CalibError::NonFinitePoint {
                what,
                index,
                x: p.x,
                y: p.y,
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn ground_truth() -> Homography {
        Homography::from_matrix(Matrix3::new(
            1.2, 0.3, 15.0, -0.1, 0.9, 40.0, 2e-4, 8e-4, 1.0,
        ))
        .unwrap()
    }

    fn grid() -> Vec<Point2<f64>> {
        (0..5)
            .flat_map(|i| {
                (0..4).map(move |j| Point2::new(40.0 + 150.0 * i as f64, 30.0 + 120.0 * j as f64))
            })
            .collect()
    }

    #[test]
    fn four_exact_pairs_recover_the_matrix() {
        let g = ground_truth();
        let src = [
            Point2::new(0.0, 0.0),
            Point2::new(640.0, 0.0),
            Point2::new(640.0, 480.0),
            Point2::new(0.0, 480.0),
        ];
        let dst: Vec<_> = src.iter().map(|p| g.apply(*p).unwrap()).collect();
        let fit = Homography::from_correspondences(&src, &dst).unwrap();
        assert_relative_eq!(
            fit.matrix_h33().unwrap(),
            g.matrix_h33().unwrap(),
            max_relative = 1e-9
        );
        let m = four_point(&src, &[dst[0], dst[1], dst[2], dst[3]]).unwrap();
        let fast = Homography::from_matrix(m).unwrap();
        assert_relative_eq!(
            fast.matrix_h33().unwrap(),
            g.matrix_h33().unwrap(),
            max_relative = 1e-9
        );
    }

    #[test]
    fn degenerate_inputs_are_typed_errors() {
        let p = |x, y| Point2::new(x, y);
        let three = [p(0.0, 0.0), p(1.0, 0.0), p(0.0, 1.0)];
        assert!(matches!(
            Homography::from_correspondences(&three, &three),
            Err(CalibError::TooFewPoints {
                needed: 4,
                got: 3,
                ..
            })
        ));
        let line = [
            p(0.0, 0.0),
            p(1.0, 1.0),
            p(2.0, 2.0),
            p(3.0, 3.0),
            p(4.0, 4.0),
        ];
        let ok = [
            p(0.0, 0.0),
            p(1.0, 0.0),
            p(0.0, 1.0),
            p(1.0, 1.0),
            p(2.0, 3.0),
        ];
        assert!(matches!(
            Homography::from_correspondences(&line, &ok),
            Err(CalibError::Collinear { .. })
        ));
        // Three of four on a line.
        let tri = [p(0.0, 0.0), p(1.0, 0.0), p(2.0, 0.0), p(0.0, 1.0)];
        assert!(matches!(
            Homography::fit(&tri, &ok[..4]),
            Err(CalibError::Collinear { .. })
        ));
        // A pair of swapped targets: the only exact homography folds the quad over its horizon.
        let square = [p(0.0, 0.0), p(1.0, 0.0), p(1.0, 1.0), p(0.0, 1.0)];
        let bow_tie = [p(0.0, 0.0), p(1.0, 0.0), p(0.0, 1.0), p(1.0, 1.0)];
        assert!(matches!(
            Homography::from_correspondences(&square, &bow_tie),
            Err(CalibError::OrientationFlip { .. })
        ));
        let nan = [p(0.0, 0.0), p(1.0, 0.0), p(1.0, f64::NAN), p(0.0, 1.0)];
        assert!(matches!(
            Homography::fit(&nan, &square),
            Err(CalibError::NonFinitePoint { index: 2, .. })
        ));
        assert!(matches!(
            Homography::fit(&square, &square[..3]),
            Err(CalibError::LengthMismatch { .. })
        ));
    }

    #[test]
    fn lm_lowers_the_transfer_error_of_noisy_pairs() {
        let g = ground_truth();
        let src = grid();
        // Deterministic pseudo-noise of ±1.5 px on the targets.
        let dst: Vec<_> = src
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let q = g.apply(*p).unwrap();
                let a = (i as f64 * 2.399).sin() * 1.5;
                let b = (i as f64 * 1.731).cos() * 1.5;
                Point2::new(q.x + a, q.y + b)
            })
            .collect();
        let sse = |h: &Homography| -> f64 {
            src.iter()
                .zip(&dst)
                .map(|(p, q)| h.transfer_error(*p, *q).powi(2))
                .sum()
        };
        let dlt = Homography::from_correspondences(&src, &dst).unwrap();
        let lm = Homography::fit(&src, &dst).unwrap();
        assert!(sse(&lm) <= sse(&dlt), "{} > {}", sse(&lm), sse(&dlt));
        // Gradient of the cost vanishes at the optimum: perturbing any entry raises it.
        let m = lm.matrix_h33().unwrap();
        for k in 0..8 {
            for eps in [1e-6, -1e-6] {
                let mut p = m;
                p[k] += eps * m[k].abs().max(1e-3);
                let h = Homography::from_matrix(p).unwrap();
                assert!(sse(&h) >= sse(&lm) * (1.0 - 1e-9));
            }
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let g = ground_truth();
        let p = Point2::new(320.0, 200.0);
        let j = g.jacobian(p).unwrap();
        let e = 1e-4;
        for (c, d) in [(0, Point2::new(e, 0.0)), (1, Point2::new(0.0, e))] {
            let plus = g.apply(p + d.coords).unwrap();
            let minus = g.apply(p - d.coords).unwrap();
            let fd = (plus - minus) / (2.0 * e);
            assert_relative_eq!(j[(0, c)], fd.x, max_relative = 1e-6);
            assert_relative_eq!(j[(1, c)], fd.y, max_relative = 1e-6);
        }
    }

    fn well_conditioned() -> impl Strategy<Value = Homography> {
        (
            0.5..2.0f64,
            -0.3..0.3f64,
            -200.0..200.0f64,
            -0.3..0.3f64,
            0.5..2.0f64,
            -200.0..200.0f64,
            -5e-4..5e-4f64,
            -5e-4..5e-4f64,
        )
            .prop_map(|(a, b, c, d, e, f, g, h)| {
                Homography::from_matrix(Matrix3::new(a, b, c, d, e, f, g, h, 1.0)).unwrap()
            })
    }

    fn point_set() -> impl Strategy<Value = Vec<Point2<f64>>> {
        prop::collection::vec((0.0..640.0f64, 0.0..480.0f64), 6..30)
            .prop_map(|v| v.into_iter().map(|(x, y)| Point2::new(x, y)).collect())
    }

    proptest! {
        #[test]
        fn apply_then_apply_inverse_returns_the_points(g in well_conditioned(), pts in point_set()) {
            for p in &pts {
                let q = g.apply(*p).unwrap();
                let back = g.apply_inverse(q).unwrap();
                let scale = p.coords.norm().max(1.0);
                prop_assert!((back - p).norm() <= 1e-6 * scale, "{p:?} -> {back:?}");
            }
        }

        #[test]
        fn dlt_on_exact_pairs_recovers_g(g in well_conditioned(), pts in point_set()) {
            prop_assume!(spread_ratio(&pts) > 0.05);
            let dst: Vec<_> = pts.iter().map(|p| g.apply(*p).unwrap()).collect();
            let fit = Homography::from_correspondences(&pts, &dst).unwrap();
            let (a, b) = (fit.matrix_h33().unwrap(), g.matrix_h33().unwrap());
            for k in 0..9 {
                // Relative to the entry's own size, with the matrix scale as the floor for the
                // tiny perspective entries.
                let tol = 1e-6 * b[k].abs().max(1e-3);
                prop_assert!((a[k] - b[k]).abs() <= tol, "entry {k}: {} vs {}", a[k], b[k]);
            }
        }
    }
}
