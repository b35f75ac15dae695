//! Runs the whole pipeline (simulated detector in place of the network, tracker, BEV, states,
//! heat maps and file outputs) on a short simulated street clip with a hand-picked calibration,
//! writes its outputs to a temporary folder and prints how far they are from the simulator's
//! truth: `cargo run -p traffic-net --example sim_clip --release -- [frames]`.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use traffic_net::demo::{DemoOptions, run_demo};
use traffic_net::pipeline::Progress;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let frames: u64 = match std::env::args().nth(1) {
        Some(s) => s
            .parse()
            .map_err(|e| format!("frames must be a whole number, got {s:?}: {e}"))?,
        None => 90,
    };
    let out = tempfile::tempdir()?;
    let options = DemoOptions {
        frames: Some(frames),
        image_size: Some([640, 360]),
        out_dir: Some(out.path().to_path_buf()),
        videos: false,
        progress: Progress::Quiet,
        ..DemoOptions::default()
    };
    // Ctrl-C would set this flag; the example runs to the end.
    let report = run_demo(&options, Arc::new(AtomicBool::new(false)))?;
    let r = &report.run;
    println!(
        "{} frames at {:.0} fps: {} detections, {} tracks, {} events ({:.1} ms analytics per frame)",
        r.frames, r.fps, r.detections, r.tracks, r.events, r.analytics_ms_per_frame
    );
    println!(
        "calibration ({}): median ground error {:.2} m; MOTA {:.3}, IDF1 {:.3}",
        report.calibration_method, report.calibration_median_error_m, report.mota, report.idf1
    );
    println!(
        "speed: MAE {:.2} km/h, p95 {:.2} km/h over {} samples",
        report.speed_mae_kmh, report.speed_p95_kmh, report.speed_samples
    );
    let mut files: Vec<String> = std::fs::read_dir(out.path())?
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .collect();
    files.sort();
    println!("outputs in {}: {}", out.path().display(), files.join(", "));
    Ok(())
}
