//! Writes a preset's satellite image, camera background, one camera frame and its BEV frame as
//! PNGs and prints timings: `cargo run -p traffic-sim --example preview -- [preset|all] /tmp/out 300`.
use traffic_sim::{SceneConfig, Simulation};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let presets: Vec<&str> = match args.get(1).map(String::as_str) {
        None | Some("all") => vec!["urban_straight", "intersection", "curved", "motorway"],
        Some(p) => vec![p],
    };
    let out = std::path::PathBuf::from(args.get(2).map(String::as_str).unwrap_or("."));
    let frame: u64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(300);
    std::fs::create_dir_all(&out)?;
    for preset in presets {
        one(preset, &out, frame)?;
    }
    Ok(())
}

fn one(preset: &str, out: &std::path::Path, frame: u64) -> Result<(), Box<dyn std::error::Error>> {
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
    let ev = sim.events();
    eprintln!(
        "events: {} parked, {} speeding, {} close encounters ({} deliberate)",
        ev.parked.len(),
        ev.speeding.len(),
        ev.close_encounters.len(),
        ev.close_encounters.iter().filter(|e| e.deliberate).count()
    );
    let mut img = image::RgbImage::new(sim.camera_size()[0], sim.camera_size()[1]);
    let t = std::time::Instant::now();
    let n = 30.min(sim.frame_count());
    for i in 0..n {
        sim.render_into(i, &mut img)?;
    }
    eprintln!(
        "{:.1} fps over {n} frames",
        n as f64 / t.elapsed().as_secs_f64()
    );
    Ok(())
}
