//! A slice of the accuracy matrix (`cargo run --release -p benches --bin accuracy`) for CI: one
//! pinned seed per preset, 15 s clips at 1280×720 with the demo's detector noise, through the
//! demo's whole pipeline (hand calibration, tracker, BEV, states, counting) without rendering.
//!
//! It asserts the worst-seed speed bars (MAE ≤ 1.5 km/h, p95 ≤ 4.5 km/h) and the
//! heading bar (median ≤ 2°) on every preset, and that counting stays near the script. The
//! median-seed bars and the event precision/recall are judged on the full matrix (README).

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use traffic_net::demo::{DemoOptions, DemoReport, DemoScene, run_demo};
use traffic_net::pipeline::Progress;

fn run(scene: DemoScene, seed: u64, frames: u64) -> Result<DemoReport, Box<dyn std::error::Error>> {
    let out = tempfile::tempdir()?;
    let options = DemoOptions {
        scene,
        seed,
        frames: Some(frames),
        image_size: Some([1280, 720]),
        out_dir: Some(out.path().to_path_buf()),
        videos: false,
        render: false,
        progress: Progress::Quiet,
        ..DemoOptions::default()
    };
    Ok(run_demo(&options, Arc::new(AtomicBool::new(false)))?)
}

/// A run's speed errors, km/h: mean, 95th percentile and the largest of any reported speed.
struct SpeedErrors {
    mae: f64,
    p95: f64,
    worst: f64,
}

/// Runs one scene and seed and prints its speed errors.
fn speed_errors(
    scene: DemoScene,
    seed: u64,
    frames: u64,
) -> Result<SpeedErrors, Box<dyn std::error::Error>> {
    let r = run(scene, seed, frames)?;
    let worst = r
        .samples
        .iter()
        .filter_map(|s| s.estimate_kmh.map(|v| (v - s.truth_kmh).abs()))
        .fold(0.0, f64::max);
    eprintln!(
        "{scene:?} seed {seed}: MAE {:.2}, p95 {:.2}, worst {worst:.1} km/h",
        r.speed_mae_kmh, r.speed_p95_kmh
    );
    Ok(SpeedErrors {
        mae: r.speed_mae_kmh,
        p95: r.speed_p95_kmh,
        worst,
    })
}

#[test]
fn every_preset_meets_the_speed_and_heading_bars() -> Result<(), Box<dyn std::error::Error>> {
    // Seeds pinned before they were first measured (not tuned on).
    let cases = [
        (DemoScene::UrbanStraight, 101),
        (DemoScene::Intersection, 202),
        (DemoScene::Curved, 303),
        (DemoScene::Motorway, 404),
    ];
    let mut failures = Vec::new();
    for (scene, seed) in cases {
        let r = run(scene, seed, 450)?;
        let (counted, truth) = r
            .counts
            .iter()
            .fold((0, 0), |(c, t), l| (c + l.counted, t + l.truth));
        eprintln!(
            "{scene:?} seed {seed}: {} speed samples (coverage {:.2}), MAE {:.2} p95 {:.2} km/h, \
             heading {:.2}°, position {:.2} m, MOTA {:.3}, counted {counted} of {truth}",
            r.speed_samples,
            r.speed_coverage,
            r.speed_mae_kmh,
            r.speed_p95_kmh,
            r.heading_median_deg,
            r.position_median_m,
            r.mota
        );
        if r.speed_samples < 300 {
            failures.push(format!("{scene:?}: {} speed samples", r.speed_samples));
        }
        let speed_ok = r.speed_mae_kmh <= 1.5 && r.speed_p95_kmh <= 4.5;
        if !speed_ok {
            failures.push(format!(
                "{scene:?}: speed MAE {:.2} p95 {:.2} km/h",
                r.speed_mae_kmh, r.speed_p95_kmh
            ));
        }
        if r.heading_median_deg.is_nan() || r.heading_median_deg > 2.0 {
            failures.push(format!("{scene:?}: heading {:.2}°", r.heading_median_deg));
        }
        if counted.abs_diff(truth) > 2 {
            failures.push(format!("{scene:?}: counted {counted} of {truth}"));
        }
    }
    assert!(failures.is_empty(), "{failures:?}");
    Ok(())
}

