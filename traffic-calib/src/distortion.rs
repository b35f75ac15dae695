use nalgebra::{Matrix2, Point2};
use serde::{Deserialize, Serialize};

use crate::CalibError;

/// Radial lens distortion as SPEC.md states it (paper eq. Radial1–Radial4, with the centre added
/// back): a distorted (observed) pixel `p` is corrected to
/// `c + (p − c)(1 + k1 r² + k2 r⁴)`, where `r = |p − c| / diagonal`.
///
/// Correcting is closed form; producing the distorted pixel of a corrected one (what a camera with
/// this lens records) is iterative.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RadialDistortion {
    /// Centre of distortion in pixels (usually the image centre).
    pub centre: [f64; 2],
    /// Quadratic coefficient.
    pub k1: f64,
    /// Quartic coefficient.
    pub k2: f64,
    /// The length (pixels) that normalises the radius: the image diagonal.
    pub diagonal: f64,
}

impl RadialDistortion {
    /// No distortion, for an image of the given size.
    pub fn none(width: u32, height: u32) -> Self {
        Self::centred(width, height, 0.0, 0.0)
    }

    /// Distortion about the centre of a `width`×`height` image, radius normalised by its diagonal.
    pub fn centred(width: u32, height: u32, k1: f64, k2: f64) -> Self {
        let (w, h) = (f64::from(width), f64::from(height));
        Self {
            centre: [w / 2.0, h / 2.0],
            k1,
            k2,
            diagonal: w.hypot(h),
        }
    }

    /// Checks that all parameters are finite and the diagonal positive.
    pub fn validate(&self) -> Result<(), CalibError> {
        let finite = self.centre.iter().all(|v| v.is_finite())
            && self.k1.is_finite()
            && self.k2.is_finite()
            && self.diagonal.is_finite();
        if !finite {
            return Err(CalibError::InvalidDistortion(format!(
                "non-finite parameter in {self:?}"
            )));
        }
        if self.diagonal <= 0.0 {
            return Err(CalibError::InvalidDistortion(format!(
                "normalising diagonal must be positive, got {}",
                self.diagonal
            )));
        }
        Ok(())
    }

    /// True when `k1 = k2 = 0`.
    pub fn is_identity(&self) -> bool {
        self.k1 == 0.0 && self.k2 == 0.0
    }

    #[inline]
    fn factor(&self, r2: f64) -> f64 {
        1.0 + self.k1 * r2 + self.k2 * r2 * r2
    }

    /// Corrects an observed (distorted) pixel: the closed-form model.
    #[inline]
    pub fn undistort(&self, p: Point2<f64>) -> Point2<f64> {
        let (dx, dy) = (p.x - self.centre[0], p.y - self.centre[1]);
        let r2 = (dx * dx + dy * dy) / (self.diagonal * self.diagonal);
        let f = self.factor(r2);
        Point2::new(self.centre[0] + dx * f, self.centre[1] + dy * f)
    }

    /// ∂undistort/∂p at an observed pixel (2×2).
    pub fn undistort_jacobian(&self, p: Point2<f64>) -> Matrix2<f64> {
        let (dx, dy) = (p.x - self.centre[0], p.y - self.centre[1]);
        let d2 = self.diagonal * self.diagonal;
        let r2 = (dx * dx + dy * dy) / d2;
        let f = self.factor(r2);
        // d f / d(dx) = (k1 + 2 k2 r²) · 2 dx / D².
        let g = (self.k1 + 2.0 * self.k2 * r2) * 2.0 / d2;
        Matrix2::new(f + dx * g * dx, dx * g * dy, dy * g * dx, f + dy * g * dy)
    }

