//! `run --zones`: counting through the command line, on frames and detections made for it.

use std::path::Path;
use std::process::{Command, Output};
use traffic_testkit::shared::text;

const BIN: &str = env!("CARGO_BIN_EXE_traffic-net");

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn traffic_net(args: &[&str]) -> std::io::Result<Output> {
    Command::new(BIN).args(args).output()
}

/// 60 grey 320×120 frames and a car box driving east at 4 px per frame from x = 10.
fn clip(dir: &Path) -> TestResult {
    let frames = dir.join("frames");
    std::fs::create_dir(&frames)?;
    let mut det = String::new();
    for k in 0..60u32 {
        image::RgbImage::from_pixel(320, 120, image::Rgb([90, 90, 90]))
            .save(frames.join(format!("{:04}.png", k + 1)))?;
        let left = 10 + 4 * k;
        det.push_str(&format!("{},-1,{left},40,40,30,0.9,-1,-1,-1\n", k + 1));
    }
    std::fs::write(dir.join("det.txt"), det)?;
    Ok(())
}

/// `run` over the clip made by [`clip`] in `dir` with `zones` and further arguments.
fn run_clip(dir: &Path, zones: &Path, more: &[&str]) -> std::io::Result<Output> {
    let p = |x: &Path| x.to_string_lossy().to_string();
    let (frames, det, zones) = (p(&dir.join("frames")), p(&dir.join("det.txt")), p(zones));
    let mut args = vec![
        "run",
        "--video",
        &frames,
        "--fps",
        "25",
        "--detections",
        &det,
        "--zones",
        &zones,
    ];
    args.extend_from_slice(more);
    traffic_net(&args)
}

const LINE_AT_160: &str = r#"{"type": "FeatureCollection", "units": "camera_px", "features": [
  {"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[160, 0], [160, 120]]},
   "properties": {"name": "gate", "directions": ["eastbound", "westbound"]}},
  {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [[[200, 0], [260, 0], [260, 120], [200, 120], [200, 0]]]},
   "properties": {"name": "east"}}]}"#;

/// `run` over the clip with [`LINE_AT_160`], 1 s intervals and the recording time `recorded_at`;
/// the folder (kept alive), the output folder and the process's output.
fn run_line_at_160(
    recorded_at: &str,
) -> Result<(tempfile::TempDir, std::path::PathBuf, Output), Box<dyn std::error::Error>> {
    let dir = tempfile::tempdir()?;
    clip(dir.path())?;
    let zones = dir.path().join("zones.geojson");
    std::fs::write(&zones, LINE_AT_160)?;
    let out = dir.path().join("out");
    let p = |x: &Path| x.to_string_lossy().to_string();
    let result = run_clip(
        dir.path(),
        &zones,
        &[
            "--interval",
            "1s",
            "--recorded-at",
            recorded_at,
            "--out",
            &p(&out),
            "--no-video",
            "--quiet",
        ],
    )?;
    Ok((dir, out, result))
}

#[test]
fn camera_pixel_zones_count_a_car_once_eastbound() -> TestResult {
    let (_dir, out, result) = run_line_at_160("2026-05-04T07:30:00Z")?;
    assert!(
        result.status.success(),
        "run failed: {}",
        text(&result.stderr)
    );
    let counts = std::fs::read_to_string(out.join("counts.csv"))?;
    let rows: Vec<Vec<&str>> = counts
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    // 60 frames at 25 fps: intervals [0,1), [1,2), [2,2.4); two directions each.
    let all: Vec<&Vec<&str>> = rows.iter().filter(|r| r[7] == "all").collect();
    assert_eq!(all.len(), 6, "{counts}");
    let counted: Vec<(&str, &str, &str)> = all
        .iter()
        .filter(|r| r[8] != "0")
        .map(|r| (r[0], r[6], r[8]))
        .collect();
    // The box's bottom centre (x + 20) reaches x = 160 at frame 32.5 (0-based), 1.3 s.
    assert_eq!(counted, vec![("1.000", "eastbound", "1")], "{counts}");
    assert_eq!(all[2][2], "2026-05-04T07:30:01.000Z");
    // Camera pixels: no metric columns.
    assert!(
        rows.iter().all(|r| r[9].is_empty() && r[11].is_empty()),
        "{counts}"
    );
    let events = std::fs::read_to_string(out.join("zone_events.jsonl"))?;
    let kinds: Vec<serde_json::Value> = events
        .lines()
        .map(serde_json::from_str)
        .collect::<Result<_, _>>()?;
    assert_eq!(kinds.len(), 2, "{events}");
    assert_eq!(kinds[0]["event"], "enter");
    assert_eq!(kinds[0]["zone"], "east");
    // Bottom centre at x = 200 at frame 42.5: 1.70 s; the box leaves x = 260 at frame 57.5.
    let entered = kinds[0]["time_s"].as_f64().unwrap_or(f64::NAN);
    assert!((entered - 1.70).abs() <= 0.04 + 1e-9, "{entered}");
    let html = std::fs::read_to_string(out.join("report.html"))?;
    assert!(html.contains("camera pixels (no calibration)"));
    Ok(())
}

