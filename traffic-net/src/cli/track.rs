//! `traffic-net track`: MOTChallenge det.txt in, MOTChallenge tracks out.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use traffic_detect::RoadUserClass;
use traffic_track::{MotSequence, MotWriter, Tracker};

#[derive(Debug, Args)]
#[command(
    after_help = "Examples:\n  traffic-net track --det det.txt --out result.txt\n  traffic-net track --det det.txt --out sort.txt --sort"
)]
pub struct TrackArgs {
    /// MOTChallenge detections (`frame,-1,x,y,w,h,score,...`).
    #[arg(long, value_name = "DET_TXT")]
    det: PathBuf,
    /// Where to write the tracks (MOTChallenge result format).
    #[arg(long, value_name = "RESULT_TXT")]
    out: PathBuf,
    /// The SORT-compatible configuration (one class, max_age 1, min_hits 3, IoU 0.3) that
    /// reproduces the reference SORT; default is MOMCT.
    #[arg(long)]
    sort: bool,
    /// Frames a track survives without a detection (default: the tracker's).
    #[arg(long, value_name = "FRAMES")]
    max_age: Option<u32>,
    /// Detections before a track is reported (default: the tracker's).
    #[arg(long, value_name = "HITS")]
    min_hits: Option<u32>,
    /// Minimum IoU for a detection to continue a track (default: the tracker's).
    #[arg(long, value_name = "IOU")]
    iou_threshold: Option<f64>,
}

pub fn run(args: TrackArgs) -> Result<()> {
    // Ctrl-C / SIGTERM from the start: a long read or tracking stops at the next frame.
    let stop = super::run::stop_on_ctrl_c(None);
    let det = MotSequence::read_detections(&args.det)?;
    let mut tracker = if args.sort
        && args.max_age.is_none()
        && args.min_hits.is_none()
        && args.iou_threshold.is_none()
    {
        Tracker::sort_compatible()
    } else {
        let mut b = if args.sort {
            Tracker::builder()
                .class_vector(false)
                .max_age(1)
                .min_hits(3)
                .iou_threshold(0.3)
        } else {
            Tracker::builder()
        };
        if let Some(v) = args.max_age {
            b = b.max_age(v);
        }
        if let Some(v) = args.min_hits {
            b = b.min_hits(v);
        }
        if let Some(v) = args.iou_threshold {
            b = b.iou_threshold(v);
        }
        b.build()?
    };
    // Ctrl-C / SIGTERM: stop tracking, write nothing (the result file is written whole or not
    // at all), exit 130; its hidden temporary file goes with the writer.
    let interrupted = || super::Interrupted::NothingWritten;
    // det.txt carries no class: every box is one class, which the class vector then keeps.
    let tracks = traffic_track::mot::track_sequence_until(
        &mut tracker,
        &det,
        RoadUserClass::Pedestrian,
        &stop,
    )
    .ok_or_else(interrupted)?;
    let mut writer = MotWriter::create(&args.out)?;
    for (k, row) in tracks.rows().iter().enumerate() {
        if k % 4096 == 0 && stop.load(std::sync::atomic::Ordering::SeqCst) {
            return Err(interrupted().into());
        }
        writer.write_row(row)?;
    }
    writer
        .finish()
        .with_context(|| format!("writing {}", args.out.display()))?;
    let ids: std::collections::BTreeSet<i64> = tracks.rows().iter().map(|r| r.id).collect();
    eprintln!(
        "{} boxes of {} tracks over {} frames written to {}",
        tracks.rows().len(),
        ids.len(),
        det.frame_numbers().len(),
        args.out.display()
    );
    Ok(())
}