    /// The observed (distorted) pixel whose correction is `q`: the distorted point is
    /// `c + m·(q − c)` with `m·(1 + k1 m²ρ² + k2 m⁴ρ⁴) = 1` (`ρ = |q − c| / diagonal`). Fails when
    /// that has no solution on the model's invertible branch (strong distortion far out, where
    /// the model folds over).
    #[inline]
    pub fn distort(&self, q: Point2<f64>) -> Result<Point2<f64>, CalibError> {
        if self.is_identity() {
            return Ok(q);
        }
        let (k1, k2) = (self.k1, self.k2);
        let (qx, qy) = (q.x - self.centre[0], q.y - self.centre[1]);
        // The reciprocal does not wait for `q`: off the chain of dependent operations.
        let inv_d2 = 1.0 / (self.diagonal * self.diagonal);
        let t = (qx * qx + qy * qy) * inv_d2;
        // Solving for the scale m rather than the distorted radius needs no square root. Start
        // from the series estimate, then Halley steps (cubic convergence, one division each):
        // one step reaches rounding. Strong distortion takes more, or the plain iteration.
        let mut m = self.scale_estimate(t);
        for _ in 0..4 {
            let m2t = m * m * t;
            let h = m * self.factor(m2t) - 1.0;
            let dh = 1.0 + 3.0 * k1 * m2t + 5.0 * k2 * m2t * m2t;
            // On the branch where the model is invertible (increasing in m) only.
            if !(dh > 1e-9 && dh.is_finite() && m > 0.0) {
                break;
            }
            if h.abs() <= 1e-14 {
                return Ok(Point2::new(
                    self.centre[0] + qx * m,
                    self.centre[1] + qy * m,
                ));
            }
            let ddh = m * t * (6.0 * k1 + 20.0 * k2 * m2t);
            let denom = 2.0 * dh * dh - h * ddh;
            if denom.is_nan() || denom <= 0.0 {
                break;
            }
            m -= 2.0 * h * dh / denom;
        }
        self.distort_slow(q)
    }

    /// [`RadialDistortion::distort`] of `N` points at once, with the same results: each point's
    /// series start and one Halley step are computed for all points together, without a branch
    /// (so the compiler can run them in vector lanes); a point that step leaves unsettled
    /// (strong distortion, or beyond the invertible branch) goes through `distort` on its own.
    pub fn distort_batch<const N: usize>(
        &self,
        q: [Point2<f64>; N],
    ) -> Result<[Point2<f64>; N], CalibError> {
        if self.is_identity() {
            return Ok(q);
        }
        let (k1, k2) = (self.k1, self.k2);
        let inv_d2 = 1.0 / (self.diagonal * self.diagonal);
        let mut out = q;
        let mut settled = [false; N];
        for i in 0..N {
            // The operations of `distort`'s first two rounds, in its order, so the values agree
            // to the bit.
            let (qx, qy) = (q[i].x - self.centre[0], q[i].y - self.centre[1]);
            let t = (qx * qx + qy * qy) * inv_d2;
            let m0 = self.scale_estimate(t);
            let m2t = m0 * m0 * t;
            let h0 = m0 * self.factor(m2t) - 1.0;
            let dh0 = 1.0 + 3.0 * k1 * m2t + 5.0 * k2 * m2t * m2t;
            let ok0 = dh0 > 1e-9 && dh0.is_finite() && m0 > 0.0;
            let ddh0 = m0 * t * (6.0 * k1 + 20.0 * k2 * m2t);
            let denom = 2.0 * dh0 * dh0 - h0 * ddh0;
            let m1 = m0 - 2.0 * h0 * dh0 / denom;
            let m2t = m1 * m1 * t;
            let h1 = m1 * self.factor(m2t) - 1.0;
            let dh1 = 1.0 + 3.0 * k1 * m2t + 5.0 * k2 * m2t * m2t;
            let ok1 = dh1 > 1e-9 && dh1.is_finite() && m1 > 0.0;
            let done0 = ok0 & (h0.abs() <= 1e-14);
            let done1 = ok0 & (denom > 0.0) & ok1 & (h1.abs() <= 1e-14);
            let m = if done0 { m0 } else { m1 };
            settled[i] = done0 | done1;
            out[i] = Point2::new(self.centre[0] + qx * m, self.centre[1] + qy * m);
        }
        for i in 0..N {
            if !settled[i] {
                out[i] = self.distort(q[i])?;
            }
        }
        Ok(out)
    }