/// With a recording time the intervals go on the clock's boundaries: 0.6 s past a second, the
/// first 1 s interval is the 0.4 s up to the next whole second.
#[test]
fn intervals_follow_the_recording_clock() -> TestResult {
    let (_dir, out, result) = run_line_at_160("2026-05-04T07:30:00.600Z")?;
    assert!(result.status.success(), "{}", text(&result.stderr));
    let counts = std::fs::read_to_string(out.join("counts.csv"))?;
    let all: Vec<Vec<String>> = counts
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_string).collect())
        .filter(|r: &Vec<String>| r[7] == "all" && r[6] == "eastbound")
        .collect();
    let intervals: Vec<[&str; 5]> = all
        .iter()
        .map(|r| [&*r[0], &*r[1], &*r[2], &*r[3], &*r[8]])
        .collect();
    // 2.4 s of video from 07:30:00.6; the crossing at 1.3 s is in the interval that ends at
    // 07:30:02.
    assert_eq!(
        intervals,
        vec![
            [
                "0.000",
                "0.400",
                "2026-05-04T07:30:00.600Z",
                "2026-05-04T07:30:01.000Z",
                "0"
            ],
            [
                "0.400",
                "1.400",
                "2026-05-04T07:30:01.000Z",
                "2026-05-04T07:30:02.000Z",
                "1"
            ],
            [
                "1.400",
                "2.400",
                "2026-05-04T07:30:02.000Z",
                "2026-05-04T07:30:03.000Z",
                "0"
            ],
        ],
        "{counts}"
    );
    Ok(())
}

#[test]
fn a_bad_zones_file_fails_before_the_output_folder_is_touched() -> TestResult {
    let dir = tempfile::tempdir()?;
    clip(dir.path())?;
    let out = dir.path().join("out");
    let p = |x: &Path| x.to_string_lossy().to_string();
    for (text_of_file, needle) in [
        (
            r#"{"type": "FeatureCollection", "features": [{"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[2.35, 48.85], [2.36, 48.85]]}, "properties": {}}]}"#,
            "satellite_bounds",
        ),
        (
            r#"{"type": "FeatureCollection", "units": "satellite_px", "features": [{"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[1, 2], [3, 4]]}, "properties": {}}]}"#,
            "--calibration",
        ),
        ("not json", "zones.geojson"),
    ] {
        let zones = dir.path().join("zones.geojson");
        std::fs::write(&zones, text_of_file)?;
        let result = run_clip(dir.path(), &zones, &["--out", &p(&out), "--quiet"])?;
        assert_eq!(result.status.code(), Some(1));
        let err = text(&result.stderr);
        assert!(err.contains(needle), "{err}");
        assert!(!out.exists(), "the output folder was created");
    }
    let zones = dir.path().join("zones.geojson");
    std::fs::write(&zones, LINE_AT_160)?;
    let bad_interval = run_clip(
        dir.path(),
        &zones,
        &["--interval", "15 fortnights", "--out", &p(&out)],
    )?;
    assert_eq!(bad_interval.status.code(), Some(1));
    assert!(text(&bad_interval.stderr).contains("--interval 15 fortnights"));
    assert!(!out.exists());
    Ok(())
}
