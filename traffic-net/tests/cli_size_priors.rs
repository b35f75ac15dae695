//! `traffic-net run --size-priors`: a class-size table from JSON; bad tables fail with one clear
//! line before any output exists.

use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_traffic-net");
const STREET: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/video/street_pole_640x352.mp4"
);
const STREET_CALIB: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/data/street_pole_640x352.calib.json"
);

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// Runs 5 street frames without detections with `priors` as the size table.
fn run_with(priors: &str) -> Result<(std::process::Output, tempfile::TempDir), std::io::Error> {
    let dir = tempfile::tempdir()?;
    let file = dir.path().join("priors.json");
    std::fs::write(&file, priors)?;
    let out = dir.path().join("out");
    let r = Command::new(BIN)
        .args(["run", "--video", STREET, "--calibration", STREET_CALIB])
        .args([
            "--detections",
            "/dev/null",
            "--max-frames",
            "5",
            "--no-video",
            "--quiet",
        ])
        .arg("--size-priors")
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .output()?;
    Ok((r, dir))
}

#[test]
fn a_size_table_is_accepted_and_bad_ones_fail_clearly() -> TestResult {
    let (r, dir) = run_with(
        r#"{"car": {"length_m": 4.9, "width_m": 1.9, "height_m": 1.6}, "Pickup Truck": {"length_m": 5.9, "width_m": 2.1, "height_m": 1.9}}"#,
    )?;
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(dir.path().join("out/tracks.csv").is_file());
    for (priors, mention) in [
        (
            r#"{"spaceship": {"length_m": 9, "width_m": 3, "height_m": 3}}"#,
            "unknown class `spaceship`; the classes are pedestrian",
        ),
        (
            r#"{"car": {"length_m": -4.5, "width_m": 1.8, "height_m": 1.5}}"#,
            "length_m",
        ),
        (r#"{"car": [4.5, 1.8]}"#, "expected {\"car\""),
    ] {
        let (r, dir) = run_with(priors)?;
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success(), "{priors}: {stderr}");
        let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
        assert_eq!(lines.len(), 1, "{stderr}");
        assert!(lines[0].contains(mention), "{mention}: {stderr}");
        assert!(!dir.path().join("out").exists(), "outputs left: {stderr}");
    }
    Ok(())
}
