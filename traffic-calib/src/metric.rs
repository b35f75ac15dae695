//! A metric ground-plane rectification from surveyed distances, for cameras without a satellite
//! image (e.g. BrnoCompSpeed): the image → ground homography up to a rigid motion of the plane,
//! fitted so that the mapped segments have their surveyed lengths.

use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

use crate::{CalibError, Homography, Point2};

/// Two image points on the ground plane and their surveyed distance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DistanceSegment {
    /// First end, camera pixels.
    pub p1: [f64; 2],
    /// Second end, camera pixels.
    pub p2: [f64; 2],
    /// Distance on the ground, metres.
    pub distance_m: f64,
}

/// The common intersection (least squares) of homogeneous image lines `a x + b y + c = 0`: the
/// vanishing point of parallel ground lines. Returned homogeneous (it may lie at infinity).
pub fn vanishing_point(lines: &[[f64; 3]]) -> Result<[f64; 3], CalibError> {
    if lines.len() < 2 {
        return Err(CalibError::TooFewPoints {
            what: "image lines for a vanishing point",
            needed: 2,
            got: lines.len(),
        });
    }
    let mut ata = Matrix3::zeros();
    for l in lines {
        let n = l[0].hypot(l[1]);
        if !(n > 0.0 && l.iter().all(|v| v.is_finite())) {
            return Err(CalibError::InvalidInput {
                what: "image line",
                message: format!("{l:?} is degenerate: a or b must be non-zero, all finite"),
            });
        }
        let v = nalgebra::Vector3::new(l[0] / n, l[1] / n, l[2] / n);
        ata += v * v.transpose();
    }
    // The null vector of the stacked lines = eigenvector of the smallest eigenvalue of AᵀA.
    let eig = ata.symmetric_eigen();
    let (k, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .fold(
            (0, f64::INFINITY),
            |acc, (i, &v)| if v < acc.1 { (i, v) } else { acc },
        );
    let v = eig.eigenvectors.column(k);
    Ok([v[0], v[1], v[2]])
}

/// The line through two homogeneous points (e.g. the horizon through two vanishing points).
pub fn line_through(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// An image → metric ground plane homography, from vanishing points and surveyed distances.
///
/// The model is `H = A·P` on normalised image coordinates. `P` sends the horizon — the line
/// through the vanishing point along the road and the one across it — to infinity, which makes
/// the plane affine-correct from image geometry alone. The affine part `A` (upper triangular; the
/// rotation and translation left over change no distance) comes from `M = AᵀA`, which is linear in
/// the two kinds of constraints: every surveyed segment gives `Δᵀ M Δ = d²` (weighted as a relative
/// error), and the two road directions being perpendicular gives `u₁ᵀ M u₂ = 0`. Along-road and
/// across-road lengths alone could not fix the angle between the two directions; the right angle
/// does (the usual BrnoCompSpeed assumption).
#[derive(Debug, Clone, PartialEq)]
pub struct GroundRectification {
    homography: Homography,
}

impl GroundRectification {
    /// Fits the rectification of an image of `image_size` pixels from `segments` (at least 2, in
    /// both directions) and the homogeneous vanishing points along and across the road.
    pub fn fit(
        segments: &[DistanceSegment],
        image_size: [u32; 2],
        along_vp: [f64; 3],
        across_vp: [f64; 3],
    ) -> Result<Self, CalibError> {
        if segments.len() < 2 {
            return Err(CalibError::TooFewPoints {
                what: "surveyed segments (along and across the road) for a metric rectification",
                needed: 2,
                got: segments.len(),
            });
        }
        for s in segments {
            if !(s.distance_m.is_finite() && s.distance_m > 0.0)
                || s.p1.iter().chain(&s.p2).any(|v| !v.is_finite())
            {
                return Err(CalibError::InvalidInput {
                    what: "surveyed segment",
                    message: format!("{s:?} needs finite end points and a positive distance"),
                });
            }
        }
        let centre = [
            f64::from(image_size[0]) / 2.0,
            f64::from(image_size[1]) / 2.0,
        ];
        let scale = 1.0 / f64::from(image_size[0].max(image_size[1]).max(1));
        // Vanishing points in normalised coordinates (homogeneous).
        let norm_h = |v: [f64; 3]| {
            [
                scale * (v[0] - centre[0] * v[2]),
                scale * (v[1] - centre[1] * v[2]),
                v[2],
            ]
        };
        let (v1, v2) = (norm_h(along_vp), norm_h(across_vp));
        let horizon = line_through(v1, v2);
        if !(horizon[2].abs() > 1e-12 && horizon.iter().all(|v| v.is_finite())) {
            return Err(CalibError::InvalidInput {
                what: "vanishing points",
                message: format!(
                    "the horizon through {along_vp:?} and {across_vp:?} passes through the image centre or is undefined"
                ),
            });
        }
        let (l1, l2) = (horizon[0] / horizon[2], horizon[1] / horizon[2]);
        let rectify = |p: [f64; 2]| {
            let (x, y) = ((p[0] - centre[0]) * scale, (p[1] - centre[1]) * scale);
            let w = l1 * x + l2 * y + 1.0;
            [x / w, y / w]
        };
        // After P the vanishing points are at infinity in the directions of their first two
        // normalised coordinates.
        let (u1, u2) = ([v1[0], v1[1]], [v2[0], v2[1]]);
        let mut rows = Vec::with_capacity(segments.len() + 1);
        for s in segments {
            let (a, b) = (rectify(s.p1), rectify(s.p2));
            let d = [a[0] - b[0], a[1] - b[1]];
            let k = 1.0 / (s.distance_m * s.distance_m);
            rows.push((
                [d[0] * d[0] * k, 2.0 * d[0] * d[1] * k, d[1] * d[1] * k],
                1.0,
            ));
        }
        let mean_norm = rows
            .iter()
            .map(|(r, _)| r.iter().map(|v| v * v).sum::<f64>().sqrt())
            .sum::<f64>()
            / rows.len() as f64;
        let (n1, n2) = (u1[0].hypot(u1[1]), u2[0].hypot(u2[1]));
        let (e1, e2) = ([u1[0] / n1, u1[1] / n1], [u2[0] / n2, u2[1] / n2]);
        // Perpendicularity as a heavily weighted row (it is an assumption of the road geometry,
        // the lengths are measurements).
        let w = 10.0 * mean_norm;
        rows.push((
            [
                w * e1[0] * e2[0],
                w * (e1[0] * e2[1] + e1[1] * e2[0]),
                w * e1[1] * e2[1],
            ],
            0.0,
        ));
        let mut ata = Matrix3::zeros();
        let mut atb = nalgebra::Vector3::zeros();
        for (r, b) in &rows {
            let v = nalgebra::Vector3::new(r[0], r[1], r[2]);
            ata += v * v.transpose();
            atb += v * *b;
        }
        let m = ata.lu().solve(&atb).ok_or_else(|| {
            CalibError::EstimationFailed(
                "surveyed segments do not constrain the ground metric: give segments both along and across the road"
                    .to_owned(),
            )
        })?;
        let metric = nalgebra::Matrix2::new(m[0], m[1], m[1], m[2]);
        let chol = metric.cholesky().ok_or_else(|| {
            CalibError::EstimationFailed(format!(
                "the fitted ground metric {metric:?} is not positive definite: the segments contradict the vanishing points"
            ))
        })?;
        let a = chol.l().transpose();
        let model = Matrix3::new(a[(0, 0)], a[(0, 1)], 0.0, 0.0, a[(1, 1)], 0.0, l1, l2, 1.0);
        let normalise = Matrix3::new(
            scale,
            0.0,
            -scale * centre[0],
            0.0,
            scale,
            -scale * centre[1],
            0.0,
            0.0,
            1.0,
        );
        // Scale the matrix up first: its entries are metres per normalised unit, and the
        // relative-determinant test in `Homography` is scale-free.
        let homography = Homography::from_matrix(model * normalise)?;
        Ok(Self { homography })
    }

    /// The homography: camera pixels → ground metres (in an arbitrary rigid frame of the plane).
    /// As a calibration's `G` it goes with ι = 1 (its "satellite pixels" are metres).
    pub fn homography(&self) -> &Homography {
        &self.homography
    }

    /// A camera pixel → ground metres.
    pub fn image_to_metres(&self, p: [f64; 2]) -> Result<[f64; 2], CalibError> {
        let q = self.homography.apply(Point2::new(p[0], p[1]))?;
        Ok([q.x, q.y])
    }

    /// The ground distance between two camera pixels, metres.
    pub fn distance_m(&self, p1: [f64; 2], p2: [f64; 2]) -> Result<f64, CalibError> {
        let (a, b) = (self.image_to_metres(p1)?, self.image_to_metres(p2)?);
        Ok((a[0] - b[0]).hypot(a[1] - b[1]))
    }

    /// Relative errors `(measured − surveyed)/surveyed` of segments.
    pub fn relative_errors(&self, segments: &[DistanceSegment]) -> Result<Vec<f64>, CalibError> {
        segments
            .iter()
            .map(|s| Ok(self.distance_m(s.p1, s.p2)? / s.distance_m - 1.0))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Ground → image through a known homography; segments from exact ground lengths.
    #[test]
    fn recovers_exact_distances_from_a_synthetic_camera() {
        let ground_to_image = Matrix3::new(
            900.0, 300.0, 200.0, //
            20.0, -150.0, 5000.0, //
            0.0, 1.0, 12.0,
        );
        let to_img = |x: f64, y: f64| {
            let v = ground_to_image * nalgebra::Vector3::new(x, y, 1.0);
            [v.x / v.z, v.y / v.z]
        };
        let mut ground = Vec::new();
        for i in 0..4 {
            for j in 0..3 {
                ground.push([-3.5 + 3.5 * f64::from(j), 2.0 + 7.0 * f64::from(i)]);
            }
        }
        let mut segs = Vec::new();
        for a in 0..ground.len() {
            for b in a + 1..ground.len() {
                let (g1, g2) = (ground[a], ground[b]);
                segs.push(DistanceSegment {
                    p1: to_img(g1[0], g1[1]),
                    p2: to_img(g2[0], g2[1]),
                    distance_m: (g1[0] - g2[0]).hypot(g1[1] - g2[1]),
                });
            }
        }
        let (train, test): (Vec<_>, Vec<_>) =
            segs.iter().enumerate().partition(|(i, _)| i % 3 == 0);
        let train: Vec<_> = train.into_iter().map(|(_, s)| *s).collect();
        let test: Vec<_> = test.into_iter().map(|(_, s)| *s).collect();
        // Vanishing points of the ground directions (0, 1) and (1, 0): H·(dir, 0).
        let vp = |x: f64, y: f64| {
            let v = ground_to_image * nalgebra::Vector3::new(x, y, 0.0);
            [v.x, v.y, v.z]
        };
        let fit =
            GroundRectification::fit(&train, [1920, 1080], vp(0.0, 1.0), vp(1.0, 0.0)).unwrap();
        let worst = fit
            .relative_errors(&test)
            .unwrap()
            .iter()
            .fold(0.0f64, |m, e| m.max(e.abs()));
        assert!(worst < 1e-6, "worst held-out relative error {worst}");
    }

    #[test]
    fn vanishing_point_of_lines_through_a_point() {
        let vp = [500.0, -200.0];
        let lines: Vec<[f64; 3]> = [0.3f64, 0.7, 1.1]
            .iter()
            .map(|a| {
                let (dx, dy) = (a.cos(), a.sin());
                [dy, -dx, -(dy * vp[0] - dx * vp[1])]
            })
            .collect();
        let v = vanishing_point(&lines).unwrap();
        assert!((v[0] / v[2] - vp[0]).abs() < 1e-6 && (v[1] / v[2] - vp[1]).abs() < 1e-6);
        assert!(vanishing_point(&lines[..1]).is_err());
        assert!(GroundRectification::fit(&[], [10, 10], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]).is_err());
    }
}
