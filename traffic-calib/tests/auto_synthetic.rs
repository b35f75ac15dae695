//! SG-IPM on synthetic pairs with exact ground truth: a textured satellite image rendered into
//! a camera view by a known pinhole camera (radial distortion, lighting/colour change, blur,
//! noise, occluding boxes); the recovered G must map a grid of ground points to within 1 px
//! (median) and 3 px (max) of the truth.

use traffic_calib::CalibrationMethod;
use traffic_calib::auto::{AutoCalibOptions, CameraInput, SiftOptions, auto_calibrate_detailed};
use traffic_testkit::{CameraPose, ViewRenderer, grid_errors, satellite_texture};

const SAT: u32 = 512;
const CAM_W: u32 = 480;
const CAM_H: u32 = 320;
const METRES_PER_PX: f64 = 0.2;

fn check_pose(name: &str, pose: CameraPose, k1: f64, seed: u64) {
    let satellite = satellite_texture(SAT, SAT, 7);
    let view = ViewRenderer::new(CAM_W, CAM_H, METRES_PER_PX)
        .k1(k1)
        .seed(seed)
        .render(&satellite, &pose)
        .unwrap();
    // The 0.2 m/px satellite is coarser than the camera's near field: upsampling it finds the
    // small-scale keypoints the camera resolves. The 480×320 camera is small: stage 1 runs at
    // 320 px (fewer fine-scale keypoints that have no partner on the satellite).
    let options = AutoCalibOptions::builder()
        .satellite_sift(SiftOptions {
            upsample: true,
            ..SiftOptions::default()
        })
        .coarse_max_side_px(320)
        .distortion(view.distortion)
        .metres_per_pixel(METRES_PER_PX)
        .build()
        .unwrap();
    let result =
        auto_calibrate_detailed(CameraInput::Background(&view.image), &satellite, &options)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
    let g = &result.calibration.camera_to_satellite;
    // A 16-px grid of the ground the camera resolves.
    let mut errs = grid_errors(&view.calibration(), g, 16);
    assert!(
        errs.len() >= 30,
        "{name}: only {} grid points visible",
        errs.len()
    );
    errs.sort_by(f64::total_cmp);
    let median = errs[errs.len() / 2];
    let max = *errs.last().unwrap();
    let r = &result.report;
    println!(
        "{name}: grid {} pts median {median:.3} px max {max:.3} px | kp cam {} sat {} | matches {} inliers {} ({:.0}%) fallback {} | ipm {} dense {} final {} spread {:.2} med.err {:.2}",
        errs.len(),
        r.camera_keypoints,
        r.satellite_keypoints,
        r.tentative_matches,
        r.inliers,
        100.0 * r.inlier_ratio,
        r.used_fallback,
        r.ipm_matches,
        r.dense_matches,
        r.final_inliers,
        r.spread,
        r.median_error_px
    );
    assert_eq!(result.calibration.method, CalibrationMethod::SgIpm);
    assert_eq!(result.calibration.camera_size, [CAM_W, CAM_H]);
    assert!(
        median <= 1.0,
        "{name}: median grid error {median:.3} px > 1 px"
    );
    assert!(max <= 3.0, "{name}: max grid error {max:.3} px > 3 px");
}

#[test]
fn pose_a_moderate_tilt_45_deg() {
    let pose = CameraPose {
        position_px: [256.0, 40.0],
        height_m: 10.0,
        heading_deg: 90.0,
        pitch_deg: 45.0,
        roll_deg: 0.0,
        focal_px: 400.0,
    };
    check_pose("A 45°", pose, 0.0, 1);
}

#[test]
fn pose_b_35_deg_with_roll_and_barrel_distortion() {
    let pose = CameraPose {
        position_px: [30.0, 240.0],
        height_m: 12.0,
        heading_deg: 5.0,
        pitch_deg: 35.0,
        roll_deg: 3.0,
        focal_px: 420.0,
    };
    check_pose("B 35°", pose, 0.12, 2);
}

#[test]
fn pose_c_diagonal_30_deg() {
    let pose = CameraPose {
        position_px: [480.0, 480.0],
        height_m: 15.0,
        heading_deg: 225.0,
        pitch_deg: 30.0,
        roll_deg: -2.0,
        focal_px: 380.0,
    };
    check_pose("C 30°", pose, -0.08, 3);
}

#[test]
fn pose_d_strong_tilt_22_deg() {
    let pose = CameraPose {
        position_px: [256.0, 500.0],
        height_m: 9.0,
        heading_deg: 270.0,
        pitch_deg: 22.0,
        roll_deg: 0.0,
        focal_px: 450.0,
    };
    check_pose("D 22°", pose, 0.05, 4);
}

#[test]
fn pose_e_steep_60_deg_rotated() {
    let pose = CameraPose {
        position_px: [150.0, 120.0],
        height_m: 20.0,
        heading_deg: 50.0,
        pitch_deg: 60.0,
        roll_deg: 4.0,
        focal_px: 350.0,
    };
    check_pose("E 60°", pose, 0.0, 5);
}