/// An articulated truck entering from the top of the image (box cut by the top edge) had its
/// cuboid fits refused by the motion gate; when the gate reopened, one bad fit was absorbed as
/// motion and the truck was reported at up to 233 km/h for a second (true 46 km/h), the urban
/// scene's worst seed in the matrix (MAE 3.39 km/h). Now the track re-synchronises its position
/// without taking the jump as speed, and an acceleration no longer runs on through misses.
#[test]
fn a_truck_cut_by_the_top_edge_is_not_reported_racing() -> Result<(), Box<dyn std::error::Error>> {
    let e = speed_errors(DemoScene::UrbanStraight, 23616, 700)?;
    assert!(e.mae <= 1.0, "MAE {}", e.mae);
    assert!(e.worst < 30.0, "a speed {:.1} km/h off", e.worst);
    Ok(())
}

/// Urban seed 41 (found in the stride measurement at 1280×720, not tuned on): a car's track
/// went over to the bus it passed, driving the other way; the fits on the bus were refused by
/// the motion gate, and each re-synchronisation kept the car's velocity, so the bus was
/// reported at the car's 68 km/h (true 38) for seven seconds (MAE 4.5, p95 29.6 km/h over the
/// clip). Now a track moved to its fits twice with no plausible step between, the fits
/// moving more than 15 m/s otherwise than the filter, measures its speed again.
#[test]
fn a_track_that_went_over_to_another_road_user_measures_its_speed_again()
-> Result<(), Box<dyn std::error::Error>> {
    let e = speed_errors(DemoScene::UrbanStraight, 41, 700)?;
    assert!(e.mae <= 1.5, "MAE {}", e.mae);
    assert!(e.p95 <= 4.5, "p95 {}", e.p95);
    Ok(())
}

/// Curved seed 4 (a tuning seed of the matrix): a car first seen 100 m away had its footprint
/// fitted with the heading guessed when the track went over to cuboid fits (70° off) for two
/// seconds, because the angle filter is fed only once the speed is reported, while the fits'
/// uncertainty came from the settled velocity; the fits put the car a metre short, and when
/// the heading came right the jump was taken as speed (+7 km/h for a second; MAE 1.89, p95
/// 4.73 km/h over the clip). Now the fits take the velocity's own direction until then.
#[test]
fn a_heading_guessed_before_the_speed_was_known_does_not_bias_the_fits()
-> Result<(), Box<dyn std::error::Error>> {
    let e = speed_errors(DemoScene::Curved, 4, 450)?;
    assert!(e.mae <= 1.5, "MAE {}", e.mae);
    assert!(e.p95 <= 4.0, "p95 {}", e.p95);
    Ok(())
}

/// Motorway seed 12 (a tuning seed of the matrix): an articulated truck entering the view
/// was born from a box the bottom edge of the image cut (its bottom 2.1 px above the edge,
/// just outside the 2 px margin), then went unseen for 12 frames; the motion filter took the
/// jump to its next box, in the wrong direction, as a 57 m/s² acceleration and reported the
/// truck at up to 152 km/h (true 100) for two seconds with a sigma of 1 km/h (the seed's MAE
/// 1.57 km/h over the clip). Now a filter that absorbed only its first box and then missed
/// three frames starts again at the next one.
#[test]
fn a_track_born_from_one_bad_box_and_then_lost_starts_again()
-> Result<(), Box<dyn std::error::Error>> {
    let e = speed_errors(DemoScene::Motorway, 12, 900)?;
    assert!(e.mae <= 1.2, "MAE {}", e.mae);
    assert!(e.worst < 25.0, "a speed {:.1} km/h off", e.worst);
    Ok(())
}

/// Intersection seed 7577 (a seed of the README's table, where it was the junction's worst at
/// p95 5.4 km/h): a van turning left at 16 km/h; the filter's velocity lagged the turn, the gate
/// refused the (good) fits against its prediction, and each re-synchronisation kept the stale
/// velocity, so the van was reported 10–15 km/h slow for two seconds after the turn. Now a
/// re-synchronisation after refused fits doubts the velocity and the fits measure it again.
#[test]
fn a_turning_van_whose_fits_the_gate_refused_is_measured_again()
-> Result<(), Box<dyn std::error::Error>> {
    let e = speed_errors(DemoScene::Intersection, 7577, 450)?;
    assert!(e.mae <= 1.0, "MAE {}", e.mae);
    assert!(e.p95 <= 3.0, "p95 {}", e.p95);
    Ok(())
}
