//! The camera recovered from `G` alone against traffic-sim's true camera (K, pose) on every
//! preset scene.

use traffic_bev::{BevCamera, BevMapper};
use traffic_calib::{CameraModel, Homography, Point2, RadialDistortion};
use traffic_sim::{SceneConfig, Simulation};

#[test]
fn camera_recovered_from_the_ground_homography_matches_the_true_one() {
    for scene in [
        SceneConfig::urban_straight(),
        SceneConfig::intersection(),
        SceneConfig::curved(),
        SceneConfig::motorway(),
    ] {
        let name = scene.name.clone();
        let mut scene = scene;
        scene.duration_s = 1.0;
        let sim = Simulation::new(scene, 3).unwrap();
        let mapper = BevMapper::new(
            sim.camera_to_satellite(),
            sim.distortion(),
            sim.metres_per_pixel(),
        )
        .unwrap();
        let cam = CameraModel::from_mapper(&mapper).unwrap();
        let truth = sim.camera();
        let f_true = truth.intrinsics()[(0, 0)];
        assert!(
            (cam.focal_px() - f_true).abs() < 1e-6 * f_true,
            "{name}: focal {} vs {f_true}",
            cam.focal_px()
        );
        let (c, c_true) = (cam.position_m(), truth.centre_m());
        for k in 0..3 {
            assert!(
                (c[k] - c_true[k]).abs() < 1e-6,
                "{name}: centre {c:?} vs {c_true:?}"
            );
        }
        // Any 3D point, on or above the ground, projects as the true camera projects it.
        for p in [
            [30.0, 40.0, 0.0],
            [50.0, 38.0, 1.5],
            [45.0, 45.0, 4.0],
            [70.0, 41.0, 2.3],
        ] {
            let (Some(want), Ok(got)) = (truth.project(p), cam.project(p)) else {
                continue;
            };
            assert!(
                (want - got).norm() < 1e-6,
                "{name}: {p:?} → {got} vs {want}"
            );
        }
        // And the truth cuboids of a frame.
        let frame = sim.truth(0).unwrap();
        let mut checked = 0;
        for o in frame.objects.iter().filter(|o| o.truncation == 0.0) {
            let want = o.cuboid_image;
            let floor = traffic_bev::floor_corners_m(
                o.position_m,
                o.heading_deg,
                o.dimensions_m[0],
                o.dimensions_m[1],
            );
            for (i, c) in floor.iter().enumerate() {
                for (j, z) in [(i, 0.0), (i + 4, o.dimensions_m[2])] {
                    let got = cam.project([c[0], c[1], z]).unwrap();
                    let e = (got - Point2::new(want[j][0], want[j][1])).norm();
                    assert!(e < 1e-6, "{name}: object {} corner {j} off by {e} px", o.id);
                }
            }
            checked += 1;
        }
        assert!(
            checked > 0 || name == "motorway",
            "{name}: no object checked"
        );
    }
}

#[test]
fn a_top_view_or_a_non_camera_homography_is_refused() {
    let top = BevMapper::new(
        Homography::identity(),
        RadialDistortion::none(640, 480),
        0.1,
    )
    .unwrap();
    assert!(CameraModel::from_mapper(&top).is_err());
    // An affine shear is no pinhole view of a plane either.
    let shear = Homography::from_matrix(nalgebra::Matrix3::new(
        1.0, 0.7, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0,
    ))
    .unwrap();
    let m = BevMapper::new(shear, RadialDistortion::none(640, 480), 0.1).unwrap();
    assert!(CameraModel::from_mapper(&m).is_err());
}
