//! Real-data metric check on BrnoCompSpeed session0_left: a ground-plane rectification fitted to
//! some surveyed `distanceMeasurement` segments, checked on the others, and on the dataset's
//! measurement-line crossing times of 100+ cars with LIDAR speeds.

use serde_json::Value;
use traffic_calib::{DistanceSegment, GroundRectification, line_through, vanishing_point};

const GT: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/calib/brno_session0_left/gt_data.derived.json"
);

struct Brno {
    segments: Vec<DistanceSegment>,
    along_vp: [f64; 3],
    across_vp: [f64; 3],
    measurement_lines: Vec<[f64; 3]>,
    lane_lines: Vec<[f64; 3]>,
    cars: Vec<Value>,
}

fn line(v: &Value) -> [f64; 3] {
    let a = v.as_array().expect("line is an array");
    [0, 1, 2].map(|i| a[i].as_f64().expect("line entry is a number"))
}

fn load() -> Brno {
    let text = std::fs::read_to_string(GT).expect("BrnoCompSpeed ground truth is in shared/data");
    let gt: Value = serde_json::from_str(&text).expect("valid JSON");
    let point = |v: &Value| {
        let a = v.as_array().expect("point is an array");
        let w = a[2].as_f64().expect("number");
        [
            a[0].as_f64().expect("number") / w,
            a[1].as_f64().expect("number") / w,
        ]
    };
    let segments = gt["distanceMeasurement"]
        .as_array()
        .expect("segments")
        .iter()
        .map(|s| DistanceSegment {
            p1: point(&s["p1"]),
            p2: point(&s["p2"]),
            distance_m: s["distance"].as_f64().expect("distance"),
        })
        .collect();
    let lane_lines: Vec<[f64; 3]> = gt["laneDivLines"]
        .as_array()
        .expect("lanes")
        .iter()
        .map(line)
        .collect();
    let measurement_lines: Vec<[f64; 3]> = gt["measurementLines"]
        .as_array()
        .expect("lines")
        .iter()
        .map(line)
        .collect();
    // The vanishing points of the lane dividers (along the road) and of the measurement lines
    // (across it): image geometry only, no surveyed length.
    let along_vp = vanishing_point(&lane_lines).unwrap();
    let across_vp = vanishing_point(&measurement_lines).unwrap();
    Brno {
        segments,
        along_vp,
        across_vp,
        measurement_lines,
        lane_lines,
        cars: gt["cars"].as_array().expect("cars").clone(),
    }
}

fn fit(b: &Brno, train: &[usize]) -> GroundRectification {
    let segs: Vec<_> = train.iter().map(|&i| b.segments[i]).collect();
    GroundRectification::fit(&segs, [1920, 1080], b.along_vp, b.across_vp).unwrap()
}

#[test]
fn held_out_surveyed_distances_within_three_percent() {
    let b = load();
    let n = b.segments.len();
    assert_eq!(n, 14);
    // Split 1: every other segment (7 along-road / cross mixes) calibrates, the rest checks.
    let train: Vec<usize> = (0..n).step_by(2).collect();
    let test: Vec<usize> = (1..n).step_by(2).collect();
    let r = fit(&b, &train);
    let errs: Vec<f64> = test
        .iter()
        .map(|&i| r.relative_errors(&[b.segments[i]]).unwrap()[0])
        .collect();
    let mean = errs.iter().map(|e| e.abs()).sum::<f64>() / errs.len() as f64;
    let max = errs.iter().fold(0.0f64, |m, e| m.max(e.abs()));
    eprintln!(
        "brno even/odd split: held-out relative errors {errs:.4?}, mean |e| {mean:.4}, max {max:.4}"
    );
    assert!(mean <= 0.03, "mean held-out relative error {mean}");
    assert!(max <= 0.04, "max held-out relative error {max}");

    // Split 2: leave one out, every segment in turn.
    let loo: Vec<f64> = (0..n)
        .map(|k| {
            let train: Vec<usize> = (0..n).filter(|&i| i != k).collect();
            fit(&b, &train).relative_errors(&[b.segments[k]]).unwrap()[0]
        })
        .collect();
    let mean = loo.iter().map(|e| e.abs()).sum::<f64>() / n as f64;
    let max = loo.iter().fold(0.0f64, |m, e| m.max(e.abs()));
    eprintln!("brno leave-one-out: relative errors {loo:.4?}, mean |e| {mean:.4}, max {max:.4}");
    assert!(mean <= 0.03, "mean leave-one-out relative error {mean}");
    assert!(max <= 0.04, "max leave-one-out relative error {max}");
}

#[test]
fn speeds_from_measurement_line_crossings_match_lidar() {
    let b = load();
    let r = fit(&b, &(0..b.segments.len()).collect::<Vec<_>>());
    let meet = |a: [f64; 3], c: [f64; 3]| {
        let v = line_through(a, c); // the cross product is also the intersection of two lines
        [v[0] / v[2], v[1] / v[2]]
    };
    let mut abs_err_kmh = Vec::new();
    for car in &b.cars {
        let valid = car["valid"].as_bool().unwrap_or(false);
        let crossings = car["intersections"]
            .as_array()
            .map_or(&[][..], |v| v.as_slice());
        let Some(lane) = car["laneIndex"]
            .as_array()
            .and_then(|l| l.first())
            .and_then(Value::as_u64)
        else {
            continue;
        };
        if !valid || crossings.len() < 2 {
            continue;
        }
        let lane = lane as usize;
        // The car's crossing of measurement line m: the lane centre there, on the ground.
        let centre_m = |m: usize| {
            let a = r
                .image_to_metres(meet(b.measurement_lines[m], b.lane_lines[lane]))
                .unwrap();
            let c = r
                .image_to_metres(meet(b.measurement_lines[m], b.lane_lines[lane + 1]))
                .unwrap();
            [(a[0] + c[0]) / 2.0, (a[1] + c[1]) / 2.0]
        };
        let get = |v: &Value| {
            (
                v["measurementLineId"].as_u64().expect("line id") as usize,
                v["videoTime"].as_f64().expect("time"),
            )
        };
        let (first, last) = (get(&crossings[0]), get(&crossings[crossings.len() - 1]));
        let (p, q) = (centre_m(first.0), centre_m(last.0));
        let speed_kmh = (p[0] - q[0]).hypot(p[1] - q[1]) / (last.1 - first.1).abs() * 3.6;
        abs_err_kmh.push((speed_kmh - car["speed"].as_f64().expect("speed")).abs());
    }
    abs_err_kmh.sort_by(f64::total_cmp);
    let n = abs_err_kmh.len();
    let mean = abs_err_kmh.iter().sum::<f64>() / n as f64;
    let p95 = abs_err_kmh[(0.95 * (n - 1) as f64).round() as usize];
    eprintln!("brno speeds: {n} cars, mean |error| {mean:.3} km/h, p95 {p95:.3} km/h");
    assert!(n >= 100, "{n} valid cars");
    assert!(mean <= 1.0 && p95 <= 3.0, "mean {mean} p95 {p95}");
}
