//! Guided matching, stage 2 without the IPM warp: with the first `G`, each camera keypoint is
//! matched to the satellite keypoint near where `G` puts it.

use super::calibrate::{PointMatch, continuous, dedup_pairs};
use super::features::Features;
use super::options::AutoCalibOptions;
use crate::{Homography, Point2, RadialDistortion};

/// Guided matching: with the first `G`, every camera keypoint looks for the satellite keypoint
/// near `G(camera)` (within 2τ) with the closest descriptor, accepted when that distance is no
/// worse than the 90th percentile of the first inliers' distances. Recovers the correct pairs the
/// global ratio test dropped (repetitive texture, strong foreshortening); one pair per satellite
/// keypoint, the tentative matches kept.
pub(super) fn guided_matches(
    g: &Homography,
    matches: &[PointMatch],
    cam: &Features,
    sat: &Features,
    distortion: &RadialDistortion,
    options: &AutoCalibOptions,
) -> Vec<PointMatch> {
    let mut inlier_d: Vec<f32> = matches
        .iter()
        .filter(|m| m.inlier)
        .map(|m| m.descriptor_distance)
        .collect();
    if inlier_d.is_empty() {
        return matches.to_vec();
    }
    inlier_d.sort_by(f32::total_cmp);
    let max_d = inlier_d[(inlier_d.len() * 9 / 10).min(inlier_d.len() - 1)];
    let radius = 2.0 * options.ransac_threshold_px;
    let cell = radius.max(1.0);
    let mut grid: std::collections::HashMap<(i64, i64), Vec<usize>> =
        std::collections::HashMap::new();
    for (j, k) in sat.keypoints().iter().enumerate() {
        grid.entry(((k.x / cell).floor() as i64, (k.y / cell).floor() as i64))
            .or_default()
            .push(j);
    }
    let ground_side = {
        let m = g.matrix();
        let c = matches
            .iter()
            .find(|m| m.inlier)
            .map(|m| m.camera_undistorted);
        c.map(|p| (m[(2, 0)] * p.x + m[(2, 1)] * p.y + m[(2, 2)]).signum())
            .unwrap_or(1.0)
    };
    // best[j] = (descriptor distance, camera keypoint) for satellite keypoint j.
    let mut best: std::collections::HashMap<usize, (f32, usize)> = std::collections::HashMap::new();
    for (i, k) in cam.keypoints().iter().enumerate() {
        let q = distortion.undistort(continuous(k));
        if g.depth_sign(q) != ground_side {
            continue;
        }
        // Back to the keypoints' convention (centres at integers) for the grid.
        let Ok(s) = g.apply(q).map(|s| Point2::new(s.x - 0.5, s.y - 0.5)) else {
            continue;
        };
        let (cx, cy) = ((s.x / cell).floor() as i64, (s.y / cell).floor() as i64);
        let mut cand: Option<(f32, usize)> = None;
        for dy in -1..=1 {
            for dx in -1..=1 {
                let Some(list) = grid.get(&(cx + dx, cy + dy)) else {
                    continue;
                };
                for &j in list {
                    let sk = sat.keypoints()[j];
                    if (sk.x - s.x).hypot(sk.y - s.y) > radius {
                        continue;
                    }
                    let d: f32 = cam
                        .descriptor(i)
                        .iter()
                        .zip(sat.descriptor(j))
                        .map(|(a, b)| (a - b) * (a - b))
                        .sum::<f32>()
                        .sqrt();
                    if cand.is_none_or(|c| d < c.0) {
                        cand = Some((d, j));
                    }
                }
            }
        }
        if let Some((d, j)) = cand
            && d <= max_d
        {
            let e = best.entry(j).or_insert((f32::MAX, usize::MAX));
            if d < e.0 {
                *e = (d, i);
            }
        }
    }
    let mut out = matches.to_vec();
    for (j, (d, i)) in best {
        let k = cam.keypoints()[i];
        let sk = sat.keypoints()[j];
        let camera = continuous(&k);
        out.push(PointMatch {
            camera,
            camera_undistorted: distortion.undistort(camera),
            satellite: continuous(&sk),
            descriptor_distance: d,
            error_px: f64::INFINITY,
            inlier: false,
        });
    }
    // Deterministic order whatever the hash map did, then one pair per location.
    let tail = &mut out[matches.len()..];
    tail.sort_by(|a, b| {
        (a.satellite.x, a.satellite.y, a.camera.x, a.camera.y)
            .partial_cmp(&(b.satellite.x, b.satellite.y, b.camera.x, b.camera.y))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    dedup_pairs(&mut out);
    out
}
