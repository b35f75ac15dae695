//! `traffic-net eval`: MOT metrics of a tracker's result against ground truth.

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::Args;
use traffic_track::MotSequence;

#[derive(Debug, Args)]
#[command(
    after_help = "Examples:\n  traffic-net eval --gt gt.txt --hyp result.txt\n  traffic-net eval --gt gt.txt --hyp result.txt --json"
)]
pub struct EvalArgs {
    /// Ground truth (MOTChallenge gt.txt).
    #[arg(long, value_name = "GT_TXT")]
    gt: PathBuf,
    /// Tracker result (MOTChallenge format).
    #[arg(long, value_name = "RESULT_TXT")]
    hyp: PathBuf,
    /// Print one JSON object keyed by py-motmetrics' metric names.
    #[arg(long)]
    json: bool,
}

pub fn run(args: EvalArgs) -> Result<()> {
    let gt = MotSequence::read_ground_truth(&args.gt)?;
    let hyp = MotSequence::read_results(&args.hyp)?;
    warn_repeated_ids(&gt, &args.gt, "object");
    warn_repeated_ids(&hyp, &args.hyp, "track");
    let m = traffic_track::metrics::evaluate(&gt, &hyp);
    if args.json {
        println!("{}", serde_json::to_string(&m)?);
        return Ok(());
    }
    println!("{:<22}{:>12}", "metric", "value");
    let rows: [(&str, String); 15] = [
        ("IDF1", format!("{:.3}", m.idf1)),
        ("IDP", format!("{:.3}", m.idp)),
        ("IDR", format!("{:.3}", m.idr)),
        ("Recall", format!("{:.3}", m.recall)),
        ("Precision", format!("{:.3}", m.precision)),
        ("GT objects", m.num_unique_objects.to_string()),
        ("MT", m.mostly_tracked.to_string()),
        ("PT", m.partially_tracked.to_string()),
        ("ML", m.mostly_lost.to_string()),
        ("FP", m.num_false_positives.to_string()),
        ("FN", m.num_misses.to_string()),
        ("ID switches", m.num_switches.to_string()),
        ("Fragmentations", m.num_fragmentations.to_string()),
        ("MOTA", format!("{:.3}", m.mota)),
        ("MOTP (1-IoU)", format!("{:.3}", m.motp)),
    ];
    for (k, v) in rows {
        println!("{k:<22}{v:>12}");
    }
    Ok(())
}

/// A repeated id in one frame is scored as two objects (IDF1 and MOTA move without a word):
/// say so, with the first cases.
fn warn_repeated_ids(sequence: &MotSequence, path: &Path, what: &str) {
    let repeated = sequence.repeated_ids();
    let Some(&(frame, id, count)) = repeated.first() else {
        return;
    };
    let more = match repeated.len() {
        1 => String::new(),
        n => format!(" (and {} more frame/id pairs)", n - 1),
    };
    eprintln!(
        "traffic-net: warning: {}: {what} id {id} appears {count} times in frame {frame}{more}; \
         each copy is scored as a separate {what}, which changes IDF1 and MOTA: give each {what} \
         one row per frame",
        path.display()
    );
}
