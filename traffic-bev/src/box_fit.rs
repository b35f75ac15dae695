//! A 2D box read as the projection of a cuboid standing on the ground: the footprint centre
//! (and heading) that makes the cuboid's image fill the box, through the pinhole
//! [`CameraModel`] that traffic-calib recovers from `G`.

use nalgebra::{Matrix3, Vector3};
use traffic_calib::{CalibError, CameraModel, Point2};

use crate::{BevError, BevMapper};

/// The bird's-eye-view side of a [`CameraModel`]: recovered from a [`BevMapper`]'s `G`, ι and
/// distortion, and reading 2D boxes as projected cuboids.
///
/// ```
/// use traffic_bev::{BevCamera, BevMapper};
/// use traffic_calib::{CameraModel, Homography, RadialDistortion};
/// // A top view has no observable focal length: no camera to recover.
/// let top = BevMapper::new(Homography::identity(), RadialDistortion::none(640, 480), 0.05)?;
/// assert!(CameraModel::from_mapper(&top).is_err());
/// # Ok::<(), traffic_bev::BevError>(())
/// ```
pub trait BevCamera: Sized {
    /// Recovers the camera from a mapper's `G`, ι and distortion, with the principal point at
    /// the distortion centre ([`CameraModel::from_ground_homography`]).
    ///
    /// Fails when `G` is not the ground plane of such a camera (inconsistent constraints), or
    /// when the focal length is unobservable (image plane parallel to the ground, e.g. a top view).
    fn from_mapper(mapper: &BevMapper) -> Result<Self, BevError>;

    /// As [`BevCamera::from_mapper`] with an explicit principal point (undistorted pixels).
    fn from_mapper_with_principal_point(
        mapper: &BevMapper,
        principal_point_px: [f64; 2],
    ) -> Result<Self, BevError>;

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
    fn fit_box(&self, req: &BoxFitRequest<'_>) -> Result<BoxFit, BevError>;
}

impl BevCamera for CameraModel {
    fn from_mapper(mapper: &BevMapper) -> Result<Self, BevError> {
        let c = mapper.distortion().centre;
        Self::from_mapper_with_principal_point(mapper, c)
    }

    fn from_mapper_with_principal_point(
        mapper: &BevMapper,
        principal_point_px: [f64; 2],
    ) -> Result<Self, BevError> {
        CameraModel::from_ground_homography_with_principal_point(
            mapper.camera_to_satellite(),
            *mapper.distortion(),
            mapper.metres_per_pixel(),
            principal_point_px,
        )
        .map_err(|e| match e {
            CalibError::NotACamera { reason } => BevError::NotACamera(reason),
            CalibError::NonFinitePoint { what, x, y, .. } => {
                BevError::NonFinitePoint { what, x, y }
            }
            other => BevError::Calibration(other),
        })
    }

