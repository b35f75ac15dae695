//! Tracks the public detections of MOTChallenge's TUD-Campus with the SORT-compatible tracker
//! and scores the result against the ground truth (py-motmetrics' definitions):
//! `cargo run -p traffic-track --example tud_campus --release`.

use traffic_detect::RoadUserClass;
use traffic_track::mot::{self, MotSequence};
use traffic_track::{Tracker, metrics};

const DIR: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/mot/TUD-Campus"
);

fn main() -> Result<(), traffic_track::TrackError> {
    let detections = MotSequence::read_detections(format!("{DIR}/det.txt"))?;
    let ground_truth = MotSequence::read_ground_truth(format!("{DIR}/gt.txt"))?;
    let mut tracker = Tracker::sort_compatible();
    let results = mot::track_sequence(&mut tracker, &detections, RoadUserClass::Pedestrian);
    let m = metrics::evaluate(&ground_truth, &results);
    println!(
        "TUD-Campus: {} frames, {} detections -> {} track rows",
        detections.last_frame(),
        detections.rows().len(),
        results.rows().len()
    );
    println!(
        "MOTA {:.3}  MOTP {:.3}  IDF1 {:.3}  switches {}  false positives {}  misses {}",
        m.mota, m.motp, m.idf1, m.num_switches, m.num_false_positives, m.num_misses
    );
    Ok(())
}
