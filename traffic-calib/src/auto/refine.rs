//! Stage 2 of SG-IPM, the refinement of the first `G`: guided matching (when the IPM stage is
//! off), the IPM passes (the camera warped into the satellite frame, SIFT matched nadir against
//! nadir near `G`'s predictions) and dense patch matching in the final warp. Each step refits `G`
//! with RANSAC and keeps the refit only when it has at least as many inliers.

use std::collections::HashSet;

use super::AutoCalibError;
use super::calibrate::{Fit, PointMatch, Prepared, continuous, dedup_pairs, rename};
use super::coarse::{Coarse, MIN_MATCHES};
use super::features::sift;
use super::guided::guided_matches;
use super::ipm::{self, Warp};
use super::options::AutoCalibOptions;
use crate::Point2;

/// The refined fit and what the refinement found.
pub(super) struct Refined {
    /// The current fit.
    pub fit: Fit,
    /// The warp of the last IPM pass when it was made with the current `G` (the dense stage
    /// reuses it instead of warping again).
    warp: Option<Warp>,
    /// Tentative matches the accepted IPM pass found in the warp (0 without one).
    pub ipm_matches: usize,
    /// Tentative dense patch matches of the accepted dense refit (0 without one).
    pub dense_matches: usize,
}

/// Guided matching after stage 1, only when the IPM stage is off: the camera keypoints matched
/// near `G`'s predictions, `G` refitted.
pub(super) fn guided(
    fit: Fit,
    coarse: &Coarse,
    prepared: &Prepared,
    options: &AutoCalibOptions,
) -> Result<Fit, AutoCalibError> {
    if !options.guided_matching || options.ipm_passes > 0 {
        return Ok(fit);
    }
    let guided = guided_matches(
        fit.g(),
        &fit.matches,
        &coarse.camera_features,
        &coarse.satellite_features,
        &prepared.distortion,
        options,
    );
    if guided.len() > fit.matches.len() {
        let second = Fit::ransac(guided, &prepared.ransac)?;
        if second.result.inlier_count >= fit.result.inlier_count {
            return Ok(second);
        }
    }
    Ok(fit)
}

/// The IPM passes: warp the camera into the satellite frame with the current `G` and match nadir
/// against nadir near `G`'s predictions; repeat with the improved `G`. Stops early when a pass
/// finds too little or its refit has fewer inliers.
pub(super) fn ipm(
    mut fit: Fit,
    coarse: &Coarse,
    prepared: &Prepared,
    options: &AutoCalibOptions,
) -> Result<Refined, AutoCalibError> {
    let mut last_warp = None;
    let mut ipm_matches = 0;
    // How far the previous pass moved G: while G still moves by pixels, the next pass searches
    // as far as the first (a first G from a weaker view is off by more than the narrow radius
    // in parts of the image, which would then never match).
    let mut moved = f64::INFINITY;
    for pass in 0..options.ipm_passes {
        let radius = if pass == 0 && coarse.seeded && !options.start_from_manual_pairs {
            // A fallback seed is only as good as the clicks: search as far as it is trusted.
            // (Hint pairs chosen as the start are searched like any first G.)
            options
                .ipm_search_radius_px
                .max(options.manual_seed_radius_px)
        } else if pass == 0 || moved > WIDE_SEARCH_MOVED_PX {
            options.ipm_search_radius_px
        } else {
            options
                .ipm_search_radius_px
                .min(2.0 * options.ransac_threshold_px)
        };
        let Some(warp) = warp(&fit, prepared, options) else {
            break;
        };
        let mut candidates = warp_matches(&warp, &fit, coarse, prepared, radius, options)?;
        let found = candidates.len();
        // The global matches at satellite keypoints the warp did not match stay candidates.
        let key = |p: &Point2<f64>| ((p.x * 2.0).round() as i64, (p.y * 2.0).round() as i64);
        let taken: HashSet<(i64, i64)> = candidates.iter().map(|m| key(&m.satellite)).collect();
        candidates.extend(
            coarse
                .fit
                .matches
                .iter()
                .filter(|m| !taken.contains(&key(&m.satellite)) && !is_hint(m, prepared, options))
                .copied(),
        );
        dedup_pairs(&mut candidates);
        if candidates.len() < MIN_MATCHES {
            last_warp = Some(warp);
            break;
        }
        let refined = Fit::ransac(candidates, &prepared.ransac)?;
        if refined.result.inlier_count < fit.result.inlier_count {
            last_warp = Some(warp);
            break;
        }
        moved = movement_px(fit.g(), refined.g(), prepared);
        fit = refined;
        ipm_matches = found;
        // G has stopped moving: another warp would show the same.
        if moved < STILL_PX {
            break;
        }
    }
    Ok(Refined {
        fit,
        warp: last_warp,
        ipm_matches,
        dense_matches: 0,
    })
}

/// Whether `m` is one of the hint pairs the refinement started from: those are a start, not
/// evidence, so no refit counts them (which keeps the manual-pairs gate an independent check).
fn is_hint(m: &PointMatch, prepared: &Prepared, options: &AutoCalibOptions) -> bool {
    options.start_from_manual_pairs
        && prepared
            .manual
            .iter()
            .any(|(c, s)| *c == m.camera_undistorted && *s == m.satellite)
}

/// After a pass that moved `G` by more than this (median, satellite pixels), the next pass
/// searches with the first pass's radius.
const WIDE_SEARCH_MOVED_PX: f64 = 1.0;

/// An IPM pass that moves `G` by less than this (median over the camera image, satellite
/// pixels) ends the passes.
const STILL_PX: f64 = 0.25;

