//! Ground truth checks against independent computations: the camera model and G, rendered
//! boxes vs projected cuboids, commanded speed profiles, occlusion order, events, determinism.

use proptest::prelude::*;
use traffic_calib::Point2;
use traffic_detect::RoadUserClass;
use traffic_sim::{
    ActorConfig, Camera, CameraConfig, Route, SceneConfig, Simulation, SpeedProfile,
    class_dimensions_m,
};

/// The urban preset, small and empty: only scripted road users, no noise, no shadows.
fn quiet_scene() -> SceneConfig {
    let mut s = SceneConfig::urban_straight();
    s.metres_per_pixel = 0.2;
    s.camera.image_size = [640, 360];
    s.duration_s = 12.0;
    s.render.noise_sigma = 0.0;
    s.render.shadows = false;
    let t = &mut s.traffic;
    t.vehicles_per_minute_per_lane = 0.0;
    t.pedestrians_per_minute = 0.0;
    t.near_misses = 0;
    t.occlusions = 0;
    t.parking_vehicles = 0;
    t.parked_vehicles = 0;
    s
}

fn lane(forward: bool) -> Route {
    Route::Lane {
        road: 0,
        forward,
        lane: 0,
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]
    #[test]
    fn bev_point_to_image_and_back_through_g(
        gx in 30.0..70.0f64, gy in 32.0..48.0f64,
        height in 5.0..15.0f64, tilt in 15.0..40.0f64, pan in 10.0..35.0f64,
        k1 in -0.1..0.2f64, k2 in -0.02..0.05f64,
    ) {
        let cfg = CameraConfig { position_m: [25.0, 52.0], height_m: height, tilt_deg: tilt, pan_deg: pan, k1, k2, ..CameraConfig::default() };
        let cam = Camera::new(&cfg, 0.1).unwrap();
        let Some(observed) = cam.project([gx, gy, 0.0]) else { return Ok(()) };
        // Observed → corrected (closed form) → G → satellite pixels → metres.
        let undistorted = cam.distortion().undistort(observed);
        let sat = cam.camera_to_satellite().apply(undistorted).unwrap();
        prop_assert!((sat.x * 0.1 - gx).abs() < 1e-6 && (sat.y * 0.1 - gy).abs() < 1e-6, "{sat:?} vs ({gx}, {gy})");
        // And back: G⁻¹ then the lens.
        let q = cam.satellite_to_camera().apply(Point2::new(gx / 0.1, gy / 0.1)).unwrap();
        let back = cam.distortion().distort(q).unwrap();
        prop_assert!((back - observed).norm() < 1e-6);
    }
}

#[test]
fn calibration_is_exact_and_survives_json() {
    let sim = Simulation::new(quiet_scene(), 3).unwrap();
    let cal = sim.calibration();
    let cal = traffic_calib::Calibration::from_json_str(&cal.to_json_string().unwrap()).unwrap();
    for g in [[40.0, 38.0], [55.0, 43.0], [70.0, 41.0]] {
        let px = sim.camera().project([g[0], g[1], 0.0]).unwrap();
        let m = cal.camera_to_metres(px).unwrap();
        assert!(
            (m.x - g[0]).abs() < 1e-6 && (m.y - g[1]).abs() < 1e-6,
            "{m:?} vs {g:?}"
        );
        let back = cal.metres_to_camera(Point2::new(g[0], g[1])).unwrap();
        assert!((back - px).norm() < 1e-6);
    }
    assert_eq!(cal.satellite_size, [600, 400]);
    assert_eq!(cal.camera_size, [640, 360]);
}

