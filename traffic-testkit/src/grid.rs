//! How far an estimated `G` is from the truth over the ground a camera can actually resolve.

use traffic_calib::{Calibration, Homography, Point2};

/// Errors (satellite px) of `estimate` against `truth` on a `step_px` grid of satellite points
/// that the camera sees inside its image (10 px margin), in front of it, at a resolution of at
/// most 2 satellite px per camera px (RMS stretch of `G`): ground the camera resolves at least
/// half as finely as the satellite. Farther ground cannot be localised to a satellite pixel by
/// any camera, so it is left out rather than scored.
pub fn grid_errors(truth: &Calibration, estimate: &Homography, step_px: u32) -> Vec<f64> {
    let g = &truth.camera_to_satellite;
    let [cw, ch] = truth.camera_size;
    let [sw, sh] = truth.satellite_size;
    // The bottom of the image always sees the ground: its depth sign is the ground's side.
    let bottom = truth
        .distortion
        .undistort(Point2::new(f64::from(cw) / 2.0, f64::from(ch) - 1.0));
    let ground_side = g.depth_sign(bottom);
    let step = step_px.max(1) as usize;
    let mut errs = Vec::new();
    for sy in (0..sh).step_by(step) {
        for sx in (0..sw).step_by(step) {
            let s = Point2::new(f64::from(sx), f64::from(sy));
            let Ok(q) = g.apply_inverse(s) else { continue };
            if g.depth_sign(q) != ground_side {
                continue;
            }
            let Ok(p) = truth.distortion.distort(q) else {
                continue;
            };
            if p.x < 10.0 || p.y < 10.0 || p.x > f64::from(cw) - 10.0 || p.y > f64::from(ch) - 10.0
            {
                continue;
            }
            let Ok(j) = g.jacobian(q) else { continue };
            if j.norm() / std::f64::consts::SQRT_2 > 2.0 {
                continue;
            }
            errs.push(estimate.apply(q).map_or(f64::INFINITY, |e| (e - s).norm()));
        }
    }
    errs
}