    /// A closed-form estimate of [`RadialDistortion::distort`] of `N` points, without
    /// iteration: for points that fall inside the image, within 0.05 px for |k1| ≤ 0.1,
    /// |k2| ≤ 0.02 (most lenses) and within about 2 px for |k1| ≤ 0.3. For ordering points or
    /// testing where they fall, e.g. which corner of a projected shape is outermost in the
    /// recorded image; not for output.
    #[inline]
    pub fn distort_estimate_batch<const N: usize>(&self, q: [Point2<f64>; N]) -> [Point2<f64>; N] {
        let inv_d2 = 1.0 / (self.diagonal * self.diagonal);
        q.map(|q| {
            let (qx, qy) = (q.x - self.centre[0], q.y - self.centre[1]);
            let m = self.scale_estimate((qx * qx + qy * qy) * inv_d2);
            Point2::new(self.centre[0] + qx * m, self.centre[1] + qy * m)
        })
    }

    /// The distorted point's scale `m` (see [`RadialDistortion::distort`]) for `t = ρ²`: the
    /// series of the inverse model (Lagrange inversion, 1 − k1 t + (3k1² − k2) t² + …, off by
    /// O(k1⁴ t⁴)); where that series fails (strong distortion), one fixed-point step.
    #[inline]
    fn scale_estimate(&self, t: f64) -> f64 {
        let (k1, k2) = (self.k1, self.k2);
        let m = 1.0
            + t * (-k1 + t * ((3.0 * k1 * k1 - k2) + t * (8.0 * k1 * k2 - 12.0 * k1 * k1 * k1)));
        if m > 0.0 && m < 2.0 {
            m
        } else {
            1.0 / self.factor(t)
        }
    }