#[test]
fn lone_vehicle_box_is_its_projected_cuboid() {
    let mut scene = quiet_scene();
    scene.traffic.actors.push(ActorConfig {
        class: RoadUserClass::Car,
        route: lane(true),
        profile: SpeedProfile::Constant { speed_mps: 10.0 },
        start_time_s: 0.0,
        start_m: 100.0,
    });
    let sim = Simulation::new(scene, 11).unwrap();
    for frame in [60, 90, 120] {
        let f = sim.frame(frame).unwrap();
        assert_eq!(f.truth.objects.len(), 1);
        let o = &f.truth.objects[0];
        assert!(o.occlusion == 0.0 && o.truncation == 0.0, "{o:?}");
        // Independent expectation: the 8 corners of the car from its commanded pose.
        let t = frame as f64 / 30.0;
        let x = -80.0 + 100.0 + 10.0 * t;
        let (l, w, h) = {
            let d = class_dimensions_m(RoadUserClass::Car);
            (d[0], d[1], d[2])
        };
        let y = 40.0 + 3.5 / 2.0; // forward lane, right of travel (+y)
        let mut ext = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        for dx in [-l / 2.0, l / 2.0] {
            for dy in [-w / 2.0, w / 2.0] {
                for z in [0.0, h] {
                    let p = sim.camera().project([x + dx, y + dy, z]).unwrap();
                    ext = [
                        ext[0].min(p.x),
                        ext[1].min(p.y),
                        ext[2].max(p.x),
                        ext[3].max(p.y),
                    ];
                }
            }
        }
        // Changed pixels against the empty background.
        let bg = sim.background_image();
        let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
        for (px, py, p) in f.camera_image.enumerate_pixels() {
            if p != bg.get_pixel(px, py) {
                x0 = x0.min(px);
                y0 = y0.min(py);
                x1 = x1.max(px);
                y1 = y1.max(py);
            }
        }
        let rendered = [
            f64::from(x0),
            f64::from(y0),
            f64::from(x1 + 1),
            f64::from(y1 + 1),
        ];
        let b = o.bbox;
        assert_eq!(
            [b.x1, b.y1, b.x2, b.y2],
            rendered,
            "truth box vs rendered pixels"
        );
        // Pixel-edge box vs continuous corner extent: within a pixel (plus lens bulge).
        for (r, e) in rendered.iter().zip(ext) {
            assert!(
                (r - e).abs() <= 1.5,
                "rendered {rendered:?} vs cuboid {ext:?}"
            );
        }
        let fb = o.full_bbox;
        for (r, e) in [fb.x1, fb.y1, fb.x2, fb.y2].iter().zip(ext) {
            assert!((r - e).abs() <= 0.5, "full box {fb:?} vs cuboid {ext:?}");
        }
        // Cuboid corners in the image are the projected corners.
        let c0 = sim
            .camera()
            .project([x + l / 2.0, y - w / 2.0, 0.0])
            .unwrap();
        assert!(
            (o.cuboid_image[0][0] - c0.x).abs() < 1e-6
                && (o.cuboid_image[0][1] - c0.y).abs() < 1e-6
        );
        assert!(
            (o.heading_deg - 0.0).abs() < 1e-9
                && (o.position_m[0] - x).abs() < 1e-9
                && (o.position_m[1] - y).abs() < 1e-9
        );
        // The box's bottom centre sees the ground on the camera's side of the footprint.
        let g = o.bbox_ground_point_m.unwrap();
        let cam = sim.camera().centre_m();
        let to_cam = |p: [f64; 2]| (p[0] - cam[0]).hypot(p[1] - cam[1]);
        assert!(
            to_cam(g) < to_cam(o.position_m),
            "{g:?} vs {:?}",
            o.position_m
        );
        assert!((g[0] - x).hypot(g[1] - y) < l / 2.0 + 1.0, "{g:?}");
    }
}

/// Arc length of an accelerate/brake profile at time t (closed form, written out here).
fn ramp_s(v0: f64, v1: f64, a: f64, after: f64, t: f64) -> f64 {
    let ramp = (v1 - v0).abs() / a;
    let acc = a * (v1 - v0).signum();
    if t <= after {
        v0 * t
    } else if t <= after + ramp {
        let d = t - after;
        v0 * after + v0 * d + 0.5 * acc * d * d
    } else {
        v0 * after + (v0 + v1) / 2.0 * ramp + v1 * (t - after - ramp)
    }
}

