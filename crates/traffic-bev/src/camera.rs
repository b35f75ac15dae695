//! The pinhole camera behind a ground-plane calibration: focal length, orientation and position
//! recovered from `G`, so points above the ground (a vehicle's roof, its sides) can be projected.

use nalgebra::{Matrix3, Matrix3x4, Vector3};
use traffic_calib::{Point2, RadialDistortion};

use crate::{BevError, BevMapper};

/// A pinhole camera over the BEV ground plane: BEV metres `[x, y]` (satellite axes, x right,
/// y down) plus a height above the ground `z` (metres, up) → camera pixels.
///
/// [`CameraModel::from_mapper`] recovers it from the ground homography alone: with square
/// pixels, no skew and the principal point at the distortion centre, the two ground axes seen
/// through `K⁻¹` must be orthogonal and of equal length, which fixes the focal length; the
/// rotation and position follow (Zhang's plane-based calibration with one view and a known
/// principal point). The ground columns are `G⁻¹` itself, so ground points map exactly as the
/// [`BevMapper`] maps them.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraModel {
    /// `[x, y, z, 1]` (metres, z up) → homogeneous undistorted pixel, with a positive third
    /// coordinate (the depth, up to a positive scale) in front of the camera.
    projection: Matrix3x4<f64>,
    distortion: RadialDistortion,
    focal_px: f64,
    position_m: [f64; 3],
}

/// Largest relative violation of the orthogonality / equal-length constraints that still counts
/// as a pinhole camera (a homography fitted to real correspondences is not exact).
const MAX_INCONSISTENCY: f64 = 0.05;

impl CameraModel {
    /// Recovers the camera from a mapper's `G`, ι and distortion, with the principal point at the
    /// distortion centre.
    ///
    /// Fails when `G` is not the ground plane of such a camera (inconsistent constraints), or
    /// when the focal length is unobservable (image plane parallel to the ground, e.g. a top view).
    pub fn from_mapper(mapper: &BevMapper) -> Result<Self, BevError> {
        let c = mapper.distortion().centre;
        Self::from_mapper_with_principal_point(mapper, c)
    }