    fn fit_box(&self, req: &BoxFitRequest<'_>) -> Result<BoxFit, BevError> {
        fit_box_cheap(self, req).map_err(|f| f.into_error(req))
    }
}

/// The observed pixels of four floor corners (BEV metres) and of the same corners `height_m`
/// up: all eight projected first, then distorted together.
pub(crate) fn project_box(
    camera: &CameraModel,
    floor_m: &[[f64; 2]; 4],
    height_m: f64,
) -> Result<[[f64; 2]; 8], BevError> {
    let mut undistorted = [Point2::origin(); 8];
    for (k, u) in undistorted.iter_mut().enumerate() {
        let [x, y] = floor_m[k % 4];
        let p = [x, y, if k < 4 { 0.0 } else { height_m }];
        *u = camera
            .project_undistorted(p)
            .ok_or_else(|| behind_camera(p))?;
    }
    Ok(camera
        .distortion()
        .distort_batch(undistorted)?
        .map(|p| [p.x, p.y]))
}

#[cold]
fn behind_camera(p_m: [f64; 3]) -> BevError {
    BevError::NotACamera(format!(
        "point ({}, {}, {}) m is behind the camera",
        p_m[0], p_m[1], p_m[2]
    ))
}

/// One 2D box to read as a projected cuboid; see [`BevCamera::fit_box`].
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
/// [`BevCamera::fit_box`].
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

/// [`BevCamera::fit_box`] with a failure that costs nothing to make (no message): fits fail
/// often in dense traffic, and the per-frame stage drops the reason.
pub(crate) fn fit_box_cheap(
    camera: &CameraModel,
    req: &BoxFitRequest<'_>,
) -> Result<BoxFit, FitFailure> {
    let finite = req
        .bbox
        .iter()
        .chain(&req.size_m)
        .chain(&req.initial_centre_m)
        .chain([&req.heading_deg, &req.heading_sigma_deg, &req.sigma_px])
        .all(|v| v.is_finite());
    if !finite || req.sigma_px <= 0.0 {
        return Err(FitFailure::BadInput);
    }
    let problem = FitProblem::new(camera, req);
    let start = Vector3::new(
        req.initial_centre_m[0],
        req.initial_centre_m[1],
        req.heading_deg.to_radians(),
    );
    let mut weights = req
        .edge_weights
        .map(|w| if w.is_finite() { w.max(0.0) } else { 0.0 });
    // An edge is hidden when the corner that sets it is behind a nearer box, and cut when
    // that corner is outside the image (judged at the start, e.g. the prediction).
    let mut start_corners = None;
    if !req.occluders.is_empty() || req.image_region.is_some() {
        let corners = start_corners.insert(Corners::new());
        problem.corners(&start, corners)?;
        for (e, w) in weights.iter_mut().enumerate() {
            let [ox, oy] = corners.observed[corners.extremes[e]];
            let o = Point2::new(ox, oy);
            let hidden = req.occluders.iter().any(|b| {
                o.x >= b[0] - 1.0 && o.x <= b[2] + 1.0 && o.y >= b[1] - 1.0 && o.y <= b[3] + 1.0
            });
            let cut = req
                .image_region
                .is_some_and(|r| o.x <= r[0] || o.y <= r[1] || o.x >= r[2] || o.y >= r[3]);
            if hidden || cut {
                *w = 0.0;
            }
        }
    }
    let used = |w: &[f64; 4]| w.iter().filter(|&&w| w > 0.0).count();
    if used(&weights) < 2 {
        return Err(FitFailure::TooFewEdges(weights));
    }
    // The solves from the start begin with these corners (the same state).
    let at_start = start_corners.as_ref();
    let mut best = problem.solve(start, weights, false, at_start)?;
    // One edge off by more than `outlier_px` (an occluder nobody tracks): least squares
    // spreads its error over the others, so try leaving out each edge in turn and keep the
    // fit that explains the rest best. The trials hold the heading, or three edges would
    // always be explained exactly by centre and heading.
    if used(&weights) >= 3 && best.worst_px(&weights) > req.outlier_px {
        let mut candidate: Option<(f64, Solution, [f64; 4])> = None;
        for e in (0..4).filter(|&e| weights[e] > 0.0) {
            let mut w = weights;
            w[e] = 0.0;
            let Ok(sol) = problem.solve(start, w, true, at_start) else {
                continue;
            };
            let worst = sol.worst_px(&w);
            if candidate.as_ref().is_none_or(|c| worst < c.0) {
                candidate = Some((worst, sol, w));
            }
        }
        if let Some((worst, sol, w)) = candidate
            && worst <= req.outlier_px
        {
            best = problem.solve(sol.x, w, false, None).unwrap_or(sol);
            weights = w;
        }
    }
    let Some(cov) = best.information.try_inverse() else {
        return Err(FitFailure::Singular);
    };
    let s2 = req.sigma_px * req.sigma_px;
    Ok(BoxFit {
        centre_m: [best.x[0], best.x[1]],
        heading_deg: crate::heading::wrap_deg(best.x[2].to_degrees()),
        covariance_m2: [
            [s2 * cov[(0, 0)], s2 * cov[(0, 1)]],
            [s2 * cov[(1, 0)], s2 * cov[(1, 1)]],
        ],
        edges_used: weights.map(|w| w > 0.0),
        residuals_px: best.residuals,
    })
}

/// Why a box fit failed: cheap to make (fits fail often in dense traffic and the reason is
/// usually dropped), spelt out only when turned into a [`BevError`].
#[derive(Debug, Clone, Copy)]
pub(crate) enum FitFailure {
    BadInput,
    BehindCamera([f64; 2]),
    TooFewEdges([f64; 4]),
    Singular,
}

impl FitFailure {
    fn into_error(self, req: &BoxFitRequest<'_>) -> BevError {
        match self {
            FitFailure::BadInput => BevError::NonFinitePoint {
                what: "box fit input",
                x: req.bbox[0],
                y: req.bbox[1],
            },
            FitFailure::BehindCamera(c) => BevError::NotACamera(format!(
                "a corner of the cuboid at ({:.2}, {:.2}) m is behind the camera",
                c[0], c[1]
            )),
            FitFailure::TooFewEdges(w) => BevError::NotEnoughData(format!(
                "the box edges in use (left, top, right, bottom: {:?}) do not fix the footprint \
                 centre; at least two independent edges are needed",
                w.map(|w| w > 0.0)
            )),
            FitFailure::Singular => {
                BevError::NotEnoughData("the box fit's normal equations are singular".into())
            }
        }
    }
}

/// The cuboid's eight image points at one state, and which corner sets each box edge.
#[derive(Clone, Copy)]
struct Corners {
    q: [Vector3<f64>; 8],
    /// Undistorted pixels.
    uv: [[f64; 2]; 8],
    /// Where the corners fall in the recorded image (the distortion's estimate).
    observed: [[f64; 2]; 8],
    /// Corner index of the left, top, right and bottom extreme in the recorded image.
    extremes: [usize; 4],
    /// Cosine and sine of the heading.
    cos_sin: (f64, f64),
}

impl Corners {
    fn new() -> Self {
        Self {
            q: [Vector3::zeros(); 8],
            uv: [[0.0; 2]; 8],
            observed: [[0.0; 2]; 8],
            extremes: [0; 4],
            cos_sin: (1.0, 0.0),
        }
    }
}

/// A converged box fit: state `[x, y, θ]`, its information matrix and the edge residuals.
struct Solution {
    x: Vector3<f64>,
    information: Matrix3<f64>,
    residuals: [f64; 4],
}

impl Solution {
    fn worst_px(&self, weights: &[f64; 4]) -> f64 {
        (0..4)
            .filter(|&e| weights[e] > 0.0)
            .map(|e| self.residuals[e].abs())
            .fold(0.0, f64::max)
    }
}

/// The fixed parts of one box fit.
struct FitProblem<'a> {
    camera: &'a CameraModel,
    bbox: [f64; 4],
    p: [Vector3<f64>; 4],
    half: [f64; 2],
    height: f64,
    prior: f64,
    /// Cosine and sine of the prior (fits holding the heading need no others).
    prior_cos_sin: (f64, f64),
    /// σ_px/σ_θ: the heading prior as one more residual in edge units; 0 holds the heading.
    prior_scale: f64,
}