#[test]
fn speeds_from_consecutive_positions_follow_the_commanded_profile() {
    let mut scene = quiet_scene();
    scene.traffic.actors = vec![
        ActorConfig {
            class: RoadUserClass::Car,
            route: lane(true),
            profile: SpeedProfile::Accelerate {
                from_mps: 4.0,
                to_mps: 14.0,
                accel_mps2: 2.5,
                after_s: 2.0,
            },
            start_time_s: 0.0,
            start_m: 60.0,
        },
        ActorConfig {
            class: RoadUserClass::Bus,
            route: lane(false),
            profile: SpeedProfile::Brake {
                from_mps: 12.0,
                to_mps: 3.0,
                decel_mps2: 2.0,
                after_s: 1.0,
            },
            start_time_s: 0.0,
            start_m: 150.0,
        },
    ];
    let sim = Simulation::new(scene, 5).unwrap();
    let fps = sim.fps();
    let cases: [(u64, f64, f64, f64, f64, f64); 2] = [
        (1, 4.0, 14.0, 2.5, 2.0, 60.0),
        (2, 12.0, 3.0, 2.0, 1.0, 150.0),
    ];
    let mut prev: Option<Vec<traffic_sim::RoadUserState>> = None;
    for f in 0..sim.frame_count() {
        let users = sim.road_users(f).unwrap();
        let t = f as f64 / fps;
        for &(id, v0, v1, a, after, s0) in &cases {
            let u = users.iter().find(|u| u.id == id).unwrap();
            // Commanded speed at t.
            let ramp = (v1 - v0).abs() / a;
            let v = if t <= after {
                v0
            } else if t <= after + ramp {
                v0 + (v1 - v0).signum() * a * (t - after)
            } else {
                v1
            };
            assert!(
                (u.speed_mps - v).abs() < 1e-9,
                "id {id} t {t}: {} vs {v}",
                u.speed_mps
            );
            if let Some(p) = &prev {
                let q = p.iter().find(|q| q.id == id).unwrap();
                let dist =
                    (u.position_m[0] - q.position_m[0]).hypot(u.position_m[1] - q.position_m[1]);
                let expected =
                    (ramp_s(v0, v1, a, after, t) - ramp_s(v0, v1, a, after, t - 1.0 / fps)) * fps;
                assert!(
                    (dist * fps - expected).abs() < 1e-6,
                    "id {id} t {t}: {} vs {expected}",
                    dist * fps
                );
            }
            // Absolute position on the straight lane.
            let s = s0 + ramp_s(v0, v1, a, after, t);
            let x = if id == 1 { -80.0 + s } else { 220.0 - s };
            assert!((u.position_m[0] - x).abs() < 1e-6);
            assert!((u.heading_deg - if id == 1 { 0.0 } else { 180.0 }).abs() < 1e-9);
        }
        prev = Some(users);
    }
}

#[test]
fn near_lane_bus_occludes_far_lane_car() {
    let mut scene = quiet_scene();
    // Both pass x = 52 m at t = 3 s, the bus in the lane nearer the camera.
    scene.traffic.actors = vec![
        ActorConfig {
            class: RoadUserClass::Bus,
            route: lane(true),
            profile: SpeedProfile::Constant { speed_mps: 8.0 },
            start_time_s: 3.0,
            start_m: 132.0,
        },
        ActorConfig {
            class: RoadUserClass::Car,
            route: lane(false),
            profile: SpeedProfile::Constant { speed_mps: 8.0 },
            start_time_s: 3.0,
            start_m: 168.0,
        },
    ];
    let sim = Simulation::new(scene, 2).unwrap();
    let truth = sim.truth(90).unwrap();
    let bus = truth
        .objects
        .iter()
        .find(|o| o.class == RoadUserClass::Bus)
        .unwrap();
    let car = truth
        .objects
        .iter()
        .find(|o| o.class == RoadUserClass::Car)
        .unwrap();
    assert_eq!(bus.occlusion, 0.0);
    assert!(car.occlusion > 0.5, "car occlusion {}", car.occlusion);
    // Nearest first.
    assert_eq!(truth.objects[0].id, bus.id);
    // Visible box of the car is no larger than its full projection.
    assert!(car.bbox.area() <= car.full_bbox.area() + 1e-9);
}