    /// As [`CameraModel::from_mapper`] with an explicit principal point (undistorted pixels).
    pub fn from_mapper_with_principal_point(
        mapper: &BevMapper,
        principal_point_px: [f64; 2],
    ) -> Result<Self, BevError> {
        let [cx, cy] = principal_point_px;
        if !(cx.is_finite() && cy.is_finite()) {
            return Err(BevError::NonFinitePoint {
                what: "principal point",
                x: cx,
                y: cy,
            });
        }
        let iota = mapper.metres_per_pixel();
        // Metres → undistorted pixels: G⁻¹ · diag(1/ι, 1/ι, 1).
        let h = mapper.camera_to_satellite().inverse().matrix()
            * Matrix3::new(1.0 / iota, 0.0, 0.0, 0.0, 1.0 / iota, 0.0, 0.0, 0.0, 1.0);
        let t_inv = Matrix3::new(1.0, 0.0, -cx, 0.0, 1.0, -cy, 0.0, 0.0, 1.0);
        let s = (t_inv * h).norm();
        // Conditioning: pixel rows scaled by 1/d so all entries are O(1); f is found as f/d.
        let d = cx.hypot(cy).max(1.0);
        let a_px = t_inv * h / s;
        let a = Matrix3::from_rows(&[a_px.row(0) / d, a_px.row(1) / d, a_px.row(2).into_owned()]);
        let a = a / a.norm();
        let (a1, a2) = (a.column(0), a.column(1));
        // With w = 1/f²: w·(a1x a2x + a1y a2y) + a1z a2z = 0 (orthogonal axes) and
        // w·(|a1xy|² − |a2xy|²) + (a1z² − a2z²) = 0 (equal lengths); least squares in w.
        let p = [
            a1[0] * a2[0] + a1[1] * a2[1],
            a1[0] * a1[0] + a1[1] * a1[1] - a2[0] * a2[0] - a2[1] * a2[1],
        ];
        let q = [a1[2] * a2[2], a1[2] * a1[2] - a2[2] * a2[2]];
        let denom = p[0] * p[0] + p[1] * p[1];
        let w = -(p[0] * q[0] + p[1] * q[1]) / denom;
        // Unobservable when the ground axes have no depth component (image ∥ ground).
        if !(w.is_finite() && w > 0.0) || q[0].abs().max(q[1].abs()) < 1e-9 {
            return Err(BevError::NotACamera(format!(
                "the ground homography fixes no positive focal length (1/f² = {w:e}); \
                 the image plane is parallel to the ground or G is not a perspective view"
            )));
        }
        let f_d = 1.0 / w.sqrt();
        let f = f_d * d;
        let k_inv = Matrix3::new(1.0 / f, 0.0, 0.0, 0.0, 1.0 / f, 0.0, 0.0, 0.0, 1.0);
        let b = k_inv * a_px; // = λ [r1 r2 t]
        let (b1, b2) = (b.column(0).into_owned(), b.column(1).into_owned());
        let (n1, n2) = (b1.norm(), b2.norm());
        let inconsistency = ((n1 - n2).abs() / n1.max(n2)).max(b1.dot(&b2).abs() / (n1 * n2));
        if !inconsistency.is_finite() || inconsistency > MAX_INCONSISTENCY {
            return Err(BevError::NotACamera(format!(
                "G is not the ground plane of a pinhole camera with square pixels and its principal \
                 point at ({cx}, {cy}): the ground axes are {:.1}% off orthogonal/equal length \
                 (at most {:.0}% allowed)",
                100.0 * inconsistency,
                100.0 * MAX_INCONSISTENCY
            )));
        }
        // A ground point the camera sees (the principal point's, or one lower in the image if the
        // principal ray misses the ground) must have a positive depth: that fixes the sign of λ.
        let h_inv = h
            .try_inverse()
            .ok_or_else(|| BevError::NotACamera("the ground homography is singular".to_string()))?;
        let seen = [cy, 1.5 * cy + 1.0]
            .iter()
            .map(|&y| h_inv * Vector3::new(cx, y, 1.0))
            .find(|g| g[2].abs() > 1e-12 * g.norm())
            .ok_or_else(|| {
                BevError::NotACamera(
                    "no image point below the principal point sees the ground".into(),
                )
            })?;
        let depth_scaled = (b * (seen / seen[2]))[2];
        let lambda = depth_scaled.signum() * (n1 * n2).sqrt();
        let (r1, r2, t) = (b1 / lambda, b2 / lambda, b.column(2) / lambda);
        let r3 = r1.cross(&r2).normalize();
        // Camera centre in the (r1, r2, r3) world frame: C = −Rᵀ t. The camera is above the
        // ground, so "up" is the r3 direction on its side.
        let centre = -Vector3::new(r1.dot(&t), r2.dot(&t), r3.dot(&t));
        let up = if centre[2] >= 0.0 { r3 } else { -r3 };
        let t_k = Matrix3::new(f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0);
        // T_c·diag(f, f, 1)·b = T_c·a = h / s: all four columns share one scale, and the third
        // row of P·[x, y, z, 1] is λ times the depth; make it the depth's sign.
        let mut projection = Matrix3x4::from_columns(&[
            h.column(0) / s,
            h.column(1) / s,
            t_k * up * lambda,
            h.column(2) / s,
        ]);
        if lambda < 0.0 {
            projection = -projection;
        }
        Ok(Self {
            projection,
            distortion: *mapper.distortion(),
            focal_px: f,
            position_m: [centre[0], centre[1], centre[2].abs()],
        })
    }

    /// Focal length, pixels.
    pub fn focal_px(&self) -> f64 {
        self.focal_px
    }

    /// The optical centre: BEV metres and height above the ground, metres.
    pub fn position_m(&self) -> [f64; 3] {
        self.position_m
    }

    /// The 3×4 projection of `[x, y, z, 1]` (BEV metres, z up) to homogeneous undistorted pixels.
    pub fn projection(&self) -> &Matrix3x4<f64> {
        &self.projection
    }

    /// The lens distortion.
    pub fn distortion(&self) -> &RadialDistortion {
        &self.distortion
    }

    /// A point (BEV metres, height z up) → undistorted pixel; `None` behind the camera.
    #[inline]
    pub fn project_undistorted(&self, p_m: [f64; 3]) -> Option<Point2<f64>> {
        let q = self.projection * nalgebra::Vector4::new(p_m[0], p_m[1], p_m[2], 1.0);
        (q[2] > 0.0).then(|| Point2::new(q[0] / q[2], q[1] / q[2]))
    }

