//! Diagnostics on traffic-sim truth (urban street, 30 s, seed 11), printed only:
//!
//! - `filter`: separates motion-filter error from reference-point error: the motion filter fed
//!   the true centres, the truth boxes' ground points, and box fits of the truth boxes;
//! - `boxes`: one truth object's boxes frame by frame through the simulated detector and the
//!   tracker, with the box fit of each observation (`TID`, `F0`, `F1` pick the object and the
//!   frames; 21, 420, 440).
//!
//! `cargo run -p traffic-bev --example sim_diagnostics --release -- [filter|boxes|all]`

use std::collections::HashMap;
use std::error::Error;

use traffic_bev::{BevCamera, BevMapper, BoxFitRequest, MotionConfig, MotionFilter};
use traffic_calib::CameraModel;
use traffic_sim::{SceneConfig, Simulation};
use traffic_testkit::{SimChain, exact_mapper};

fn main() -> Result<(), Box<dyn Error>> {
    let what = std::env::args().nth(1).unwrap_or_else(|| "all".into());
    let mut scene = SceneConfig::urban_straight();
    scene.duration_s = 30.0;
    let sim = Simulation::new(scene, 11)?;
    let mapper = exact_mapper(&sim)?;
    match what.as_str() {
        "filter" => filter_on_truth_positions(&sim, &mapper)?,
        "boxes" => boxes_of_one_truth_object(sim, &mapper)?,
        "all" => {
            filter_on_truth_positions(&sim, &mapper)?;
            boxes_of_one_truth_object(sim, &mapper)?;
        }
        other => {
            return Err(format!("unknown diagnostic {other:?}: use filter, boxes or all").into());
        }
    }
    Ok(())
}

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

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

fn filter_on_truth_positions(sim: &Simulation, mapper: &BevMapper) -> Result<(), Box<dyn Error>> {
    let cfg = MotionConfig::for_fps(sim.fps())?;
    let cam = CameraModel::from_mapper(mapper)?;
    let sigma = 0.1;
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
            let truth = sim.truth(f)?;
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
                let filt = match filters.entry(o.id) {
                    std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
                    std::collections::hash_map::Entry::Vacant(e) => {
                        e.insert(MotionFilter::with_covariance(&cfg, z, r)?)
                    }
                };
                if filt.updates() > 1 || filt.position_m() != z {
                    filt.predict();
                    filt.update_with_covariance(z, r)?;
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
    Ok(())
}

fn boxes_of_one_truth_object(sim: Simulation, mapper: &BevMapper) -> Result<(), Box<dyn Error>> {
    let tid = env_u64("TID", 21);
    let f0 = env_u64("F0", 420);
    let f1 = env_u64("F1", 440);
    let cam = CameraModel::from_mapper(mapper)?;
    let mut chain = SimChain::builder(sim).frames(f1 + 1).build()?;
    while let Some(frame) = chain.next_frame()? {
        let f = frame.frame;
        if f < f0 {
            continue;
        }
        let Some(o) = frame.truth.objects.iter().find(|o| o.id == tid) else {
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
        for ob in &frame.observations {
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
        for p in &frame.truth.objects {
            if p.id != tid && p.bbox.iou(&vb) > 0.0 {
                let b = p.bbox;
                eprintln!(
                    "   overlaps truth {} {:?} occ {:.2} [{:.1} {:.1} {:.1} {:.1}]",
                    p.id, p.class, p.occlusion, b.x1, b.y1, b.x2, b.y2
                );
            }
        }
    }
    Ok(())
}
