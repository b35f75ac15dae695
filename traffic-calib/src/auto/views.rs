//! Stage 1 with learned features: view synthesis. XFeat is neither rotation- nor
//! tilt-invariant, and an oblique camera sees the ground foreshortened along its vertical and
//! turned by its heading relative to a north-up satellite image. So the camera image is
//! resampled into views that undo a range of both (vertical stretch `t` × in-plane rotation over
//! the full circle), each view is matched against the satellite image (mutual nearest
//! neighbours by cosine), and the view whose RANSAC homography is best supported *and*
//! physically plausible gives the first `G`.

use image::{GrayImage, Luma};
use imageproc::geometric_transformations::{Border, Interpolation, Projection, warp_into};

use super::AutoCalibError;
use super::calibrate::{Fit, PointMatch, Prepared, continuous, satellite_roi};
use super::coarse::MIN_MATCHES;
use super::features::Features;
use super::gates::check_evidence;
use super::matching::{MatchOptions, match_features};
use super::options::AutoCalibOptions;
use super::xfeat::XFeat;
use crate::{Homography, Point2};

/// The camera is matched at this longer side at most (the near field of a traffic camera is far
/// finer than any satellite image; stage 1 only needs a first G).
const VIEW_BASE_SIDE_PX: f64 = 640.0;
/// A synthesised view is capped at this longer side, pixels.
const VIEW_MAX_SIDE_PX: f64 = 1280.0;
/// Vertical stretches simulated: ground 40°, 24° and 14° below the horizon.
const STRETCHES: [f64; 3] = [1.5, 2.5, 4.0];
/// In-plane rotation step, degrees (XFeat matches across about ±15° of rotation).
const ROTATION_STEP_DEG: f64 = 30.0;
/// Keypoints kept per view and for the satellite image.
pub(super) const XFEAT_TOP_K: usize = 4096;
/// Stage 1's global matching: mutual nearest neighbours with cosine above 0.82 (the
/// reference implementation's threshold), i.e. distance below √(2 − 2·0.82) on unit vectors.
const GLOBAL_MAX_DISTANCE: f32 = 0.6;

/// One simulated view: `view = A · camera + offset`.
#[derive(Debug, Clone, Copy)]
struct View {
    /// Row-major 2×3 affine map from camera pixels to view pixels.
    affine: [f64; 6],
    width: u32,
    height: u32,
}

impl View {
    fn new(camera_w: u32, camera_h: u32, stretch: f64, rotation_deg: f64) -> Self {
        let (w, h) = (f64::from(camera_w), f64::from(camera_h));
        let base = (VIEW_BASE_SIDE_PX / w.max(h)).min(1.0);
        let (s, c) = rotation_deg.to_radians().sin_cos();
        // R(θ) · diag(1, t) · base
        let mut a = [c * base, -s * stretch * base, s * base, c * stretch * base];
        let corners = [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
            .map(|(x, y)| (a[0] * x + a[1] * y, a[2] * x + a[3] * y));
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for (x, y) in corners {
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x);
            y1 = y1.max(y);
        }
        let cap = (VIEW_MAX_SIDE_PX / (x1 - x0).max(y1 - y0)).min(1.0);
        a.iter_mut().for_each(|v| *v *= cap);
        Self {
            affine: [a[0], a[1], -x0 * cap, a[2], a[3], -y0 * cap],
            width: ((x1 - x0) * cap).ceil().max(1.0) as u32,
            height: ((y1 - y0) * cap).ceil().max(1.0) as u32,
        }
    }

    fn projection(&self) -> Option<Projection> {
        let a = self.affine;
        Projection::from_matrix([
            a[0] as f32,
            a[1] as f32,
            a[2] as f32,
            a[3] as f32,
            a[4] as f32,
            a[5] as f32,
            0.0,
            0.0,
            1.0,
        ])
    }

