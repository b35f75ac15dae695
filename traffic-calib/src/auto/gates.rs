//! The quality gates of SG-IPM ([`Gate`]): the input checks, the evidence gates of stage 1 and
//! the gates on the final fit, with the measurements (spread, median error, ...) they judge.

use image::GrayImage;

use super::calibrate::{AutoReport, Prepared};
use super::coarse::Coarse;
use super::options::{AutoCalibOptions, QualityGates, Rect};
use super::prepare::grey_std_dev;
use super::refine::Refined;
use super::{AutoCalibError, Gate};
use crate::{Homography, Point2};

/// Smallest width and height of an image worth calibrating, pixels.
const MIN_SIDE: u32 = 48;
/// Smallest grey-level standard deviation of an image with texture to match.
const MIN_STD_DEV: f64 = 2.0;

/// Refuses an image too small or too flat (no texture) to find features in.
pub(super) fn check_image(what: &'static str, img: &GrayImage) -> Result<(), AutoCalibError> {
    if img.width() < MIN_SIDE || img.height() < MIN_SIDE {
        return Err(AutoCalibError::ImageTooSmall {
            what,
            width: img.width(),
            height: img.height(),
            min: MIN_SIDE,
        });
    }
    let std_dev = grey_std_dev(img);
    if std_dev < MIN_STD_DEV {
        return Err(AutoCalibError::NoTexture {
            what,
            std_dev,
            min: MIN_STD_DEV,
        });
    }
    Ok(())
}

/// What a person can give when stage 1 finds no first `G` on its own.
const HINT_ADVICE: &str = "give 4 or more rough camera ↔ satellite pairs as a start (hint pairs, \
     `calibrate --hint-points`), or a camera/satellite ROI around the road both images show";

fn gate_error(gate: Gate, measured: f64, required: f64, detail: String) -> AutoCalibError {
    AutoCalibError::GateFailed {
        gate,
        measured,
        required,
        detail,
    }
}

/// The evidence gates of stage 1: enough inliers, and a large enough share of the tentative
/// matches.
pub(super) fn check_evidence(
    inliers: usize,
    tentative: usize,
    ratio: f64,
    gates: &QualityGates,
) -> Result<(), AutoCalibError> {
    if inliers < gates.min_inliers {
        return Err(gate_error(
            Gate::MinInliers,
            inliers as f64,
            gates.min_inliers as f64,
            format!(
                "{inliers} distinct inliers of {tentative} tentative matches, {} fewer than the {} required; \
                 the images may not show the same place: {HINT_ADVICE}",
                gates.min_inliers - inliers,
                gates.min_inliers
            ),
        ));
    }
    if ratio < gates.min_inlier_ratio {
        return Err(gate_error(
            Gate::InlierRatio,
            ratio,
            gates.min_inlier_ratio,
            format!(
                "only {:.1}% of {tentative} tentative matches are inliers, {:.1} points below the {:.1}% required; {HINT_ADVICE}",
                100.0 * ratio,
                100.0 * (gates.min_inlier_ratio - ratio),
                100.0 * gates.min_inlier_ratio
            ),
        ));
    }
    Ok(())
}

/// The quality-gate stage: measures the final fit (spread, median error, manual pairs) into
/// the report and refuses it when a gate fails.
pub(super) fn judge(
    refined: &Refined,
    coarse: &Coarse,
    prepared: &Prepared,
    options: &AutoCalibOptions,
) -> Result<AutoReport, AutoCalibError> {
    let fit = &refined.fit;
    let g = fit.g();
    let inlier_count = fit.result.inlier_count;
    if coarse.seeded && inlier_count < options.gates.min_inliers {
        return Err(gate_error(
            Gate::MinInliers,
            inlier_count as f64,
            options.gates.min_inliers as f64,
            format!(
                "the automatic matching found too little on its own, and refining the {} manual \
                 pairs by inverse perspective mapping found only {} inliers, {} fewer than the {} \
                 required; the ground may be seen too obliquely to match",
                prepared.manual.len(),
                inlier_count,
                options.gates.min_inliers - inlier_count,
                options.gates.min_inliers
            ),
        ));
    }
    let (cw, ch) = prepared.background.dimensions();
    let roi_area = options
        .camera_roi
        .map(|r| {
            Rect::new(
                r.x0.max(0.0),
                r.y0.max(0.0),
                r.x1.min(f64::from(cw)),
                r.y1.min(f64::from(ch)),
            )
            .area()
        })
        .unwrap_or(f64::from(cw) * f64::from(ch));
    let inlier_pts: Vec<Point2<f64>> = fit
        .matches
        .iter()
        .filter(|m| m.inlier)
        .map(|m| m.camera_undistorted)
        .collect();
    let hull = convex_hull(&inlier_pts);
    let spread = polygon_area(&hull) / roi_area.max(1.0);
    let mut inlier_errors: Vec<f64> = fit
        .matches
        .iter()
        .filter(|m| m.inlier)
        .map(|m| m.error_px)
        .collect();
    inlier_errors.sort_by(f64::total_cmp);
    let median_error_px = if inlier_errors.is_empty() {
        f64::INFINITY
    } else {
        inlier_errors[inlier_errors.len() / 2]
    };
    let manual_max_error_px = prepared
        .manual
        .iter()
        .map(|(c, s)| g.transfer_error(*c, *s))
        .fold(f64::NAN, f64::max);
    let first = &coarse.fit;
    let report = AutoReport {
        camera_keypoints: coarse.camera_features.len(),
        satellite_keypoints: coarse.satellite_features.len(),
        tentative_matches: first.matches.len(),
        inliers: first.result.inlier_count,
        inlier_ratio: first.result.inlier_count as f64 / first.matches.len() as f64,
        final_inliers: inlier_pts.len(),
        spread,
        median_error_px,
        manual_max_error_px,
        ransac_iterations: fit.result.iterations,
        ipm_matches: refined.ipm_matches,
        dense_matches: refined.dense_matches,
        used_fallback: coarse.used_fallback,
        seeded_by_manual_pairs: coarse.seeded,
    };
    check_gates(
        g,
        &hull,
        &inlier_pts,
        &report,
        &options.gates,
        !prepared.manual.is_empty(),
    )?;
    Ok(report)
}

