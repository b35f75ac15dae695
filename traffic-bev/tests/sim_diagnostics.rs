//! Diagnostics (ignored): separates motion-filter error from reference-point error on
//! traffic-sim truth. Run with `cargo test -p traffic-bev --test sim_diagnostics -- --ignored --nocapture`.

use std::collections::HashMap;

use traffic_bev::{BevCamera, BevMapper, BoxFitRequest, MotionConfig, MotionFilter};
use traffic_calib::CameraModel;
use traffic_sim::{SceneConfig, Simulation};

fn stats(mut v: Vec<f64>) -> String {
    if v.is_empty() {
        return "no samples".into();
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let mean = v.iter().sum::<f64>() / n as f64;
    format!(
        "n {n} mean {mean:.3} p50 {:.3} p95 {:.3} max {:.3}",
        v[n / 2],
        v[((n - 1) as f64 * 0.95) as usize],
        v[n - 1]
    )
}

#[test]
#[ignore = "diagnostics"]
fn filter_on_truth_positions() {
    let mut scene = SceneConfig::urban_straight();
    scene.duration_s = 30.0;
    let sim = Simulation::new(scene, 11).unwrap();
    let cfg = MotionConfig::for_fps(sim.fps()).unwrap();
    let mapper = BevMapper::new(
        sim.camera_to_satellite(),
        sim.distortion(),
        sim.metres_per_pixel(),
    )
    .unwrap();
    let cam = CameraModel::from_mapper(&mapper).unwrap();
    for sigma in [0.1] {
        for source in [
            "centre",
            "bbox_ground",
            "fit_truth_box",
            "fit_truth_box_occl",
        ] {
            let mut filters: HashMap<u64, MotionFilter> = HashMap::new();
            let mut errs = Vec::new();
            let mut pos_err = Vec::new();
            for f in 0..sim.frame_count() {
                let truth = sim.truth(f).unwrap();
                for o in &truth.objects {
                    if o.truncation > 0.0 {
                        continue;
                    }
                    let z = match source {
                        "centre" => Some(o.position_m),
                        "bbox_ground" => o.bbox_ground_point_m,
                        _ => {
                            if source == "fit_truth_box" && o.occlusion > 0.0 {
                                None
                            } else {
                                let b = o.bbox;
                                cam.fit_box(&BoxFitRequest {
                                    bbox: [b.x1, b.y1, b.x2, b.y2],
                                    size_m: o.dimensions_m,
                                    heading_deg: o.heading_deg,
                                    heading_sigma_deg: 0.0,
                                    initial_centre_m: o.position_m,
                                    edge_weights: [1.0; 4],
                                    occluders: &[],
                                    image_region: None,
                                    sigma_px: 1.0,
                                    outlier_px: 1e9,
                                })
                                .ok()
                                .map(|f| {
                                    let e = (f.centre_m[0] - o.position_m[0])
                                        .hypot(f.centre_m[1] - o.position_m[1]);
                                    pos_err.push(e);
                                    f.centre_m
                                })
                            }
                        }
                    };
                    let Some(z) = z else {
                        // A frame without a usable position: predict through it.
                        if let Some(f) = filters.get_mut(&o.id) {
                            f.predict_missed();
                        }
                        continue;
                    };
                    let r = [[sigma * sigma, 0.0], [0.0, sigma * sigma]];
                    let filt = filters
                        .entry(o.id)
                        .or_insert_with(|| MotionFilter::with_covariance(&cfg, z, r).unwrap());
                    if filt.updates() > 1 || filt.position_m() != z {
                        filt.predict();
                        filt.update_with_covariance(z, r).unwrap();
                    }
                    if filt.updates() >= 10
                        && o.class.is_vehicle()
                        && o.speed_mps * 3.6 > 10.0
                        && o.occlusion <= 0.2
                    {
                        errs.push((filt.speed().kmh() - o.speed_mps * 3.6).abs());
                    }
                }
            }
            eprintln!("sigma {sigma} source {source}: {}", stats(errs));
            if !pos_err.is_empty() {
                eprintln!("   fit position error m: {}", stats(pos_err));
            }
        }
    }
}

#[test]
#[ignore = "diagnostics"]
fn boxes_of_one_truth_object() {
    use traffic_bev::TrackObservation;
    use traffic_sim::SimulatedDetector;
    use traffic_track::Tracker;
    let tid: u64 = std::env::var("TID")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(21);
    let f0: u64 = std::env::var("F0")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(420);
    let f1: u64 = std::env::var("F1")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(440);
    let mut scene = SceneConfig::urban_straight();
    scene.duration_s = 30.0;
    let sim = Simulation::new(scene, 11).unwrap();
    let [w, h] = sim.camera_size();
    let mapper = BevMapper::new(
        sim.camera_to_satellite(),
        sim.distortion(),
        sim.metres_per_pixel(),
    )
    .unwrap();
    let cam = CameraModel::from_mapper(&mapper).unwrap();
    let mut detector = SimulatedDetector::builder()
        .miss_rate(0.05)
        .jitter_px(1.0)
        .image_size(w, h)
        .seed(11)
        .build();
    let mut tracker = Tracker::builder().build().unwrap();
    for f in 0..=f1 {
        let truth = sim.truth(f).unwrap();
        let dets = detector.detect(&truth);
        let tracks = tracker.update(&dets);
        if f < f0 {
            continue;
        }
        let obs: Vec<TrackObservation> = tracks.iter().map(TrackObservation::from).collect();
        let Some(o) = truth.objects.iter().find(|o| o.id == tid) else {
            continue;
        };
        let fb = o.full_bbox;
        let vb = o.bbox;
        eprintln!(
            "f{f} truth {:?} pos {:.2?} occ {:.2} full [{:.1} {:.1} {:.1} {:.1}] vis [{:.1} {:.1} {:.1} {:.1}]",
            o.class,
            o.position_m,
            o.occlusion,
            fb.x1,
            fb.y1,
            fb.x2,
            fb.y2,
            vb.x1,
            vb.y1,
            vb.x2,
            vb.y2
        );
        for ob in &obs {
            if ob.bbox.iou(&vb) > 0.5 {
                let b = ob.bbox;
                let fit = cam.fit_box(&BoxFitRequest {
                    bbox: [b.x1, b.y1, b.x2, b.y2],
                    size_m: o.dimensions_m,
                    heading_deg: o.heading_deg,
                    heading_sigma_deg: 0.0,
                    initial_centre_m: o.position_m,
                    edge_weights: [1.0; 4],
                    occluders: &[],
                    image_region: None,
                    sigma_px: 1.0,
                    outlier_px: 4.0,
                });
                eprintln!(
                    "   obs id {} observed {} [{:.1} {:.1} {:.1} {:.1}] fit {:?}",
                    ob.id,
                    ob.observed,
                    b.x1,
                    b.y1,
                    b.x2,
                    b.y2,
                    fit.map(|f| (f.centre_m, f.edges_used, f.residuals_px))
                );
            }
        }
        for p in &truth.objects {
            if p.id != tid && p.bbox.iou(&vb) > 0.0 {
                let b = p.bbox;
                eprintln!(
                    "   overlaps truth {} {:?} occ {:.2} [{:.1} {:.1} {:.1} {:.1}]",
                    p.id, p.class, p.occlusion, b.x1, b.y1, b.x2, b.y2
                );
            }
        }
    }
}