    /// The camera pixel a view pixel shows.
    fn camera_point(&self, x: f64, y: f64) -> (f64, f64) {
        let a = self.affine;
        let (u, v) = (x - a[2], y - a[5]);
        let det = a[0] * a[4] - a[1] * a[3];
        ((a[4] * u - a[1] * v) / det, (-a[3] * u + a[0] * v) / det)
    }
}

/// The views of stage 1: every stretch × rotation over the full circle.
fn views(camera_w: u32, camera_h: u32) -> Vec<View> {
    let steps = (360.0 / ROTATION_STEP_DEG).round() as usize;
    STRETCHES
        .iter()
        .flat_map(|&t| {
            (0..steps).map(move |k| View::new(camera_w, camera_h, t, k as f64 * ROTATION_STEP_DEG))
        })
        .collect()
}

/// XFeat keypoints of one synthesised view, in camera pixels (centres at integers), without
/// those whose 8×8 cell reaches past the camera image.
fn view_features(
    xfeat: &XFeat,
    camera: &GrayImage,
    view: &View,
) -> Result<Features, AutoCalibError> {
    let Some(projection) = view.projection() else {
        return Ok(Features::default());
    };
    let mut out = GrayImage::new(view.width, view.height);
    warp_into(
        camera,
        projection,
        Interpolation::Bilinear,
        Border::Constant(Luma([128])),
        &mut out,
    );
    let mut f = xfeat.detect_grey(&out, XFEAT_TOP_K)?;
    let (w, h) = (f64::from(camera.width()), f64::from(camera.height()));
    // One view pixel is at most 1/base camera pixels: 8 view pixels of margin, in camera pixels.
    let margin = 8.0 * (w.max(h) / VIEW_BASE_SIDE_PX).max(1.0);
    f.map_positions(|x, y| {
        let (cx, cy) = view.camera_point(x, y);
        (cx >= margin && cy >= margin && cx < w - margin && cy < h - margin).then_some((cx, cy))
    });
    Ok(f)
}

/// Stage 1 stops after a ring of rotations once its best view has this many times the
/// `min_inliers` gate's inliers and another view agrees with it.
const STRONG_VIEW_GATES: usize = 4;
/// Two views' `G` agree when they map the best view's inliers within this many RANSAC
/// thresholds of each other (median).
const AGREEMENT_THRESHOLDS: f64 = 3.0;

/// Whether another plausible view (with at least the `min_inliers` gate's support) put the
/// best view's inliers where the best view's `G` does, within `agree_px` (median): two views
/// of different stretch or rotation matched on their own find the same ground only when it is
/// the right one.
fn corroborated(best: &Fit, others: &[(usize, Homography)], agree_px: f64) -> bool {
    let points: Vec<Point2<f64>> = best
        .matches
        .iter()
        .filter(|m| m.inlier)
        .map(|m| m.camera_undistorted)
        .collect();
    let Some(mine): Option<Vec<Point2<f64>>> =
        points.iter().map(|&p| best.g().apply(p).ok()).collect()
    else {
        return false;
    };
    others.iter().filter(|(_, g)| g != best.g()).any(|(_, g)| {
        let mut d: Vec<f64> = points
            .iter()
            .zip(&mine)
            .map(|(&p, q)| g.apply(p).map_or(f64::INFINITY, |r| (r - q).norm()))
            .collect();
        if d.is_empty() {
            return false;
        }
        d.sort_by(f64::total_cmp);
        d[d.len() / 2] <= agree_px
    })
}

/// The best view so far and its first `G`.
struct Candidate {
    camera_features: Features,
    fit: Fit,
}

