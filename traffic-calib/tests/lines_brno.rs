//! Calibration from lane lines and known distances, no satellite image, on BrnoCompSpeed
//! session0_left: the dataset's lane dividers (along the road), measurement lines (across) and
//! half of its 14 surveyed distances build a `lines.json`; the calibration file it gives must
//! measure the other half within 3 %, through the ordinary calibration API (top-view pixels ×
//! ι), after a save/load round trip.

use serde_json::{Value, json};
use traffic_calib::{Calibration, CalibrationMethod, Point2, RoadLines};

const GT: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/calib/brno_session0_left/gt_data.derived.json"
);

fn ground_truth() -> Value {
    serde_json::from_str(&std::fs::read_to_string(GT).expect("Brno ground truth")).expect("JSON")
}

fn point(v: &Value) -> [f64; 2] {
    let w = v[2].as_f64().expect("w");
    [v[0].as_f64().expect("x") / w, v[1].as_f64().expect("y") / w]
}

/// The `lines.json` a user would write from the dataset, with the surveyed segments `keep`.
fn lines_json(gt: &Value, keep: impl Fn(usize) -> bool) -> Value {
    let segments: Vec<Value> = gt["distanceMeasurement"]
        .as_array()
        .expect("segments")
        .iter()
        .enumerate()
        .filter(|(i, _)| keep(*i))
        .map(
            |(_, s)| json!({"p1": point(&s["p1"]), "p2": point(&s["p2"]), "metres": s["distance"]}),
        )
        .collect();
    json!({
        "image_size": [1920, 1080],
        "along_road": gt["laneDivLines"],
        "across_road": gt["measurementLines"],
        "distances": segments,
    })
}

#[test]
fn held_back_distances_within_three_percent_through_the_calibration_file() {
    let gt = ground_truth();
    let dir = tempfile::tempdir().expect("temp dir");
    let lines_path = dir.path().join("lines.json");
    std::fs::write(&lines_path, lines_json(&gt, |i| i % 2 == 0).to_string()).expect("write");
    let lines = RoadLines::load(&lines_path).expect("a valid lines file");
    let calib = lines.calibration().expect("calibration from lines");
    assert_eq!(calib.method, CalibrationMethod::LaneLines);
    let [w, h] = calib.satellite_size;
    assert!(
        w <= 2000 && h <= 2000 && w >= 100 && h >= 100,
        "top view {w}×{h}"
    );
    let path = dir.path().join("calib.json");
    calib.save(&path).expect("save");
    let calib = Calibration::load(&path).expect("load");
    let mut errors = Vec::new();
    for s in gt["distanceMeasurement"]
        .as_array()
        .expect("segments")
        .iter()
        .skip(1)
        .step_by(2)
    {
        let (p1, p2) = (point(&s["p1"]), point(&s["p2"]));
        let a = calib
            .camera_to_metres(Point2::new(p1[0], p1[1]))
            .expect("ground");
        let b = calib
            .camera_to_metres(Point2::new(p2[0], p2[1]))
            .expect("ground");
        let surveyed = s["distance"].as_f64().expect("distance");
        errors.push(((a - b).norm() - surveyed) / surveyed);
    }
    let mean = errors.iter().map(|e| e.abs()).sum::<f64>() / errors.len() as f64;
    let max = errors.iter().fold(0f64, |m, e| m.max(e.abs()));
    eprintln!(
        "held-back relative errors {errors:.4?}: mean {mean:.4} max {max:.4}; top view {w}×{h} at {:.3} m/px",
        calib.metres_per_pixel
    );
    assert_eq!(errors.len(), 7);
    assert!(mean <= 0.03 && max <= 0.04, "mean {mean} max {max}");
    // Along the road is up in the top view: a lane divider runs (nearly) vertically.
    let lane = &gt["laneDivLines"][1];
    let (a, b, c) = (
        lane[0].as_f64().unwrap(),
        lane[1].as_f64().unwrap(),
        lane[2].as_f64().unwrap(),
    );
    let on_line = |y: f64| Point2::new(-(b * y + c) / a, y);
    let (p, q) = (
        calib
            .camera_px_to_satellite_px(on_line(1000.0))
            .expect("near"),
        calib
            .camera_px_to_satellite_px(on_line(500.0))
            .expect("far"),
    );
    assert!(
        q.y < p.y && (q.x - p.x).abs() < 0.05 * (p.y - q.y),
        "lane runs {p:?} -> {q:?}"
    );
}

#[test]
fn bad_lines_files_are_refused_with_what_is_wrong() {
    let gt = ground_truth();
    let dir = tempfile::tempdir().expect("temp dir");
    let write = |name: &str, v: &Value| {
        let p = dir.path().join(name);
        std::fs::write(&p, v.to_string()).expect("write");
        p
    };
    let mut one_line = lines_json(&gt, |_| true);
    one_line["along_road"] = json!([[1.0, 0.0, -5.0]]);
    let e = RoadLines::load(&write("one.json", &one_line))
        .unwrap_err()
        .to_string();
    assert!(e.contains("along_road has 1 line"), "{e}");
    let mut no_size = lines_json(&gt, |_| true);
    no_size["image_size"] = json!([0, 1080]);
    let e = RoadLines::load(&write("size.json", &no_size))
        .unwrap_err()
        .to_string();
    assert!(e.contains("image_size"), "{e}");
    let e = RoadLines::load(&write("junk.json", &json!({"lines": 3})))
        .unwrap_err()
        .to_string();
    assert!(e.contains("expected {\"image_size\""), "{e}");
    let few = lines_json(&gt, |i| i == 0);
    let e = RoadLines::load(&write("few.json", &few))
        .expect("valid file")
        .calibration()
        .unwrap_err()
        .to_string();
    assert!(e.contains("segments"), "{e}");
    let e = RoadLines::load(&dir.path().join("missing.json"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing.json"), "{e}");
}