    /// [`RadialDistortion::distort`] for the cases its fast path does not settle: Newton's
    /// method on the radius from the undistorted radius, with a strict acceptance test.
    #[cold]
    fn distort_slow(&self, q: Point2<f64>) -> Result<Point2<f64>, CalibError> {
        let (qx, qy) = (q.x - self.centre[0], q.y - self.centre[1]);
        // Work in normalised radius: find s ≥ 0 with s·(1 + k1 s² + k2 s⁴) = ρ.
        let rho = qx.hypot(qy) / self.diagonal;
        if rho == 0.0 {
            return Ok(q);
        }
        let mut s = rho;
        for _ in 0..50 {
            let s2 = s * s;
            let g = s * self.factor(s2) - rho;
            let dg = 1.0 + 3.0 * self.k1 * s2 + 5.0 * self.k2 * s2 * s2;
            if dg <= 1e-9 || !dg.is_finite() {
                break;
            }
            let step = g / dg;
            s -= step;
            if s < 0.0 || !s.is_finite() {
                break;
            }
            if step.abs() < 1e-15 * rho.max(1.0) {
                let f = self.factor(s * s);
                return Ok(Point2::new(
                    self.centre[0] + qx / f,
                    self.centre[1] + qy / f,
                ));
            }
        }
        // Accept a converged-enough iterate, reject anything else.
        let s2 = s * s;
        let f = self.factor(s2);
        if s >= 0.0 && f > 0.0 && ((s * f - rho).abs() <= 1e-12 * rho.max(1.0)) {
            return Ok(Point2::new(
                self.centre[0] + qx / f,
                self.centre[1] + qy / f,
            ));
        }
        Err(CalibError::DistortionNotInvertible { x: q.x, y: q.y })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn distort_undistort_round_trip(
            x in 0.0..1280.0f64, y in 0.0..720.0f64,
            k1 in -0.3..0.3f64, k2 in -0.05..0.05f64,
        ) {
            let d = RadialDistortion::centred(1280, 720, k1, k2);
            let p = Point2::new(x, y);
            let back = d.distort(d.undistort(p)).unwrap();
            prop_assert!((back - p).norm() < 1e-6, "{p:?} -> {back:?}");
        }

        #[test]
        fn distorted_points_undistort_back_and_match_the_radius_iteration(
            x in -200.0..1480.0f64, y in -200.0..920.0f64,
            k1 in -0.3..0.3f64, k2 in -0.05..0.05f64,
        ) {
            // The fast path (Newton on the scale) against the plain iteration on the radius,
            // over lenses from strong barrel to strong pincushion and points beyond the image.
            let d = RadialDistortion::centred(1280, 720, k1, k2);
            let q = Point2::new(x, y);
            match (d.distort(q), d.distort_slow(q)) {
                (Ok(fast), Ok(slow)) => {
                    prop_assert!((fast - slow).norm() < 1e-9, "{q:?}: {fast:?} vs {slow:?}");
                    let back = d.undistort(fast);
                    prop_assert!((back - q).norm() < 1e-9, "{q:?} -> {fast:?} -> {back:?}");
                }
                (Err(_), Err(_)) => {}
                (fast, slow) => prop_assert!(false, "{q:?}: {fast:?} vs {slow:?}"),
            }
        }

        #[test]
        fn batched_distortion_is_the_single_point_one(
            xs in proptest::array::uniform8(-400.0..1680.0f64),
            ys in proptest::array::uniform8(-400.0..1120.0f64),
            k1 in -0.3..0.3f64, k2 in -0.05..0.05f64,
        ) {
            // Lenses from strong barrel to strong pincushion and points beyond the image, where
            // some take the slow path or fail: the same values to the bit, or the same failure.
            let d = RadialDistortion::centred(1280, 720, k1, k2);
            let q: [Point2<f64>; 8] = std::array::from_fn(|i| Point2::new(xs[i], ys[i]));
            let single: Result<Vec<_>, _> = q.iter().map(|&p| d.distort(p)).collect();
            match (d.distort_batch(q), single) {
                (Ok(batch), Ok(single)) => prop_assert_eq!(batch.to_vec(), single),
                (Err(_), Err(_)) => {}
                (batch, single) => prop_assert!(false, "{batch:?} vs {single:?}"),
            }
        }

        #[test]
        fn the_distortion_estimate_is_within_its_stated_error(
            x in 0.0..1280.0f64, y in 0.0..720.0f64,
            k1 in -0.3..0.3f64, k2 in -0.05..0.05f64,
        ) {
            let d = RadialDistortion::centred(1280, 720, k1, k2);
            let p = Point2::new(x, y);
            let err = (d.distort_estimate_batch([d.undistort(p)])[0] - p).norm();
            let bar = if k1.abs() <= 0.1 && k2.abs() <= 0.02 { 0.05 } else { 2.5 };
            prop_assert!(err < bar, "{p:?} k1 {k1} k2 {k2}: {err} px");
        }
    }

    #[test]
    fn undistort_moves_points_radially_by_the_model() {
        let d = RadialDistortion::centred(1000, 0, -0.25, 0.0);
        // r = 500 / 1000 = 0.5 → factor 1 − 0.25·0.25 = 0.9375.
        let q = d.undistort(Point2::new(1000.0, 0.0));
        assert!((q.x - (500.0 + 500.0 * 0.9375)).abs() < 1e-9 && q.y.abs() < 1e-12);
    }

    #[test]
    fn invalid_parameters_are_rejected() {
        let mut d = RadialDistortion::centred(640, 480, 0.1, 0.0);
        d.diagonal = 0.0;
        assert!(d.validate().is_err());
        d.diagonal = 800.0;
        d.k1 = f64::NAN;
        assert!(d.validate().is_err());
    }
}
