//! Stage 1 of SG-IPM, the coarse fit: ASIFT keypoints of the (downscaled) camera view matched
//! globally against the satellite's SIFT keypoints, RANSAC, and the evidence gates — only to find
//! a first `G` for stage 2. When the cheap view set finds too little, the full one runs at full
//! resolution; when that does too, four or more manual pairs can stand in for the first `G`.

use image::GrayImage;

use super::AutoCalibError;
use super::Gate;
use super::calibrate::{Fit, PointMatch, Prepared, StageFeatures, continuous, dedup_pairs, rename};
use super::features::{AsiftOptions, Features, asift};
use super::gates::check_evidence;
use super::matching::match_features;
use super::options::{AutoCalibOptions, LearnedModel, ManualPair};
use crate::{Homography, Point2, RansacResult};

/// Fewest keypoints an image must keep (ROI applied) to be matched at all.
pub(super) const MIN_KEYPOINTS: usize = 8;
/// Fewest tentative matches worth a RANSAC.
pub(super) const MIN_MATCHES: usize = 8;

/// What stage 1 hands on.
pub(super) struct Coarse {
    /// The camera keypoints that were matched (camera ROI applied; none when seeded).
    pub camera_features: Features,
    /// The satellite keypoints (satellite ROI applied).
    pub satellite_features: Features,
    /// The learned model the features are of (`None`: SIFT); stage 2 matches with the same.
    pub learned: Option<LearnedModel>,
    /// The tentative matches and their RANSAC (the manual pairs when seeded).
    pub fit: Fit,
    /// Whether the cheap view set found too little and the fallback view set ran.
    pub used_fallback: bool,
    /// Whether the manual pairs' homography stands in for an automatic first `G`.
    pub seeded: bool,
}

/// Stage 1: the first `G`, from the cheap ASIFT views, else the fallback (XFeat's view
/// synthesis with [`FeatureMethod::Auto`](super::FeatureMethod::Auto), the full ASIFT view set
/// at full resolution otherwise), else (with four or more manual pairs and the IPM stage on)
/// the manual pairs. With XFeat alone, its views are stage 1; with hint pairs, they are.
pub(super) fn fit(
    prepared: &Prepared,
    features: StageFeatures,
    options: &AutoCalibOptions,
) -> Result<Coarse, AutoCalibError> {
    #[cfg_attr(not(feature = "xfeat"), allow(unused_mut))]
    let StageFeatures {
        camera,
        mut satellite,
        mut learned,
    } = features;
    if options.start_from_manual_pairs {
        return Ok(Coarse {
            camera_features: Features::default(),
            satellite_features: satellite,
            learned,
            fit: seed_stage(&prepared.manual, &options.manual_pairs)?,
            used_fallback: false,
            seeded: true,
        });
    }
    let first = match (&learned, camera) {
        #[cfg(feature = "xfeat")]
        (Some(xfeat), _) => super::views::xfeat_stage(xfeat, &satellite, prepared, options),
        #[cfg(not(feature = "xfeat"))]
        (Some(never), _) => match *never {},
        (None, Some(camera)) => global_stage(camera, &satellite, prepared, options),
        (None, None) => camera_asift(&prepared.camera, &options.asift, options.coarse_max_side_px)
            .map_err(|e| rename(e, "camera background"))
            .and_then(|camera| global_stage(camera, &satellite, prepared, options)),
    };
    let mut used_fallback = false;
    let found = match first {
        Err(e) if is_weak_evidence(&e) && learned.is_none() => {
            match options.features.learned_fallback() {
                #[cfg(feature = "xfeat")]
                Some(xfeat) => {
                    used_fallback = true;
                    satellite = super::views::satellite_features(&xfeat, prepared, options)?;
                    let found = super::views::xfeat_stage(&xfeat, &satellite, prepared, options);
                    learned = Some(xfeat);
                    found
                }
                #[cfg(not(feature = "xfeat"))]
                Some(never) => match never {},
                None => match &options.fallback_asift {
                    Some(fallback) => {
                        used_fallback = true;
                        let camera = camera_asift(&prepared.camera, fallback, 0)
                            .map_err(|e| rename(e, "camera background"))?;
                        global_stage(camera, &satellite, prepared, options)
                    }
                    None => Err(e),
                },
            }
        }
        other => other,
    };
    // Too little for a G of its own, but a person gave four or more pairs: their homography is
    // the first G, and the IPM stage refines it (judged by the min_inliers gate afterwards).
    let mut seeded = false;
    let (camera_features, fit) = match found {
        Ok(found) => found,
        Err(e) if is_weak_evidence(&e) && prepared.manual.len() >= 4 && options.ipm_passes > 0 => {
            seeded = true;
            (
                Features::default(),
                seed_stage(&prepared.manual, &options.manual_pairs)?,
            )
        }
        Err(e) => return Err(e),
    };
    Ok(Coarse {
        camera_features,
        satellite_features: satellite,
        learned,
        fit,
        used_fallback,
        seeded,
    })
}

/// Camera views with a longer side below this are upsampled 2× for their features, pixels.
const SMALL_VIEW_PX: u32 = 640;