impl<'a> FitProblem<'a> {
    fn new(camera: &'a CameraModel, req: &BoxFitRequest<'_>) -> Self {
        let pm = camera.projection();
        Self {
            camera,
            bbox: req.bbox,
            p: [0, 1, 2, 3].map(|c| pm.column(c).into_owned()),
            half: [0.5 * req.size_m[0], 0.5 * req.size_m[1]],
            height: req.size_m[2],
            prior: req.heading_deg.to_radians(),
            prior_cos_sin: {
                let h = req.heading_deg.to_radians();
                (h.cos(), h.sin())
            },
            prior_scale: if req.heading_sigma_deg > 0.0 {
                req.sigma_px / req.heading_sigma_deg.to_radians()
            } else {
                0.0
            },
        }
    }

    /// The corners at state `x`, into `out` (filled in place: the struct is a few hundred bytes,
    /// and Gauss–Newton makes it every step).
    fn corners(&self, x: &Vector3<f64>, out: &mut Corners) -> Result<(), FitFailure> {
        let [p0, p1, p2, p3] = &self.p;
        let (c, s) = if x[2] == self.prior {
            self.prior_cos_sin
        } else {
            (x[2].cos(), x[2].sin())
        };
        // Heading direction and its left (BEV y down).
        let (dir, left) = ([c, -s], [-s, -c]);
        let centre_q = x[0] * p0 + x[1] * p1 + p3;
        out.extremes = [0; 4];
        out.cos_sin = (c, s);
        let mut ext = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        let mut uv = [Point2::origin(); 8];
        for (k, uv) in uv.iter_mut().enumerate() {
            let (sa, sc) = corner_signs(k);
            let (a, b) = (sa * self.half[0], sc * self.half[1]);
            let off = [a * dir[0] + b * left[0], a * dir[1] + b * left[1]];
            let z = if k < 4 { 0.0 } else { self.height };
            let qk = centre_q + off[0] * p0 + off[1] * p1 + z * p2;
            if qk[2] <= 0.0 {
                return Err(FitFailure::BehindCamera([x[0], x[1]]));
            }
            let w = 1.0 / qk[2];
            *uv = Point2::new(qk[0] * w, qk[1] * w);
            out.q[k] = qk;
            out.uv[k] = [uv.x, uv.y];
        }
        // The box's edges are extremes in the recorded image: near its border the lens moves
        // corners by more than their spread, so the outermost undistorted corner may not be.
        let observed = self.camera.distortion().distort_estimate_batch(uv);
        for (k, o) in observed.iter().enumerate() {
            out.observed[k] = [o.x, o.y];
            for (e, val, smaller) in [
                (0, o.x, true),
                (1, o.y, true),
                (2, o.x, false),
                (3, o.y, false),
            ] {
                if (smaller && val < ext[e]) || (!smaller && val > ext[e]) {
                    ext[e] = val;
                    out.extremes[e] = k;
                }
            }
        }
        Ok(())
    }