/// Whether `G` is a camera's view of the ground: the lower half of the image (the near
/// ground of any traffic camera) lies on the inliers' side of the horizon, unmirrored, and maps
/// to a region no larger than 16 satellite images (a lower half spread over kilometres is a
/// degenerate fit, not a street).
fn plausible(g: &Homography, fit: &Fit, camera_w: f64, camera_h: f64, satellite_area: f64) -> bool {
    let Some(side) = fit
        .matches
        .iter()
        .find(|m| m.inlier)
        .map(|m| g.depth_sign(m.camera_undistorted))
    else {
        return false;
    };
    let mut corners = Vec::new();
    for (fx, fy) in [(0.0, 0.5), (1.0, 0.5), (1.0, 1.0), (0.0, 1.0)] {
        let p = Point2::new(fx * camera_w, fy * camera_h);
        if g.depth_sign(p) != side {
            return false;
        }
        match (g.apply(p), g.jacobian(p)) {
            (Ok(s), Ok(j)) if j.determinant() > 0.0 => corners.push(s),
            _ => return false,
        }
    }
    let area = 0.5
        * (0..4)
            .map(|i| {
                let (a, b) = (corners[i], corners[(i + 1) % 4]);
                a.x * b.y - b.x * a.y
            })
            .sum::<f64>()
            .abs();
    area.is_finite() && area <= 16.0 * satellite_area
}

/// XFeat of the satellite image, ROI applied (twice the keypoints of a view: it is matched
/// against every view and, in stage 2, against the warp).
pub(super) fn satellite_features(
    xfeat: &XFeat,
    prepared: &Prepared,
    options: &AutoCalibOptions,
) -> Result<Features, AutoCalibError> {
    let f = xfeat.detect_grey(&prepared.satellite, 2 * XFEAT_TOP_K)?;
    satellite_roi(f, options)
}