/// ASIFT of the camera image, on a copy downscaled to `max_side_px` on its longer side when it
/// is larger (0: full resolution); keypoints in the full image's pixels.
pub(super) fn camera_asift(
    camera: &GrayImage,
    options: &AsiftOptions,
    max_side_px: u32,
) -> Result<Features, AutoCalibError> {
    let (w, h) = camera.dimensions();
    let long = w.max(h);
    // A small view (low-resolution video) is doubled first, as Lowe's SIFT does: its finest
    // octave then holds keypoints that the image alone is too coarse to give.
    let target = if long < SMALL_VIEW_PX {
        2 * long
    } else if max_side_px == 0 {
        long
    } else {
        long.min(max_side_px)
    };
    if target == long {
        return asift(camera, options);
    }
    let f = f64::from(target) / f64::from(long);
    let sw = ((f64::from(w) * f).round() as u32).max(1);
    let sh = ((f64::from(h) * f).round() as u32).max(1);
    let filter = if f > 1.0 {
        image::imageops::FilterType::CatmullRom
    } else {
        image::imageops::FilterType::Triangle
    };
    let small = image::imageops::resize(camera, sw, sh, filter);
    let mut features = asift(&small, options)?;
    features.scale_positions(f64::from(w) / f64::from(sw), f64::from(h) / f64::from(sh));
    Ok(features)
}

/// The manual pairs as stage 1: their homography and the pairs themselves (flagged inliers, so
/// the IPM stage knows which side of the horizon the ground is on; inlier count 0, so any
/// refinement replaces them).
fn seed_stage(
    manual_und: &[(Point2<f64>, Point2<f64>)],
    pairs: &[ManualPair],
) -> Result<Fit, AutoCalibError> {
    let (src, dst): (Vec<_>, Vec<_>) = manual_und.iter().copied().unzip();
    let model = Homography::from_correspondences(&src, &dst)?;
    let residuals: Vec<f64> = manual_und
        .iter()
        .map(|(c, s)| model.transfer_error(*c, *s))
        .collect();
    let matches: Vec<PointMatch> = pairs
        .iter()
        .zip(manual_und)
        .zip(&residuals)
        .map(|((p, (c, s)), &e)| PointMatch {
            camera: p.camera,
            camera_undistorted: *c,
            satellite: *s,
            error_px: e,
            descriptor_distance: f32::NAN,
            inlier: true,
        })
        .collect();
    let mut sorted = residuals.clone();
    sorted.sort_by(f64::total_cmp);
    let n = matches.len();
    Ok(Fit {
        matches,
        result: RansacResult {
            model,
            inliers: vec![true; n],
            rms_error: (sorted.iter().map(|e| e * e).sum::<f64>() / n as f64).sqrt(),
            median_error: sorted[n / 2],
            residuals,
            inlier_count: 0,
            inlier_ratio: 0.0,
            iterations: 0,
        },
    })
}

/// Whether an error only says the evidence was thin (worth a more thorough try).
fn is_weak_evidence(e: &AutoCalibError) -> bool {
    matches!(
        e,
        AutoCalibError::TooFewFeatures {
            what: "camera background",
            ..
        } | AutoCalibError::TooFewMatches { .. }
            | AutoCalibError::GateFailed {
                gate: Gate::MinInliers | Gate::InlierRatio,
                ..
            }
    )
}

/// Stage 1: global ratio-test + mutual matching of the camera features against the satellite,
/// manual seeding, RANSAC, and the evidence gates.
fn global_stage(
    mut cam_features: Features,
    sat_features: &Features,
    prepared: &Prepared,
    options: &AutoCalibOptions,
) -> Result<(Features, Fit), AutoCalibError> {
    if let Some(r) = options.camera_roi {
        cam_features.retain(|k| r.contains(k.x + 0.5, k.y + 0.5));
    }
    if cam_features.len() < MIN_KEYPOINTS {
        return Err(AutoCalibError::TooFewFeatures {
            what: "camera background",
            found: cam_features.len(),
            min: MIN_KEYPOINTS,
        });
    }
    let raw = match_features(&cam_features, sat_features, &options.matching);
    let mut matches: Vec<PointMatch> = raw
        .iter()
        .map(|m| {
            let k = cam_features.keypoints()[m.query];
            let s = sat_features.keypoints()[m.train];
            let camera = continuous(&k);
            PointMatch {
                camera,
                camera_undistorted: prepared.distortion.undistort(camera),
                satellite: continuous(&s),
                descriptor_distance: m.distance,
                error_px: f64::INFINITY,
                inlier: false,
            }
        })
        .collect();
    // SIFT reports a keypoint once per dominant orientation: keep one pair per location.
    dedup_pairs(&mut matches);
    if prepared.manual.len() >= 4 {
        let (src, dst): (Vec<_>, Vec<_>) = prepared.manual.iter().copied().unzip();
        let seed = Homography::from_correspondences(&src, &dst)?;
        let r = options.manual_seed_radius_px;
        matches.retain(|m| seed.transfer_error(m.camera_undistorted, m.satellite) < r);
    }
    if matches.len() < MIN_MATCHES {
        return Err(AutoCalibError::TooFewMatches {
            found: matches.len(),
            min: MIN_MATCHES,
        });
    }
    let fit = Fit::ransac(matches, &prepared.ransac)?;
    let (inliers, tentative) = (fit.result.inlier_count, fit.matches.len());
    let ratio = inliers as f64 / tentative as f64;
    // The evidence gates judge these unguided matches: later stages search near G's
    // predictions, so their matches agree with G by construction.
    check_evidence(inliers, tentative, ratio, &options.gates)?;
    Ok((cam_features, fit))
}
