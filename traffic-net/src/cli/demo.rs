//! `traffic-net demo`: a synthetic scene through the whole pipeline, errors against ground truth.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, ValueEnum};
use traffic_net::demo::{DemoOptions, DemoScene, run_demo};
use traffic_net::pipeline::Progress;

#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum SceneArg {
    /// Straight two-lane urban road with a zebra crossing.
    UrbanStraight,
    /// Four-way intersection.
    Intersection,
    /// Curved road.
    Curved,
    /// Motorway.
    Motorway,
}

#[derive(Debug, Args)]
#[command(
    after_help = "Examples:\n  traffic-net demo\n  traffic-net demo --scene intersection --frames 300 --out demo_out\n  traffic-net demo --frames 120 --width 640 --height 360 --json --no-video"
)]
pub struct DemoArgs {
    /// The preset scene.
    #[arg(long, value_enum, default_value_t = SceneArg::UrbanStraight)]
    scene: SceneArg,
    /// Seed of the scene and the simulated detector.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Frames to simulate (default: the scene's whole clip).
    #[arg(long, value_name = "N")]
    frames: Option<u64>,
    /// Camera image width (with --height; default the scene's).
    #[arg(long, requires = "height")]
    width: Option<u32>,
    /// Camera image height.
    #[arg(long, requires = "width")]
    height: Option<u32>,
    /// Output folder.
    #[arg(long, default_value = "traffic-net-demo", value_name = "DIR")]
    out: PathBuf,
    /// Skip annotated.mp4 and bev.mp4.
    #[arg(long)]
    no_video: bool,
    /// No progress output.
    #[arg(long)]
    quiet: bool,
    /// Print the results as one JSON object.
    #[arg(long)]
    json: bool,
}

impl SceneArg {
    pub(crate) fn scene(self) -> DemoScene {
        match self {
            SceneArg::UrbanStraight => DemoScene::UrbanStraight,
            SceneArg::Intersection => DemoScene::Intersection,
            SceneArg::Curved => DemoScene::Curved,
            SceneArg::Motorway => DemoScene::Motorway,
        }
    }
}

pub fn run(args: DemoArgs) -> Result<()> {
    let options = DemoOptions {
        scene: args.scene.scene(),
        seed: args.seed,
        frames: args.frames,
        image_size: args.width.zip(args.height).map(|(w, h)| [w, h]),
        out_dir: Some(args.out.clone()),
        videos: !args.no_video,
        progress: if args.quiet {
            Progress::Quiet
        } else if args.json {
            Progress::Json
        } else {
            Progress::Bar
        },
        ..Default::default()
    };
    let report = run_demo(&options, super::run::stop_on_ctrl_c(Some(args.out.clone())))?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    println!(
        "Traffic-Net demo: simulated scene, simulated detector, errors against the exact ground truth"
    );
    println!("calibration  {}", report.calibration_method);
    println!(
        "             ground error median {:.3} m, max {:.3} m",
        report.calibration_median_error_m, report.calibration_max_error_m
    );
    println!(
        "tracking     MOTA {:.3}, IDF1 {:.3}, {} identity switches",
        report.mota, report.idf1, report.id_switches
    );
    println!(
        "speed        {} samples of vehicles > 10 km/h: mean abs error {:.2} km/h, 95th percentile {:.2} km/h",
        report.speed_samples, report.speed_mae_kmh, report.speed_p95_kmh
    );
    println!(
        "heading      median abs error {:.1}°",
        report.heading_median_deg
    );
    println!(
        "position     median BEV error {:.2} m",
        report.position_median_m
    );
    println!(
        "road         region grown from the trajectories: IoU {:.3} with the true carriageway",
        report.road_iou
    );
    for (name, e) in [
        ("parked", &report.parked),
        ("speeding", &report.speeding),
        ("risk", &report.collision_risk),
    ] {
        println!(
            "{name:<12} {} episodes vs {} scripted: precision {:.2}, recall {:.2}",
            e.ours, e.truth, e.precision, e.recall
        );
    }
    for c in &report.counts {
        println!(
            "counts       {} {}: {} counted, {} scripted crossings in view",
            c.line, c.direction, c.counted, c.truth
        );
    }
    super::run::print_summary(&report.run, false)
}
