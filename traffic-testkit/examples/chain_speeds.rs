//! The simulated detector → tracker → BEV chain on the urban street, scored the way traffic-bev's
//! accuracy test scores it (vehicles faster than 10 km/h, unoccluded, untruncated, matched to
//! their truth box by IoU > 0.5): `cargo run -p traffic-testkit --example chain_speeds --release
//! -- [seconds] [seed]`.

use traffic_sim::SceneConfig;
use traffic_testkit::{SimChain, best_truth_match, mean, percentile};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let seconds: f64 = args.next().map_or(Ok(10.0), |s| s.parse())?;
    let seed: u64 = args.next().map_or(Ok(11), |s| s.parse())?;
    let mut scene = SceneConfig::urban_straight();
    scene.duration_s = seconds;
    let mut errors_kmh = Vec::new();
    for frame in SimChain::scene(scene, seed)?.build()? {
        let frame = frame?;
        for s in &frame.states {
            let (Some(v), Some(t)) = (s.speed, frame.tracks.iter().find(|t| t.id == s.id)) else {
                continue;
            };
            let Some((o, _)) =
                best_truth_match(&frame.truth.objects, &t.bbox).filter(|m| m.1 > 0.5)
            else {
                continue;
            };
            if o.class.is_vehicle()
                && o.speed_mps * 3.6 > 10.0
                && o.occlusion <= 0.2
                && o.truncation == 0.0
            {
                errors_kmh.push((v.kmh() - o.speed_mps * 3.6).abs());
            }
        }
    }
    let n = errors_kmh.len();
    let mae = mean(&errors_kmh);
    let p95 = percentile(&mut errors_kmh, 0.95);
    println!("{seconds} s, seed {seed}: {n} speed samples, MAE {mae:.3} km/h, p95 {p95:.3} km/h");
    Ok(())
}
