//! `traffic-net detect`: road users in still images.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use serde::Serialize;
use traffic_detect::{Device, LabelMap, ModelDetection, OnnxDetector};

/// Environment variable naming the default model.
const MODEL_ENV: &str = "TRAFFIC_NET_MODEL";

#[derive(Debug, Args)]
pub struct DetectArgs {
    /// ONNX detector model (YOLOX, YOLOv5 or YOLOv8/11 export); default: $TRAFFIC_NET_MODEL.
    #[arg(long, value_name = "PATH")]
    model: Option<PathBuf>,
    /// Print one JSON document per image (JSON Lines) instead of text.
    #[arg(long)]
    json: bool,
    /// Keep detections scoring above this.
    #[arg(long, default_value_t = 0.3, value_name = "SCORE")]
    score_threshold: f32,
    /// Per-class NMS IoU threshold.
    #[arg(long, default_value_t = 0.45, value_name = "IOU")]
    nms_iou: f64,
    /// Label file for a custom model (one label per line, `label: road_user_class`, or JSON);
    /// default COCO.
    #[arg(long, value_name = "PATH")]
    labels: Option<PathBuf>,
    /// Also list detections of model classes that are no road users (COCO "dog", "tie" ...).
    #[arg(long)]
    all_classes: bool,
    /// Where inference runs.
    #[arg(long, value_enum, default_value_t = DeviceArg::Auto)]
    device: DeviceArg,
    /// Images to detect road users in (PNG or JPEG).
    #[arg(required = true, value_name = "IMAGE")]
    images: Vec<PathBuf>,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum DeviceArg {
    /// CUDA when available, else CPU.
    Auto,
    /// CPU only.
    Cpu,
    /// CUDA or fail.
    Cuda,
}

/// One detection as printed with `--json`.
#[derive(Debug, Serialize)]
struct JsonDetection<'a> {
    /// The model's own label ("bus", "person", "truck").
    class: &'a str,
    /// The model's class id.
    class_id: usize,
    score: f64,
    box_xyxy: [f64; 4],
    /// The road-user class it maps to, `null` when none.
    road_user: Option<&'static str>,
}

#[derive(Debug, Serialize)]
struct JsonImage<'a> {
    image: String,
    width: u32,
    height: u32,
    detections: Vec<JsonDetection<'a>>,
}

fn round(value: f64, decimals: i32) -> f64 {
    let f = 10f64.powi(decimals);
    (value * f).round() / f
}

pub fn run(args: DetectArgs) -> Result<()> {
    let model = match args.model.clone() {
        Some(m) => m,
        None => match std::env::var_os(MODEL_ENV).filter(|v| !v.is_empty()) {
            Some(m) => PathBuf::from(m),
            None => bail!(
                "no detector model given: pass --model PATH or set {MODEL_ENV} (e.g. --model ../shared/models/yolox_nano.onnx)"
            ),
        },
    };
    let mut builder = OnnxDetector::builder(&model)
        .score_threshold(args.score_threshold)
        .nms_iou(args.nms_iou)
        .device(match args.device {
            DeviceArg::Auto => Device::Auto,
            DeviceArg::Cpu => Device::Cpu,
            DeviceArg::Cuda => Device::Cuda,
        });
    if let Some(labels) = &args.labels {
        builder = builder.label_map(LabelMap::load(labels)?);
    }
    let mut detector = builder
        .build()
        .with_context(|| format!("loading detector {}", model.display()))?;

    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    // An unreadable image among thousands costs that image, not the batch: said, counted, and
    // the exit status says it at the end.
    let mut unreadable = 0usize;
    for path in &args.images {
        let image = match load_image(path) {
            Ok(image) => image,
            Err(e) => {
                eprintln!("traffic-net: error: {e:#}; skipped");
                unreadable += 1;
                continue;
            }
        };
        let detections = detector
            .detect_all(&image)
            .with_context(|| format!("detecting in {}", path.display()))?;
        let labels = detector.label_map();
        let shown: Vec<&ModelDetection> = detections
            .iter()
            .filter(|d| args.all_classes || labels.class(d.class_id).is_some())
            .collect();
        if args.json {
            let doc = JsonImage {
                image: path.display().to_string(),
                width: image.width(),
                height: image.height(),
                detections: shown
                    .iter()
                    .map(|d| JsonDetection {
                        class: labels.name(d.class_id).unwrap_or("?"),
                        class_id: d.class_id,
                        score: round(f64::from(d.score), 5),
                        box_xyxy: d.bbox.to_xyxy().map(|v| round(v, 3)),
                        road_user: labels.class(d.class_id).map(|c| c.name()),
                    })
                    .collect(),
            };
            serde_json::to_writer(&mut out, &doc)?;
            writeln!(out)?;
        } else {
            writeln!(
                out,
                "{} ({}x{}): {} detection{}",
                path.display(),
                image.width(),
                image.height(),
                shown.len(),
                if shown.len() == 1 { "" } else { "s" }
            )?;
            for d in shown {
                let label = labels.name(d.class_id).unwrap_or("?");
                let class = match labels.class(d.class_id) {
                    Some(c) if c.name() == label => c.name().to_string(),
                    Some(c) => format!("{} ({label})", c.name()),
                    None => format!("- ({label})"),
                };
                let [x1, y1, x2, y2] = d.bbox.to_xyxy();
                writeln!(
                    out,
                    "  {class:<28} {:.3}  {x1:8.1} {y1:8.1} {x2:8.1} {y2:8.1}",
                    d.score
                )?;
            }
        }
    }
    out.flush()?;
    if unreadable > 0 {
        bail!(
            "{unreadable} of {} images could not be read (see above); the others were processed",
            args.images.len()
        );
    }
    Ok(())
}

fn load_image(path: &Path) -> Result<image::RgbImage> {
    let (image, damage) = traffic_net::video::read_image(path)?;
    if let Some(damage) = damage {
        eprintln!("traffic-net: warning: {}: {damage}", path.display());
    }
    Ok(image)
}