    /// A point (BEV metres, height z up) → observed (distorted) camera pixel.
    pub fn project(&self, p_m: [f64; 3]) -> Result<Point2<f64>, BevError> {
        let Some(u) = self.project_undistorted(p_m) else {
            return Err(BevError::NotACamera(format!(
                "point ({}, {}, {}) m is behind the camera",
                p_m[0], p_m[1], p_m[2]
            )));
        };
        Ok(self.distortion.distort(u)?)
    }
}

/// One 2D box to read as a projected cuboid; see [`CameraModel::fit_box`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxFitRequest<'a> {
    /// The box, observed (distorted) pixels `[x1, y1, x2, y2]`.
    pub bbox: [f64; 4],
    /// The cuboid's length (along the heading), width and height, metres.
    pub size_m: [f64; 3],
    /// Heading prior, degrees (see [`crate::heading_deg`]).
    pub heading_deg: f64,
    /// One-sigma uncertainty of the heading prior, degrees; 0 keeps the heading fixed.
    pub heading_sigma_deg: f64,
    /// Where the iteration starts (e.g. the motion filter's prediction), BEV metres.
    pub initial_centre_m: [f64; 2],
    /// Weight of each edge (left, top, right, bottom); 0 ignores one (e.g. cut by the image
    /// border).
    pub edge_weights: [f64; 4],
    /// Boxes of nearer road users (observed pixels `[x1, y1, x2, y2]`): an edge whose touching
    /// corner of the cuboid lies inside one of them is hidden and left out.
    pub occluders: &'a [[f64; 4]],
    /// The image's usable region (observed pixels `[x1, y1, x2, y2]`, e.g. the image less a
    /// border margin): an edge whose touching corner lies outside it is cut and left out.
    pub image_region: Option<[f64; 4]>,
    /// One-sigma noise of a box edge, pixels.
    pub sigma_px: f64,
    /// With three or more edges in use, the worst edge further than this from the fit (pixels)
    /// is dropped and the fit redone.
    pub outlier_px: f64,
}

/// The footprint centre (and heading) that makes a cuboid's projection fill a 2D box; see
/// [`CameraModel::fit_box`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxFit {
    /// Footprint centre, BEV metres.
    pub centre_m: [f64; 2],
    /// Fitted heading, degrees (the prior when the heading is fixed).
    pub heading_deg: f64,
    /// Covariance of the centre, m² (marginal over the heading when it is fitted).
    pub covariance_m2: [[f64; 2]; 2],
    /// Edges that took part (left, top, right, bottom), after occlusion and outlier rejection.
    pub edges_used: [bool; 4],
    /// Residual of every edge at the solution (projected − observed, undistorted pixels).
    pub residuals_px: [f64; 4],
}

/// Corner `k` of a cuboid: along ±half length, across ±half width (front-left, front-right,
/// rear-right, rear-left, as `floor_corners_m` orders them), floor (`k < 4`) then roof.
#[inline]
fn corner_signs(k: usize) -> (f64, f64) {
    let along = if k % 4 < 2 { 1.0 } else { -1.0 };
    let across = if matches!(k % 4, 0 | 3) { 1.0 } else { -1.0 };
    (along, across)
}

