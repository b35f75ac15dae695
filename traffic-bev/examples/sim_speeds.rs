//! Maps a simulated street into metres and prints the road users' speeds once a second: a
//! traffic-sim clip (its exact calibration) through the simulated detector and the tracker
//! into the BEV analyser. `cargo run -p traffic-bev --example sim_speeds --release -- [seconds]`

use traffic_bev::{BevAnalyser, BevMapper, TrackObservation};
use traffic_sim::{SceneConfig, SimulatedDetector, Simulation};
use traffic_track::Tracker;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let seconds: f64 = match std::env::args().nth(1) {
        Some(s) => s
            .parse()
            .map_err(|e| format!("seconds must be a number, got {s:?}: {e}"))?,
        None => 10.0,
    };
    let mut scene = SceneConfig::urban_straight();
    scene.duration_s = seconds;
    let sim = Simulation::new(scene, 11)?;
    let [w, h] = sim.camera_size();
    // The scene's exact G, lens and scale; a real camera would load its calibration file.
    let mapper = BevMapper::new(
        sim.camera_to_satellite(),
        sim.distortion(),
        sim.metres_per_pixel(),
    )?;
    let mut bev = BevAnalyser::builder(mapper)
        .fps(sim.fps())
        .image_size(w, h)
        .build()?;
    let mut detector = SimulatedDetector::builder()
        .image_size(w, h)
        .seed(11)
        .build();
    let mut tracker = Tracker::builder().build()?;
    let every = sim.fps().round().max(1.0) as u64;
    for f in 0..sim.frame_count() {
        // The detector reads the truth: no rendering, so the example runs in a moment.
        let truth = sim.truth(f)?;
        let tracks = tracker.update(&detector.detect(&truth));
        let observations: Vec<TrackObservation> =
            tracks.iter().map(TrackObservation::from).collect();
        let states = bev.update(&observations);
        if f % every != 0 {
            continue;
        }
        println!("t = {:>4.1} s", f as f64 / sim.fps());
        for s in states.iter().filter(|s| !s.predicted) {
            let Some(v) = s.speed else { continue };
            let truth_kmh = truth
                .objects
                .iter()
                .filter_map(|o| {
                    let d = (o.position_m[0] - s.position_m[0])
                        .hypot(o.position_m[1] - s.position_m[1]);
                    (d < 2.0).then_some((d, o.speed_mps * 3.6))
                })
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .map_or("-".to_string(), |(_, k)| format!("{k:.1}"));
            println!(
                "  track {:>3} {:<12} at ({:>6.1}, {:>5.1}) m  {:>5.1} ± {:.1} km/h  (truth {truth_kmh})",
                s.id,
                s.class.name(),
                s.position_m[0],
                s.position_m[1],
                v.kmh(),
                v.sigma_kmh()
            );
        }
    }
    Ok(())
}
