use nalgebra::{Matrix3, Point2, Vector3};
use serde::{Deserialize, Serialize};

use crate::CalibError;

/// Below this |w| (relative to the row scale) a projected point is treated as at infinity.
const W_EPS: f64 = 1e-12;
/// Relative determinant below which a homography counts as singular.
const SINGULAR_REL_DET: f64 = 1e-12;

/// A plane-to-plane projective map `p' ~ H p`, stored with its inverse.
///
/// The matrix is normalised to unit Frobenius norm with a positive `h33` when that entry is not
/// (near) zero, so two homographies that differ only in scale compare equal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "[[f64; 3]; 3]", into = "[[f64; 3]; 3]")]
pub struct Homography {
    forward: Matrix3<f64>,
    inverse: Matrix3<f64>,
}

impl Homography {
    /// The identity map.
    pub fn identity() -> Self {
        Self {
            forward: Matrix3::identity(),
            inverse: Matrix3::identity(),
        }
    }

    /// Builds a homography from a 3×3 matrix; fails on non-finite entries or a singular matrix.
    pub fn from_matrix(m: Matrix3<f64>) -> Result<Self, CalibError> {
        if m.iter().any(|v| !v.is_finite()) {
            return Err(CalibError::NonFinite(format!("{m:?}")));
        }
        let norm = m.norm();
        if norm == 0.0 {
            return Err(CalibError::Singular { rel_det: 0.0 });
        }
        let mut forward = m / norm;
        if forward[(2, 2)] < 0.0 {
            forward = -forward;
        }
        let rel_det = forward.determinant();
        if rel_det.abs() < SINGULAR_REL_DET {
            return Err(CalibError::Singular { rel_det });
        }
        let inverse = forward
            .try_inverse()
            .ok_or(CalibError::Singular { rel_det })?;
        Ok(Self { forward, inverse })
    }

    /// The (normalised) matrix `H`.
    pub fn matrix(&self) -> &Matrix3<f64> {
        &self.forward
    }

    /// The matrix scaled so that `h33 = 1` (the convention of OpenCV and of most papers); fails
    /// when `h33` is zero.
    pub fn matrix_h33(&self) -> Result<Matrix3<f64>, CalibError> {
        let h33 = self.forward[(2, 2)];
        if h33.abs() < W_EPS {
            return Err(CalibError::Singular { rel_det: 0.0 });
        }
        Ok(self.forward / h33)
    }

    /// The inverse map.
    pub fn inverse(&self) -> Self {
        // Swapping keeps both matrices exact instead of re-inverting.
        Self::from_matrix(self.inverse).unwrap_or(Self {
            forward: self.inverse,
            inverse: self.forward,
        })
    }

    /// `self ∘ first`: the map that applies `first`, then `self`.
    pub fn after(&self, first: &Homography) -> Result<Self, CalibError> {
        Self::from_matrix(self.forward * first.forward)
    }

    /// Maps a point; fails for points on the line that maps to infinity.
    #[inline]
    pub fn apply(&self, p: Point2<f64>) -> Result<Point2<f64>, CalibError> {
        project(&self.forward, p)
    }

    /// Maps a point with the inverse homography.
    #[inline]
    pub fn apply_inverse(&self, p: Point2<f64>) -> Result<Point2<f64>, CalibError> {
        project(&self.inverse, p)
    }

    /// The sign of the projective depth `w` at `p`: points with the same sign as the image centre
    /// lie on the same side of the horizon.
    #[inline]
    pub fn depth_sign(&self, p: Point2<f64>) -> f64 {
        (self.forward.row(2) * Vector3::new(p.x, p.y, 1.0))[0].signum()
    }
}

// Inlinable across crates (no LTO): the BEV stage maps ~10 points per track per frame.
#[inline]
fn project(m: &Matrix3<f64>, p: Point2<f64>) -> Result<Point2<f64>, CalibError> {
    let v = m * Vector3::new(p.x, p.y, 1.0);
    let scale = m.row(2).abs().sum() * (1.0 + p.x.abs() + p.y.abs());
    if v.z.abs() <= W_EPS * scale || !v.z.is_finite() {
        return Err(CalibError::PointAtInfinity { x: p.x, y: p.y });
    }
    let q = Point2::new(v.x / v.z, v.y / v.z);
    // Beyond f64 (a huge matrix entry or input): as good as at infinity.
    if !(q.x.is_finite() && q.y.is_finite()) {
        return Err(CalibError::PointAtInfinity { x: p.x, y: p.y });
    }
    Ok(q)
}

impl TryFrom<[[f64; 3]; 3]> for Homography {
    type Error = CalibError;
    fn try_from(rows: [[f64; 3]; 3]) -> Result<Self, Self::Error> {
        Self::from_matrix(Matrix3::from_fn(|r, c| rows[r][c]))
    }
}

impl From<Homography> for [[f64; 3]; 3] {
    fn from(h: Homography) -> Self {
        let m = h.matrix_h33().unwrap_or(h.forward);
        std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn rejects_singular_and_nan() {
        let singular = Matrix3::new(1.0, 2.0, 3.0, 2.0, 4.0, 6.0, 0.0, 0.0, 1.0);
        assert!(matches!(
            Homography::from_matrix(singular),
            Err(CalibError::Singular { .. })
        ));
        let mut nan = Matrix3::identity();
        nan[(0, 1)] = f64::NAN;
        assert!(matches!(
            Homography::from_matrix(nan),
            Err(CalibError::NonFinite(_))
        ));
    }

    #[test]
    fn horizon_point_is_an_error() {
        // w = 1 - y/100 vanishes on y = 100.
        let h =
            Homography::from_matrix(Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, -0.01, 1.0))
                .unwrap();
        assert!(matches!(
            h.apply(Point2::new(3.0, 100.0)),
            Err(CalibError::PointAtInfinity { .. })
        ));
        let p = h.apply(Point2::new(3.0, 50.0)).unwrap();
        assert_relative_eq!(p.x, 6.0, epsilon = 1e-12);
        assert_relative_eq!(p.y, 100.0, epsilon = 1e-12);
    }

    #[test]
    fn serde_round_trip_uses_rows_with_unit_h33() {
        let h =
            Homography::from_matrix(Matrix3::new(2.0, 0.1, 3.0, 0.0, 4.0, 1.0, 0.0, 0.001, 2.0))
                .unwrap();
        let rows: [[f64; 3]; 3] = h.clone().into();
        assert_relative_eq!(rows[2][2], 1.0);
        assert_relative_eq!(rows[0][0], 1.0, epsilon = 1e-12);
        let back = Homography::try_from(rows).unwrap();
        assert_relative_eq!(back.matrix(), h.matrix(), epsilon = 1e-12);
    }
}