#[test]
fn preset_scene_has_its_scripted_events_and_is_deterministic() {
    let mut scene = SceneConfig::urban_straight();
    scene.camera.image_size = [640, 360];
    scene.metres_per_pixel = 0.2;
    let a = Simulation::new(scene.clone(), 42).unwrap();
    let ev = a.events();
    let deliberate: Vec<_> = ev
        .close_encounters
        .iter()
        .filter(|e| e.deliberate)
        .collect();
    assert_eq!(deliberate.len(), 2, "{:?}", ev.close_encounters);
    for e in &deliberate {
        assert!((e.min_gap_m - 0.5).abs() < 0.05, "{e:?}");
    }
    assert_eq!(ev.parked.iter().filter(|p| p.drives_in).count(), 1);
    assert!(ev.parked.iter().all(|p| p.in_view));
    // Every speeding run is really above the limit.
    for s in &ev.speeding {
        let users = a.road_users(s.start_frame).unwrap();
        let u = users.iter().find(|u| u.id == s.id).unwrap();
        assert!(u.speed_mps > ev.speed_limit_mps);
    }
    // Same seed, same frame and truth; another seed, another world.
    let b = Simulation::new(scene.clone(), 42).unwrap();
    let (fa, fb) = (a.frame(200).unwrap(), b.frame(200).unwrap());
    assert_eq!(fa.truth, fb.truth);
    assert!(fa.camera_image == fb.camera_image);
    let c = Simulation::new(scene, 43).unwrap();
    assert!(c.satellite_image() != a.satellite_image());
}

#[test]
fn satellite_texture_has_local_structure_everywhere() {
    let sim = Simulation::new(quiet_scene(), 9).unwrap();
    let img = sim.satellite_image();
    let grey = |x: u32, y: u32| {
        let p = img.get_pixel(x, y).0;
        (f64::from(p[0]) + f64::from(p[1]) + f64::from(p[2])) / 3.0
    };
    // 16×16 patches: nearly all have texture (std above 2 grey levels).
    let (mut textured, mut total) = (0, 0);
    for py in (0..img.height() - 16).step_by(16) {
        for px in (0..img.width() - 16).step_by(16) {
            let vals: Vec<f64> = (0..256).map(|k| grey(px + k % 16, py + k / 16)).collect();
            let mean = vals.iter().sum::<f64>() / 256.0;
            let sd = (vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 256.0).sqrt();
            total += 1;
            if sd > 2.0 {
                textured += 1;
            }
        }
    }
    assert!(
        textured as f64 / total as f64 > 0.95,
        "{textured}/{total} textured patches"
    );
    // The road is not a repeated tile: two asphalt patches 20 m apart differ.
    let patch = |x0: u32| -> Vec<f64> { (0..64).map(|k| grey(x0 + k % 8, 195 + k / 8)).collect() };
    let (p, q) = (patch(100), patch(200));
    let diff = p.iter().zip(&q).map(|(a, b)| (a - b).abs()).sum::<f64>() / 64.0;
    assert!(diff > 2.0, "mean abs difference {diff}");
}

#[test]
fn scene_json_round_trips_and_rejects_bad_input() {
    for name in ["urban_straight", "intersection", "curved", "motorway"] {
        let s = SceneConfig::preset(name).unwrap();
        s.validate().unwrap();
        let back = SceneConfig::from_json_str(&s.to_json_string()).unwrap();
        assert_eq!(back, s);
    }
    // Defaults fill in missing fields.
    let s = SceneConfig::from_json_str(r#"{"fps": 25.0}"#).unwrap();
    assert_eq!(s.fps, 25.0);
    assert_eq!(s.roads, SceneConfig::default().roads);
    let err = SceneConfig::from_json_str(r#"{"metres_per_pixel": -1.0}"#)
        .unwrap_err()
        .to_string();
    assert!(err.contains("metres_per_pixel"), "{err}");
    let err = SceneConfig::from_json_str(r#"{"crossings": [{"road": 4}]}"#)
        .unwrap_err()
        .to_string();
    assert!(err.contains("crossings[0].road"), "{err}");
    assert!(SceneConfig::from_json_str(r#"{"colour": 1}"#).is_err());
    assert!(SceneConfig::preset("moon").is_err());
    assert!(
        Simulation::new(quiet_scene(), 1)
            .unwrap()
            .frame(10_000)
            .is_err()
    );
}