    /// Weighted Gauss–Newton from `start` over the edges with a positive weight.
    /// `hold_heading` keeps the heading at its prior whatever the prior's uncertainty;
    /// `at_start`, when given, are the corners at `start` (its heading being the prior).
    fn solve(
        &self,
        start: Vector3<f64>,
        weights: [f64; 4],
        hold_heading: bool,
        at_start: Option<&Corners>,
    ) -> Result<Solution, FitFailure> {
        const MAX_STEPS: usize = 12;
        const STEP_TOLERANCE: f64 = 1e-5;
        let [p0, p1, _, _] = &self.p;
        // Two edges cannot fix a heading as well: hold it at its prior then.
        let fit_heading = !hold_heading
            && self.prior_scale > 0.0
            && weights.iter().filter(|&&w| w > 0.0).count() >= 3;
        let mut x = start;
        if !fit_heading {
            x[2] = self.prior;
        }
        let mut information = Matrix3::zeros();
        let mut residuals = [0.0; 4];
        let mut here = Corners::new();
        for step in 0..=MAX_STEPS {
            let corners = match at_start {
                Some(c) if step == 0 => c,
                _ => {
                    self.corners(&x, &mut here)?;
                    &here
                }
            };
            let (c, s) = corners.cos_sin;
            // d/dθ of the heading direction and its left.
            let (ddir, dleft) = ([-s, -c], [-c, s]);
            let mut a = Matrix3::<f64>::zeros();
            let mut g = Vector3::zeros();
            for e in 0..4 {
                let k = corners.extremes[e];
                let [u, v] = corners.uv[k];
                let [ou, ov] = corners.observed[k];
                let horizontal = e % 2 == 0; // left/right edges constrain u
                // The observed edge, undistorted where the cuboid touches it (zero residual at
                // the solution, whatever the lens).
                let d = self.camera.distortion();
                let target = if horizontal {
                    d.undistort(Point2::new(self.bbox[e], ov)).x
                } else {
                    d.undistort(Point2::new(ou, self.bbox[e])).y
                };
                let (val, row) = if horizontal { (u, 0) } else { (v, 1) };
                residuals[e] = val - target;
                let w = weights[e];
                if w == 0.0 {
                    continue;
                }
                let qz = corners.q[k][2];
                let (sa, sc) = corner_signs(k);
                let (a_m, b_m) = (sa * self.half[0], sc * self.half[1]);
                let dq =
                    (a_m * ddir[0] + b_m * dleft[0]) * p0 + (a_m * ddir[1] + b_m * dleft[1]) * p1;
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
                let k2 = self.prior_scale * self.prior_scale;
                a[(2, 2)] += k2;
                g[2] += k2 * (x[2] - self.prior);
            } else {
                a[(2, 2)] = 1.0;
                g[2] = 0.0;
            }
            information = a;
            let det2 = a[(0, 0)] * a[(1, 1)] - a[(0, 1)] * a[(1, 0)];
            if !(det2.is_finite() && det2 > 1e-9 * (a[(0, 0)] * a[(1, 1)]).abs().max(1e-300)) {
                return Err(FitFailure::TooFewEdges(weights));
            }
            if step == MAX_STEPS {
                break;
            }
            let Some(inv) = a.try_inverse() else {
                return Err(FitFailure::Singular);
            };
            let d = -(inv * g);
            // Keep a wild step from leaving the region where the linearisation holds.
            let n = (d[0] * d[0] + d[1] * d[1]).sqrt();
            let scale = if n > 5.0 { 5.0 / n } else { 1.0 };
            let dth = (d[2] * scale).clamp(-0.3, 0.3);
            x[0] += d[0] * scale;
            x[1] += d[1] * scale;
            x[2] += dth;
            if n < STEP_TOLERANCE && dth.abs() < STEP_TOLERANCE {
                break;
            }
        }
        Ok(Solution {
            x,
            information,
            residuals,
        })
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::floor_corners_m;
    use proptest::prelude::*;
    use traffic_calib::{Homography, RadialDistortion};

    /// A 1280×720 pinhole camera 8 m above the ground at BEV (20, 60) m, looking along +x
    /// (east) and down 20°, f = 1000 px, mild barrel distortion; BEV ι = 0.1 m/px.
    pub(crate) fn camera_mapper() -> BevMapper {
        let (f, cx, cy) = (1000.0, 640.0, 360.0);
        let k = Matrix3::new(f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0);
        let tilt = 20f64.to_radians();
        // World: x east, y south (BEV y down), z up. Camera axes: right, down, forward.
        let forward = Vector3::new(tilt.cos(), 0.0, -tilt.sin());
        let right = Vector3::new(0.0, 1.0, 0.0); // looking east, right is south
        // World x, y, z (east, south, up) is left-handed: down = right × forward there.
        let down = right.cross(&forward);
        let r = Matrix3::from_rows(&[right.transpose(), down.transpose(), forward.transpose()]);
        let c = Vector3::new(20.0, 60.0, 8.0);
        let t = -(r * c);
        let ground_to_image =
            k * Matrix3::from_columns(&[r.column(0).into_owned(), r.column(1).into_owned(), t]);
        let iota = 0.1;
        let sat_to_metres = Matrix3::new(iota, 0.0, 0.0, 0.0, iota, 0.0, 0.0, 0.0, 1.0);
        let g = (ground_to_image * sat_to_metres).try_inverse().unwrap();
        BevMapper::new(
            Homography::from_matrix(g).unwrap(),
            RadialDistortion::centred(1280, 720, 0.05, 0.0),
            iota,
        )
        .unwrap()
    }

    /// The observed box of a cuboid.
    pub(crate) fn cuboid_box(
        cam: &CameraModel,
        centre: [f64; 2],
        heading: f64,
        size: [f64; 3],
    ) -> [f64; 4] {
        let floor = floor_corners_m(centre, heading, size[0], size[1]);
        let mut b = [f64::MAX, f64::MAX, f64::MIN, f64::MIN];
        for c in floor {
            for z in [0.0, size[2]] {
                let p = cam.project([c[0], c[1], z]).unwrap();
                b = [b[0].min(p.x), b[1].min(p.y), b[2].max(p.x), b[3].max(p.y)];
            }
        }
        b
    }

    fn request(
        bbox: [f64; 4],
        size: [f64; 3],
        heading: f64,
        start: [f64; 2],
    ) -> BoxFitRequest<'static> {
        BoxFitRequest {
            bbox,
            size_m: size,
            heading_deg: heading,
            heading_sigma_deg: 0.0,
            initial_centre_m: start,
            edge_weights: [1.0; 4],
            occluders: &[],
            image_region: None,
            sigma_px: 1.0,
            outlier_px: 4.0,
        }
    }

