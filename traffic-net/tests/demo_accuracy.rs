//! The demo's speed and state errors against ground truth at the simulator's full camera
//! resolution (1280×720), where the BEV issue's metrology bars apply end to end: the simulated
//! detector, the tracker and traffic-bev as the `demo` command runs them, with the demo's
//! hand calibration.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use traffic_net::demo::{DemoOptions, run_demo};
use traffic_net::pipeline::Progress;

#[test]
fn demo_at_1280x720_meets_the_speed_metrology_bars() -> Result<(), Box<dyn std::error::Error>> {
    let options = DemoOptions {
        frames: Some(240),
        videos: false,
        progress: Progress::Quiet,
        ..DemoOptions::default()
    };
    let r = run_demo(&options, Arc::new(AtomicBool::new(false)))?;
    eprintln!(
        "demo 1280x720, 240 frames: speed MAE {:.3} p95 {:.3} km/h over {} samples, position \
         median {:.3} m",
        r.speed_mae_kmh, r.speed_p95_kmh, r.speed_samples, r.position_median_m
    );
    // Measured: MAE 0.61 km/h, p95 1.69 km/h over 481 samples; position median 0.08 m.
    // Issue 6's bars: MAE <= 1 km/h, p95 <= 3 km/h over vehicles moving faster than 10 km/h.
    assert!(r.speed_samples > 400, "{} speed samples", r.speed_samples);
    assert!(r.speed_mae_kmh <= 1.0, "speed MAE {}", r.speed_mae_kmh);
    assert!(r.speed_p95_kmh <= 3.0, "speed p95 {}", r.speed_p95_kmh);
    assert!(
        r.position_median_m <= 0.15,
        "position median {}",
        r.position_median_m
    );
    assert!(
        r.calibration_median_error_m <= 0.1,
        "{}",
        r.calibration_median_error_m
    );
    for (name, e) in [
        ("parked", r.parked),
        ("speeding", r.speeding),
        ("collision risk", r.collision_risk),
    ] {
        assert!(e.precision >= 0.95 && e.recall >= 0.95, "{name}: {e:?}");
    }
    assert_eq!((r.parked.truth, r.speeding.truth), (2, 1));
    Ok(())
}

/// The accuracy matrix runs the demo without rendering: the measurements must be those of the
/// rendered demo (the simulated detector reads the truth, which rendering does not change).
#[test]
fn unrendered_demo_measures_what_the_rendered_one_does() -> Result<(), Box<dyn std::error::Error>> {
    let run = |render: bool| {
        let out = tempfile::tempdir()?;
        let options = DemoOptions {
            scene: traffic_net::demo::DemoScene::Intersection,
            seed: 5,
            frames: Some(150),
            image_size: Some([480, 270]),
            out_dir: Some(out.path().to_path_buf()),
            videos: false,
            render,
            progress: Progress::Quiet,
            ..DemoOptions::default()
        };
        let r = run_demo(&options, Arc::new(AtomicBool::new(false)))?;
        Ok::<_, Box<dyn std::error::Error>>(r)
    };
    let (rendered, unrendered) = (run(true)?, run(false)?);
    assert!(rendered.speed_samples > 50, "{}", rendered.speed_samples);
    assert_eq!(rendered.samples, unrendered.samples);
    assert_eq!(rendered.mota, unrendered.mota);
    assert_eq!(rendered.idf1, unrendered.idf1);
    assert_eq!(
        rendered.id_switches_by_class,
        unrendered.id_switches_by_class
    );
    assert_eq!(rendered.counts, unrendered.counts);
    assert_eq!(
        (rendered.parked, rendered.speeding, rendered.collision_risk),
        (
            unrendered.parked,
            unrendered.speeding,
            unrendered.collision_risk
        )
    );
    Ok(())
}