/// The gates on the final fit: spread, folding, orientation, reprojection, manual pairs.
fn check_gates(
    g: &Homography,
    hull: &[Point2<f64>],
    inliers: &[Point2<f64>],
    r: &AutoReport,
    gates: &QualityGates,
    has_manual: bool,
) -> Result<(), AutoCalibError> {
    let n = inliers.len() as f64;
    if r.spread < gates.min_spread {
        return Err(gate_error(
            Gate::Spread,
            r.spread,
            gates.min_spread,
            format!(
                "the inliers cover {:.1}% of the camera image, less than the {:.1}% required \
                 ({:.1}× too small); G is not constrained over the rest of the ground",
                100.0 * r.spread,
                100.0 * gates.min_spread,
                gates.min_spread / r.spread.max(1e-12)
            ),
        ));
    }
    // A camera above the ground never sees it mirrored: det J > 0 wherever it sees the ground,
    // and the horizon (w = 0) must not cross the inliers (that would fold the ground plane).
    let m = g.matrix();
    let w = |p: &Point2<f64>| m[(2, 0)] * p.x + m[(2, 1)] * p.y + m[(2, 2)];
    let positive_w = inliers.iter().filter(|p| w(p) > 0.0).count();
    let folded = positive_w.min(inliers.len() - positive_w);
    let hull_sides = hull.iter().filter(|p| w(p) > 0.0).count();
    let hull_folded = hull_sides.min(hull.len() - hull_sides);
    if folded > 0 || hull_folded > 0 {
        return Err(gate_error(
            Gate::Folded,
            folded.max(hull_folded) as f64,
            0.0,
            format!(
                "the horizon of G runs through the inliers ({} of {} inliers lie beyond it); \
                 the ground plane would be folded",
                folded.max(hull_folded),
                inliers.len()
            ),
        ));
    }
    let centroid = Point2::from(
        inliers
            .iter()
            .fold(nalgebra::Vector2::zeros(), |a, p| a + p.coords)
            / n.max(1.0),
    );
    let det = g
        .jacobian(centroid)
        .map(|j| j.determinant())
        .unwrap_or(f64::NAN);
    if det.is_nan() || det <= 0.0 {
        return Err(gate_error(
            Gate::Orientation,
            det,
            0.0,
            format!(
                "G mirrors the image (Jacobian determinant {det:.3e} at the inliers' centroid, \
                 must be > 0); a camera above the ground cannot see it mirrored"
            ),
        ));
    }
    if r.median_error_px > gates.max_median_error_px {
        return Err(gate_error(
            Gate::Reprojection,
            r.median_error_px,
            gates.max_median_error_px,
            format!(
                "median inlier error {:.2} px exceeds {:.2} px by {:.2} px",
                r.median_error_px,
                gates.max_median_error_px,
                r.median_error_px - gates.max_median_error_px
            ),
        ));
    }
    if has_manual
        && (r.manual_max_error_px.is_nan() || r.manual_max_error_px > gates.max_manual_error_px)
    {
        return Err(gate_error(
            Gate::ManualPairs,
            r.manual_max_error_px,
            gates.max_manual_error_px,
            format!(
                "a manual pair is {:.1} px from where G maps it, {:.1} px more than the {:.1} px allowed",
                r.manual_max_error_px,
                r.manual_max_error_px - gates.max_manual_error_px,
                gates.max_manual_error_px
            ),
        ));
    }
    Ok(())
}

/// Convex hull (Andrew's monotone chain), counter-clockwise in a y-up sense.
fn convex_hull(points: &[Point2<f64>]) -> Vec<Point2<f64>> {
    let mut p: Vec<Point2<f64>> = points.to_vec();
    p.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cross = |o: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>| {
        (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x)
    };
    let mut hull: Vec<Point2<f64>> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &Point2<f64>>> = if pass == 0 {
            Box::new(p.iter())
        } else {
            Box::new(p.iter().rev())
        };
        for q in iter {
            while hull.len() >= start + 2
                && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], q) <= 0.0
            {
                hull.pop();
            }
            hull.push(*q);
        }
        hull.pop();
    }
    hull
}

/// Area of a simple polygon (shoelace).
fn polygon_area(poly: &[Point2<f64>]) -> f64 {
    if poly.len() < 3 {
        return 0.0;
    }
    let mut a = 0.0;
    for i in 0..poly.len() {
        let (p, q) = (poly[i], poly[(i + 1) % poly.len()]);
        a += p.x * q.y - q.x * p.y;
    }
    0.5 * a.abs()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hull_and_area_of_a_square_with_interior_points() {
        let pts: Vec<Point2<f64>> = [
            (0.0, 0.0),
            (4.0, 0.0),
            (4.0, 2.0),
            (0.0, 2.0),
            (1.0, 1.0),
            (2.0, 0.5),
        ]
        .iter()
        .map(|&(x, y)| Point2::new(x, y))
        .collect();
        let h = convex_hull(&pts);
        assert_eq!(h.len(), 4);
        assert!((polygon_area(&h) - 8.0).abs() < 1e-12);
        assert_eq!(polygon_area(&convex_hull(&pts[..2])), 0.0);
    }
}