/// Median distance (satellite pixels) between where `a` and `b` put a 9×9 grid over the lower
/// two thirds of the camera image (the ground of a traffic camera); infinite when they cannot
/// be compared there.
fn movement_px(a: &crate::Homography, b: &crate::Homography, prepared: &Prepared) -> f64 {
    let (w, h) = prepared.camera.dimensions();
    let (w, h) = (f64::from(w), f64::from(h));
    let mut d: Vec<f64> = (0..9)
        .flat_map(|i| (0..9).map(move |j| (i, j)))
        .filter_map(|(i, j)| {
            let p = prepared.distortion.undistort(Point2::new(
                w * (f64::from(i) + 0.5) / 9.0,
                h * (1.0 + 2.0 * (f64::from(j) + 0.5) / 9.0) / 3.0,
            ));
            let (pa, pb) = (a.apply(p).ok()?, b.apply(p).ok()?);
            Some((pa - pb).norm())
        })
        .collect();
    if d.is_empty() {
        return f64::INFINITY;
    }
    d.sort_by(f64::total_cmp);
    d[d.len() / 2]
}

/// The camera background warped into the satellite frame with the fit's `G`, on the side of
/// `G`'s horizon where its inliers (the ground) lie; `None` without an inlier or when the
/// camera sees too little of the satellite frame.
fn warp(fit: &Fit, prepared: &Prepared, options: &AutoCalibOptions) -> Option<Warp> {
    let side = fit
        .matches
        .iter()
        .find(|m| m.inlier)
        .map(|m| fit.g().depth_sign(m.camera_undistorted))?;
    let (width, height) = prepared.satellite.dimensions();
    ipm::warp_to_satellite(
        &prepared.camera,
        fit.g(),
        &prepared.distortion,
        side,
        options.camera_roi,
        options.satellite_roi,
        width,
        height,
    )
}

/// SIFT keypoints of the warp matched to the satellite's within `radius_px` of each other, mapped
/// back to camera pixels (camera ROI applied).
fn warp_matches(
    warp: &Warp,
    fit: &Fit,
    coarse: &Coarse,
    prepared: &Prepared,
    radius_px: f64,
    options: &AutoCalibOptions,
) -> Result<Vec<PointMatch>, AutoCalibError> {
    let (warped, ratio, max_distance) = match &coarse.learned {
        None => (
            ipm::warp_features(warp, |image| sift(image, &options.satellite_sift)),
            options.matching.ratio,
            f32::INFINITY,
        ),
        // XFeat across seasons: no ratio test (road markings repeat), a cosine floor instead.
        #[cfg(feature = "xfeat")]
        Some(xfeat) => (
            ipm::warp_features(warp, |image| {
                xfeat.detect_grey(image, super::views::XFEAT_TOP_K * 2)
            }),
            1.0,
            (2.0 - 2.0 * options.xfeat_min_cosine).max(0.0).sqrt(),
        ),
        #[cfg(not(feature = "xfeat"))]
        Some(never) => match *never {},
    };
    let warped =
        warped.map_err(|e| rename(e, "camera background warped to the satellite frame"))?;
    let satellite = &coarse.satellite_features;
    let local = ipm::local_matches(&warped, satellite, radius_px, ratio, max_distance);
    Ok(local
        .iter()
        .filter_map(|m| {
            let (camera, camera_undistorted) =
                ipm::camera_point(fit.g(), &prepared.distortion, &warped.keypoints()[m.query])?;
            if options
                .camera_roi
                .is_some_and(|r| !r.contains(camera.x, camera.y))
            {
                return None;
            }
            let s = satellite.keypoints()[m.train];
            Some(PointMatch {
                camera,
                camera_undistorted,
                satellite: continuous(&s),
                descriptor_distance: m.distance,
                error_px: f64::INFINITY,
                inlier: false,
            })
        })
        .collect())
}

/// Dense patch matching in the final warp: a correspondence per textured satellite cell, added
/// to the current matches, `G` refitted.
pub(super) fn dense(
    refined: Refined,
    prepared: &Prepared,
    options: &AutoCalibOptions,
) -> Result<Refined, AutoCalibError> {
    let Refined {
        fit,
        warp: last_warp,
        ipm_matches,
        dense_matches: _,
    } = refined;
    let mut out = Refined {
        fit,
        warp: None,
        ipm_matches,
        dense_matches: 0,
    };
    if options.dense_step_px == 0 {
        return Ok(out);
    }
    let Some(warp) = last_warp.or_else(|| warp(&out.fit, prepared, options)) else {
        return Ok(out);
    };
    let search = options.ransac_threshold_px.ceil() as u32 + 1;
    let dense = ipm::dense_matches(&prepared.satellite, &warp, options.dense_step_px, search);
    let half = nalgebra::Vector2::new(0.5, 0.5);
    let g = out.fit.g();
    let mut candidates: Vec<PointMatch> = dense
        .iter()
        .filter_map(|m| {
            let camera_undistorted = g.apply_inverse(m.warp + half).ok()?;
            let camera = prepared.distortion.distort(camera_undistorted).ok()?;
            if options
                .camera_roi
                .is_some_and(|r| !r.contains(camera.x, camera.y))
            {
                return None;
            }
            Some(PointMatch {
                camera,
                camera_undistorted,
                satellite: m.satellite + half,
                descriptor_distance: f32::NAN,
                error_px: f64::INFINITY,
                inlier: false,
            })
        })
        .collect();
    let found = candidates.len();
    candidates.extend(
        out.fit
            .matches
            .iter()
            .filter(|m| !is_hint(m, prepared, options))
            .copied(),
    );
    dedup_pairs(&mut candidates);
    let refit = Fit::ransac(candidates, &prepared.ransac)?;
    if refit.result.inlier_count >= out.fit.result.inlier_count {
        out.fit = refit;
        out.dense_matches = found;
    }
    Ok(out)
}