    #[test]
    fn the_camera_of_a_mapper_projects_the_ground_as_the_mapper_maps_it() {
        let m = camera_mapper();
        let cam = CameraModel::from_mapper(&m).unwrap();
        assert!((cam.focal_px() - 1000.0).abs() < 1e-6, "{}", cam.focal_px());
        for p in [[40.0, 58.0], [35.0, 63.0], [60.0, 55.0]] {
            let a = cam.project([p[0], p[1], 0.0]).unwrap();
            let b = m.metres_to_camera(Point2::new(p[0], p[1])).unwrap();
            assert!((a - b).norm() < 1e-6, "{a} vs {b}");
        }
        // A top view is no camera, as BEV's own error.
        let top = BevMapper::new(
            Homography::identity(),
            RadialDistortion::none(640, 480),
            0.05,
        )
        .unwrap();
        assert!(matches!(
            CameraModel::from_mapper(&top),
            Err(BevError::NotACamera(_))
        ));
        let floor = floor_corners_m([40.0, 60.0], 0.0, 4.5, 1.8);
        let corners = project_box(&cam, &floor, 1.5).unwrap();
        for k in 0..4 {
            assert!(
                corners[k + 4][1] < corners[k][1],
                "the roof is above the floor"
            );
        }
    }

    #[test]
    fn box_fit_recovers_the_footprint_centre_where_the_bottom_centre_does_not() {
        let m = camera_mapper();
        let cam = CameraModel::from_mapper(&m).unwrap();
        let bus = [12.0, 2.55, 3.2];
        for (centre, heading) in [
            ([40.0, 57.0], 0.0),
            ([35.0, 64.0], 30.0),
            ([55.0, 60.0], 180.0),
            ([45.0, 58.0], -100.0),
        ] {
            let b = cuboid_box(&cam, centre, heading, bus);
            let fit = cam
                .fit_box(&request(
                    b,
                    bus,
                    heading,
                    [centre[0] - 3.0, centre[1] + 2.0],
                ))
                .unwrap();
            let err = (fit.centre_m[0] - centre[0]).hypot(fit.centre_m[1] - centre[1]);
            assert!(err < 1e-3, "{centre:?} {heading}: got {:?}", fit.centre_m);
            assert_eq!(fit.edges_used, [true; 4]);
            let naive = m
                .camera_to_metres(Point2::new(0.5 * (b[0] + b[2]), b[3]))
                .unwrap();
            assert!((naive.x - centre[0]).hypot(naive.y - centre[1]) > 1.0);
            let cov = fit.covariance_m2;
            assert!(
                cov[0][0] > 0.0
                    && cov[1][1] > 0.0
                    && cov[0][1].abs() < (cov[0][0] * cov[1][1]).sqrt()
            );
        }
    }

