//! Writes a preset's satellite image, camera background, one camera frame and its BEV frame as
//! PNGs: `cargo run -p traffic-sim --example preview -- urban_straight /tmp/out 300`.
use traffic_sim::{SceneConfig, Simulation};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let preset = args.get(1).map(String::as_str).unwrap_or("urban_straight");
    let out = std::path::PathBuf::from(args.get(2).map(String::as_str).unwrap_or("."));
    let frame: u64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(300);
    std::fs::create_dir_all(&out)?;
    let t = std::time::Instant::now();
    let sim = Simulation::new(SceneConfig::preset(preset)?, 1)?;
    eprintln!("built in {:.2?}: {sim:?}", t.elapsed());
    sim.satellite_image()
        .save(out.join(format!("{preset}_satellite.png")))?;
    sim.background_image()
        .save(out.join(format!("{preset}_background.png")))?;
    let t = std::time::Instant::now();
    let f = sim.frame(frame)?;
    eprintln!("frame in {:.2?}", t.elapsed());
    f.camera_image
        .save(out.join(format!("{preset}_frame.png")))?;
    sim.bev_frame(frame)?
        .save(out.join(format!("{preset}_bev.png")))?;
    for o in &f.truth.objects {
        eprintln!(
            "id {:3} {:>20} box ({:6.1},{:6.1},{:6.1},{:6.1}) occ {:.2} v {:5.2} m/s hdg {:7.1}",
            o.id,
            o.class.name(),
            o.bbox.x1,
            o.bbox.y1,
            o.bbox.x2,
            o.bbox.y2,
            o.occlusion,
            o.speed_mps,
            o.heading_deg
        );
    }
    eprintln!("{}", serde_json::to_string_pretty(sim.events())?);
    Ok(())
}