impl CameraModel {
    /// Solves for the footprint centre of a cuboid (`size_m`, standing on the ground, aligned
    /// with a heading) whose projection has the 2D box as its extent; with a heading
    /// uncertainty the heading is fitted too, held to its prior.
    ///
    /// This is the 3D reading of a 2D detection: the bottom centre of a box around a tall or
    /// long vehicle seen at an angle is neither the footprint centre nor a fixed point of it
    /// (the roof and the sides fill the box), while the cuboid's projection accounts for both.
    /// Weighted Gauss–Newton over the four edges, each set by one extreme corner of the cuboid;
    /// edges cut (weight 0) or hidden behind an occluder are left out, and with three or more
    /// edges one outlier edge may be dropped.
    pub fn fit_box(&self, req: &BoxFitRequest<'_>) -> Result<BoxFit, BevError> {
        const MAX_STEPS: usize = 12;
        const STEP_TOLERANCE: f64 = 1e-5;
        let finite = req
            .bbox
            .iter()
            .chain(&req.size_m)
            .chain(&req.initial_centre_m)
            .chain([&req.heading_deg, &req.heading_sigma_deg, &req.sigma_px])
            .all(|v| v.is_finite());
        if !finite || req.sigma_px <= 0.0 {
            return Err(BevError::NonFinitePoint {
                what: "box fit input",
                x: req.bbox[0],
                y: req.bbox[1],
            });
        }
        let p = &self.projection;
        let (p0, p1) = (p.column(0).into_owned(), p.column(1).into_owned());
        let (p2, p3) = (p.column(2).into_owned(), p.column(3).into_owned());
        let (hl, hw, height) = (0.5 * req.size_m[0], 0.5 * req.size_m[1], req.size_m[2]);
        let fit_heading = req.heading_sigma_deg > 0.0;
        let prior = req.heading_deg.to_radians();
        // The heading prior as one more residual, σ_px·(θ − θ₀)/σ_θ, in edge units.
        let prior_scale = if fit_heading {
            req.sigma_px / req.heading_sigma_deg.to_radians()
        } else {
            0.0
        };
        let mut weights = req
            .edge_weights
            .map(|w| if w.is_finite() { w.max(0.0) } else { 0.0 });
        let mut x = Vector3::new(req.initial_centre_m[0], req.initial_centre_m[1], prior);
        let mut rejected = false;
        let mut occlusion_checked = req.occluders.is_empty() && req.image_region.is_none();
        loop {
            let mut info = Matrix3::<f64>::zeros();
            let mut residuals = [0.0; 4];
            for step in 0..=MAX_STEPS {
                let (c, s) = (x[2].cos(), x[2].sin());
                // Heading direction and its left (y down), and their derivatives in θ.
                let (dir, left) = ([c, -s], [-s, -c]);
                let (ddir, dleft) = ([-s, -c], [-c, s]);
                let centre_q = x[0] * p0 + x[1] * p1 + p3;
                let mut ext = [
                    (f64::INFINITY, 0usize),
                    (f64::INFINITY, 0),
                    (f64::NEG_INFINITY, 0),
                    (f64::NEG_INFINITY, 0),
                ];
                let mut q = [Vector3::zeros(); 8];
                let mut uv = [[0.0; 2]; 8];
                for k in 0..8 {
                    let (sa, sc) = corner_signs(k);
                    let (a, b) = (sa * hl, sc * hw);
                    let off = [a * dir[0] + b * left[0], a * dir[1] + b * left[1]];
                    let z = if k < 4 { 0.0 } else { height };
                    let qk = centre_q + off[0] * p0 + off[1] * p1 + z * p2;
                    if qk[2] <= 0.0 {
                        return Err(BevError::NotACamera(format!(
                            "a corner of the cuboid at ({:.2}, {:.2}) m is behind the camera",
                            x[0], x[1]
                        )));
                    }
                    let (u, v) = (qk[0] / qk[2], qk[1] / qk[2]);
                    q[k] = qk;
                    uv[k] = [u, v];
                    if u < ext[0].0 {
                        ext[0] = (u, k);
                    }
                    if v < ext[1].0 {
                        ext[1] = (v, k);
                    }
                    if u > ext[2].0 {
                        ext[2] = (u, k);
                    }
                    if v > ext[3].0 {
                        ext[3] = (v, k);
                    }
                }
                if !occlusion_checked {
                    // An edge is hidden when the corner that sets it is behind a nearer box, and
                    // cut when that corner is outside the image (judged once, at the start).
                    occlusion_checked = true;
                    for (e, w) in weights.iter_mut().enumerate() {
                        let [u, v] = uv[ext[e].1];
                        let Ok(o) = self.distortion.distort(Point2::new(u, v)) else {
                            continue;
                        };
                        let hidden = req.occluders.iter().any(|b| {
                            o.x >= b[0] - 1.0
                                && o.x <= b[2] + 1.0
                                && o.y >= b[1] - 1.0
                                && o.y <= b[3] + 1.0
                        });
                        let cut = req.image_region.is_some_and(|r| {
                            o.x <= r[0] || o.y <= r[1] || o.x >= r[2] || o.y >= r[3]
                        });
                        if hidden || cut {
                            *w = 0.0;
                        }
                    }
                }
                // Two edges cannot fix a heading as well: hold it at its prior then.
                let fit_heading = fit_heading && weights.iter().filter(|&&w| w > 0.0).count() >= 3;
                if !fit_heading {
                    x[2] = prior;
                }
                let mut a = Matrix3::<f64>::zeros();
                let mut g = Vector3::zeros();
                for e in 0..4 {
                    let k = ext[e].1;
                    let [u, v] = uv[k];
                    let horizontal = e % 2 == 0; // left/right edges constrain u
                    // The observed edge, undistorted where the cuboid touches it.
                    let target = if horizontal {
                        self.distortion.undistort(Point2::new(req.bbox[e], v)).x
                    } else {
                        self.distortion.undistort(Point2::new(u, req.bbox[e])).y
                    };
                    let (val, row) = if horizontal { (u, 0) } else { (v, 1) };
                    residuals[e] = val - target;
                    let w = weights[e];
                    if w == 0.0 {
                        continue;
                    }
                    let qz = q[k][2];
                    let (sa, sc) = corner_signs(k);
                    let (a_m, b_m) = (sa * hl, sc * hw);
                    let dq = (a_m * ddir[0] + b_m * dleft[0]) * p0
                        + (a_m * ddir[1] + b_m * dleft[1]) * p1;
                    let j = Vector3::new(
                        (p0[row] - val * p0[2]) / qz,
                        (p1[row] - val * p1[2]) / qz,
                        if fit_heading {
                            (dq[row] - val * dq[2]) / qz
                        } else {
                            0.0
                        },
                    );
                    a += w * j * j.transpose();
                    g += w * residuals[e] * j;
                }
                if fit_heading {
                    a[(2, 2)] += prior_scale * prior_scale;
                    g[2] += prior_scale * prior_scale * (x[2] - prior);
                } else {
                    a[(2, 2)] = 1.0;
                    g[2] = 0.0;
                }
                info = a;
                let det2 = a[(0, 0)] * a[(1, 1)] - a[(0, 1)] * a[(1, 0)];
                if !(det2.is_finite() && det2 > 1e-9 * (a[(0, 0)] * a[(1, 1)]).abs().max(1e-300)) {
                    return Err(BevError::NotEnoughData(format!(
                        "the box edges in use ({:?}) do not fix the footprint centre",
                        weights.map(|w| w > 0.0)
                    )));
                }
                if step == MAX_STEPS {
                    break;
                }
                let Some(inv) = a.try_inverse() else {
                    return Err(BevError::NotEnoughData(
                        "the box fit's normal equations are singular".into(),
                    ));
                };
                let d = -(inv * g);
                // Keep a wild step from leaving the region where the linearisation holds.
                let n = d[0].hypot(d[1]);
                let scale = if n > 5.0 { 5.0 / n } else { 1.0 };
                let dth = (d[2] * scale).clamp(-0.3, 0.3);
                x[0] += d[0] * scale;
                x[1] += d[1] * scale;
                x[2] += dth;
                if n < STEP_TOLERANCE && dth.abs() < STEP_TOLERANCE {
                    break;
                }
            }
            let used = weights.map(|w| w > 0.0);
            let n_used = used.iter().filter(|&&u| u).count();
            if !rejected && n_used >= 3 {
                let worst = (0..4)
                    .filter(|&e| used[e])
                    .max_by(|&a, &b| residuals[a].abs().total_cmp(&residuals[b].abs()));
                if let Some(e) = worst.filter(|&e| residuals[e].abs() > req.outlier_px) {
                    weights[e] = 0.0;
                    rejected = true;
                    continue;
                }
            }
            let Some(cov) = info.try_inverse() else {
                return Err(BevError::NotEnoughData(
                    "the box fit's information matrix is singular".into(),
                ));
            };
            let s2 = req.sigma_px * req.sigma_px;
            return Ok(BoxFit {
                centre_m: [x[0], x[1]],
                heading_deg: crate::heading::wrap_deg(x[2].to_degrees()),
                covariance_m2: [
                    [s2 * cov[(0, 0)], s2 * cov[(0, 1)]],
                    [s2 * cov[(1, 0)], s2 * cov[(1, 1)]],
                ],
                edges_used: used,
                residuals_px: residuals,
            });
        }
    }
}