    #[test]
    fn box_fit_finds_the_heading_of_a_long_vehicle_from_a_rough_prior() {
        let cam = CameraModel::from_mapper(&camera_mapper()).unwrap();
        let truck = [16.5, 2.55, 4.0];
        let (centre, heading) = ([42.0, 57.5], 8.0);
        let b = cuboid_box(&cam, centre, heading, truck);
        let mut req = request(b, truck, 0.0, centre);
        // Held at a wrong heading the centre is off; fitted under a loose prior (σ 20°), both
        // come right (a box constrains a long vehicle's heading only weakly: a tight prior wins).
        let held = cam.fit_box(&req).unwrap();
        req.heading_sigma_deg = 20.0;
        let fitted = cam.fit_box(&req).unwrap();
        let err = |f: &BoxFit| (f.centre_m[0] - centre[0]).hypot(f.centre_m[1] - centre[1]);
        assert!(err(&held) > 0.2, "held {:?}", held.centre_m);
        assert!(
            err(&fitted) < 0.05,
            "fitted {:?} heading {}",
            fitted.centre_m,
            fitted.heading_deg
        );
        assert!(
            (fitted.heading_deg - heading).abs() < 0.5,
            "{}",
            fitted.heading_deg
        );
    }

    #[test]
    fn hidden_cut_and_outlying_edges_are_left_out() {
        let cam = CameraModel::from_mapper(&camera_mapper()).unwrap();
        let car = [4.5, 1.8, 1.5];
        let (centre, heading) = ([38.0, 58.0], 20.0);
        let b = cuboid_box(&cam, centre, heading, car);
        // A nearer road user covers the bottom of the box: its bottom edge moved up 15 px.
        let mut hidden = b;
        hidden[3] -= 15.0;
        let occluder = [[b[0] - 30.0, b[3] - 15.0, b[2] + 30.0, b[3] + 60.0]];
        // (Started from a prediction 10 cm off, as the motion filter gives it.)
        let mut req = request(hidden, car, heading, [centre[0] + 0.1, centre[1]]);
        req.occluders = &occluder;
        let fit = cam.fit_box(&req).unwrap();
        assert_eq!(fit.edges_used, [true, true, true, false]);
        assert!((fit.centre_m[0] - centre[0]).hypot(fit.centre_m[1] - centre[1]) < 1e-3);
        // The same with nobody to blame: the outlier test drops it.
        req.occluders = &[];
        let fit = cam.fit_box(&req).unwrap();
        assert!(
            !fit.edges_used[3],
            "{:?} {:?}",
            fit.edges_used, fit.residuals_px
        );
        assert!((fit.centre_m[0] - centre[0]).hypot(fit.centre_m[1] - centre[1]) < 1e-3);
        // Cut by the image border: the edge whose corner lies outside the region is ignored.
        req.image_region = Some([b[0] + 5.0, -1e9, 1e9, 1e9]);
        req.bbox = [b[0] + 5.0, b[1], b[2], b[3]];
        let fit = cam.fit_box(&req).unwrap();
        assert!(!fit.edges_used[0]);
        assert!((fit.centre_m[0] - centre[0]).hypot(fit.centre_m[1] - centre[1]) < 1e-3);
        // One edge cannot fix a centre.
        req.image_region = None;
        req.edge_weights = [0.0, 1.0, 0.0, 0.0];
        assert!(cam.fit_box(&req).is_err());
        req.bbox[0] = f64::NAN;
        assert!(cam.fit_box(&req).is_err());
    }

    proptest! {
        #[test]
        fn box_fit_inverts_the_projection(
            x in 28.0..90.0f64,
            y in 35.0..85.0f64,
            heading in -180.0..180.0f64,
            dx in -2.0..2.0f64,
            dy in -2.0..2.0f64,
        ) {
            let cam = CameraModel::from_mapper(&camera_mapper()).unwrap();
            let car = [4.5, 1.8, 1.5];
            let b = cuboid_box(&cam, [x, y], heading, car);
            // Anywhere in the image, up to its border, where the lens moves corners most.
            prop_assume!(b[0] >= 0.0 && b[1] >= 0.0 && b[2] <= 1280.0 && b[3] <= 720.0);
            let fit = cam.fit_box(&request(b, car, heading, [x + dx, y + dy])).unwrap();
            prop_assert!((fit.centre_m[0] - x).hypot(fit.centre_m[1] - y) < 1e-3, "{:?}", fit.centre_m);
        }
    }
}
