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
    let n: u64 = std::env::var("PREVIEW_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(30)
        .min(sim.frame_count());
    let cpu0 = cpu_seconds();
    let t = std::time::Instant::now();
    for i in 0..n {
        sim.render_into(i, &mut img)?;
    }
    let wall = t.elapsed().as_secs_f64();
    let cpu = cpu_seconds().zip(cpu0).map(|(a, b)| a - b);
    eprintln!(
        "{:.1} fps wall over {n} frames; CPU {} s per frame (on an idle 2-core machine: {} fps)",
        n as f64 / wall,
        cpu.map(|c| format!("{:.4}", c / n as f64))
            .unwrap_or_else(|| "?".into()),
        cpu.map(|c| format!("{:.0}", 2.0 * n as f64 / c))
            .unwrap_or_else(|| "?".into()),
    );
    Ok(())
}

/// User + system CPU time of this process (Linux `/proc/self/stat`, 100 ticks per second).
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}