/// Stage 1 with XFeat: the views matched against the satellite's features, a ring of rotations
/// per stretch, until a ring ends with a strong best view that another view corroborates (or all
/// views are done); the plausible view with the most inliers wins and must pass the evidence
/// gates. Stopping early takes 2.2–4.9 s instead of 7.8–10 s on the four traffic-sim presets;
/// stage 2 then starts from a weaker view and needs more passes, which it makes only while `G`
/// moves.
pub(super) fn xfeat_stage(
    xfeat: &XFeat,
    satellite: &Features,
    prepared: &Prepared,
    options: &AutoCalibOptions,
) -> Result<(Features, Fit), AutoCalibError> {
    let camera = &prepared.camera;
    let (cw, ch) = camera.dimensions();
    let (sw, sh) = prepared.satellite.dimensions();
    let matching = MatchOptions {
        ratio: 1.0,
        mutual: true,
    };
    let mut best: Option<Candidate> = None;
    // Every plausible view's G with its support, for corroborating the best one.
    let mut plausible_fits: Vec<(usize, Homography)> = Vec::new();
    let mut most_matches = 0;
    let agree_px = AGREEMENT_THRESHOLDS * options.ransac_threshold_px;
    let ring = (360.0 / ROTATION_STEP_DEG).round() as usize;
    for (index, view) in views(cw, ch).into_iter().enumerate() {
        // After each full ring of rotations: a first G that is well supported and that
        // another view found as well is enough; stage 2 refines it.
        if index > 0
            && index % ring == 0
            && best.as_ref().is_some_and(|b| {
                b.fit.result.inlier_count >= STRONG_VIEW_GATES * options.gates.min_inliers
                    && corroborated(&b.fit, &plausible_fits, agree_px)
            })
        {
            break;
        }
        let mut features = view_features(xfeat, camera, &view)?;
        if let Some(r) = options.camera_roi {
            features.retain(|k| r.contains(k.x + 0.5, k.y + 0.5));
        }
        let matches: Vec<PointMatch> = match_features(&features, satellite, &matching)
            .iter()
            .filter(|m| m.distance < GLOBAL_MAX_DISTANCE)
            .map(|m| {
                let camera = continuous(&features.keypoints()[m.query]);
                PointMatch {
                    camera,
                    camera_undistorted: prepared.distortion.undistort(camera),
                    satellite: continuous(&satellite.keypoints()[m.train]),
                    descriptor_distance: m.distance,
                    error_px: f64::INFINITY,
                    inlier: false,
                }
            })
            .collect();
        most_matches = most_matches.max(matches.len());
        if matches.len() < MIN_MATCHES {
            continue;
        }
        let Ok(fit) = Fit::ransac(matches, &prepared.ransac) else {
            continue;
        };
        if !plausible(
            fit.g(),
            &fit,
            f64::from(cw),
            f64::from(ch),
            f64::from(sw) * f64::from(sh),
        ) {
            continue;
        }
        if fit.result.inlier_count >= options.gates.min_inliers {
            plausible_fits.push((fit.result.inlier_count, fit.g().clone()));
        }
        if best
            .as_ref()
            .is_none_or(|b| fit.result.inlier_count > b.fit.result.inlier_count)
        {
            best = Some(Candidate {
                camera_features: features,
                fit,
            });
        }
    }
    let Some(best) = best else {
        return Err(AutoCalibError::TooFewMatches {
            found: most_matches,
            min: MIN_MATCHES,
        });
    };
    let (inliers, tentative) = (best.fit.result.inlier_count, best.fit.matches.len());
    check_evidence(
        inliers,
        tentative,
        inliers as f64 / tentative as f64,
        &options.gates,
    )?;
    Ok((best.camera_features, best.fit))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::RansacResult;

    /// A fit whose inliers are a grid of camera points and whose `G` is `g`.
    fn fit_of(g: &Homography, inliers: usize) -> Fit {
        let matches: Vec<PointMatch> = (0..25)
            .map(|i| {
                let camera = Point2::new(
                    100.0 + 40.0 * f64::from(i % 5),
                    300.0 + 30.0 * f64::from(i / 5),
                );
                PointMatch {
                    camera,
                    camera_undistorted: camera,
                    satellite: g.apply(camera).unwrap(),
                    descriptor_distance: 0.1,
                    error_px: 0.0,
                    inlier: true,
                }
            })
            .collect();
        Fit {
            result: RansacResult {
                model: g.clone(),
                inliers: vec![true; matches.len()],
                rms_error: 0.0,
                median_error: 0.0,
                residuals: vec![0.0; matches.len()],
                inlier_count: inliers,
                inlier_ratio: 1.0,
                iterations: 1,
            },
            matches,
        }
    }

    fn shifted(dx: f64) -> Homography {
        Homography::from_matrix(nalgebra::Matrix3::new(
            0.5,
            0.1,
            20.0 + dx,
            0.0,
            0.8,
            5.0,
            0.0,
            0.0005,
            1.0,
        ))
        .unwrap()
    }

    #[test]
    fn a_view_is_corroborated_only_by_another_view_that_agrees() {
        let best = fit_of(&shifted(0.0), 200);
        // Itself: no corroboration.
        assert!(!corroborated(&best, &[(200, shifted(0.0))], 9.0));
        // Another view 5 px off agrees within 9 px; one 30 px off does not.
        assert!(corroborated(
            &best,
            &[(200, shifted(0.0)), (40, shifted(5.0))],
            9.0
        ));
        assert!(!corroborated(
            &best,
            &[(200, shifted(0.0)), (40, shifted(30.0))],
            9.0
        ));
    }

    #[test]
    fn a_view_maps_back_to_the_camera_pixel_it_shows() {
        for v in views(1920, 1080) {
            let a = v.affine;
            for (x, y) in [(0.0, 0.0), (1919.0, 0.0), (700.5, 800.25), (1919.0, 1079.0)] {
                let (u, w) = (a[0] * x + a[1] * y + a[2], a[3] * x + a[4] * y + a[5]);
                assert!(u >= -1e-6 && w >= -1e-6 && u <= f64::from(v.width) + 1e-6);
                assert!(w <= f64::from(v.height) + 1e-6);
                let (bx, by) = v.camera_point(u, w);
                assert!((bx - x).abs() < 1e-6 && (by - y).abs() < 1e-6);
            }
            assert!(v.width.max(v.height) as f64 <= VIEW_MAX_SIDE_PX + 1.0);
        }
        assert_eq!(views(640, 480).len(), 36);
    }
}
