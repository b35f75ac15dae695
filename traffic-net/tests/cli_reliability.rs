//! The command line under hostile-but-realistic use: frame numbers that jump, absurd boxes,
//! signals from a service manager, two runs into one folder, a umask, a cut-short video or JPEG,
//! a folder re-used. Each test reproduces a defect that was found and fixed.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use traffic_testkit::shared::{STREET_VIDEO as STREET, YOLOX_NANO as MODEL, text};

const BIN: &str = env!("CARGO_BIN_EXE_traffic-net");
const STREET_POINTS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/data/street_pole_640x352.points.json"
);

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn traffic_net(args: &[&str]) -> std::io::Result<Output> {
    Command::new(BIN).args(args).output()
}

/// `track` of a det.txt with `det` as its text, in `dir`, into `dir/out_name`.
fn track(
    dir: &Path,
    det: &str,
    out_name: &str,
) -> Result<(Output, PathBuf), Box<dyn std::error::Error>> {
    let det_path = dir.join("det.txt");
    std::fs::write(&det_path, det)?;
    let out = dir.join(out_name);
    let r = traffic_net(&[
        "track",
        "--det",
        &det_path.to_string_lossy(),
        "--out",
        &out.to_string_lossy(),
    ])?;
    Ok((r, out))
}

fn names_in(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    names.sort();
    names
}

/// Waits for `child` at most `limit`; kills it and fails past that (a hang must not hang CI).
fn wait_at_most(mut child: Child, limit: Duration) -> Result<Output, Box<dyn std::error::Error>> {
    let start = Instant::now();
    while child.try_wait()?.is_none() {
        if start.elapsed() > limit {
            let _ = child.kill();
            return Err(format!("still running after {limit:?}").into());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(child.wait_with_output()?)
}

#[test]
fn track_over_a_jump_to_the_largest_frame_number_finishes() -> TestResult {
    let dir = tempfile::tempdir()?;
    let det = dir.path().join("det.txt");
    std::fs::write(
        &det,
        "1,-1,10,10,20,20,0.9\n4294967295,-1,10,10,20,20,0.9\n",
    )?;
    let out = dir.path().join("res.txt");
    let child = Command::new(BIN)
        .args(["track", "--det"])
        .arg(&det)
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()?;
    // It walked all 4.3 billion frames before (minutes); now it is instant.
    let r = wait_at_most(child, Duration::from_secs(60))?;
    assert!(r.status.success(), "{}", text(&r.stderr));
    assert_eq!(std::fs::read_to_string(&out)?.lines().count(), 1);
    Ok(())
}

#[test]
fn track_refuses_absurd_boxes_naming_the_line() -> TestResult {
    let dir = tempfile::tempdir()?;
    let (r, out) = track(
        dir.path(),
        "1,-1,10,10,20,20,0.9\n2,-1,1e308,10,1e308,20,0.9\n3,-1,10,10,20,20,0.9\n",
        "res.txt",
    )?;
    let stderr = text(&r.stderr);
    // It gave exit 0 and NaN boxes.
    assert!(!r.status.success(), "{stderr}");
    assert!(
        stderr.contains("det.txt:2:") && stderr.contains("1e308"),
        "{stderr}"
    );
    assert!(!out.exists());
    Ok(())
}

#[test]
fn track_into_a_folder_fails_once_and_leaves_nothing() -> TestResult {
    let dir = tempfile::tempdir()?;
    let folder = dir.path().join("folder");
    std::fs::create_dir(&folder)?;
    let (r, _) = track(dir.path(), "1,-1,10,10,20,20,0.9\n", "folder")?;
    let stderr = text(&r.stderr);
    assert!(!r.status.success());
    // The OS error was printed twice: "Is a directory (os error 21): Is a directory (os error 21)".
    assert_eq!(stderr.matches("os error").count(), 1, "{stderr}");
    assert_eq!(names_in(dir.path()), ["det.txt", "folder"]);
    assert!(names_in(&folder).is_empty());
    // The same for a missing input.
    let r = traffic_net(&[
        "eval",
        "--gt",
        "/no/such/gt.txt",
        "--hyp",
        "/no/such/res.txt",
    ])?;
    let stderr = text(&r.stderr);
    assert_eq!(stderr.matches("os error 2").count(), 1, "{stderr}");
    Ok(())
}

#[test]
fn track_leaves_a_users_file_of_the_old_temporary_name_alone() -> TestResult {
    let dir = tempfile::tempdir()?;
    let mine = dir.path().join("res.txt.tmp");
    std::fs::write(&mine, "mine")?;
    let (r, _) = track(dir.path(), "1,-1,10,10,20,20,0.9\n", "res.txt")?;
    assert!(r.status.success(), "{}", text(&r.stderr));
    assert_eq!(std::fs::read_to_string(&mine)?, "mine");
    assert_eq!(names_in(dir.path()), ["det.txt", "res.txt", "res.txt.tmp"]);
    Ok(())
}

#[test]
fn eval_warns_of_an_id_repeated_in_a_frame() -> TestResult {
    let dir = tempfile::tempdir()?;
    let gt = dir.path().join("gt.txt");
    std::fs::write(
        &gt,
        "1,1,10,10,20,20,1\n1,1,100,10,20,20,1\n2,1,10,10,20,20,1\n",
    )?;
    let hyp = dir.path().join("res.txt");
    std::fs::write(&hyp, "1,5,10,10,20,20,1\n2,5,10,10,20,20,1\n")?;
    let r = traffic_net(&[
        "eval",
        "--gt",
        &gt.to_string_lossy(),
        "--hyp",
        &hyp.to_string_lossy(),
    ])?;
    let stderr = text(&r.stderr);
    assert!(r.status.success(), "{stderr}");
    assert!(
        stderr.contains("warning") && stderr.contains("gt.txt") && stderr.contains("frame 1"),
        "{stderr}"
    );
    // A clean file says nothing.
    let r = traffic_net(&[
        "eval",
        "--gt",
        &hyp.to_string_lossy(),
        "--hyp",
        &hyp.to_string_lossy(),
    ])?;
    assert!(text(&r.stderr).is_empty(), "{}", text(&r.stderr));
    Ok(())
}

/// A `run` of the street video with the real detector (slow enough to be signalled mid-run),
/// after its first progress line.
fn run_until_progress(
    out: &Path,
) -> Result<(Child, BufReader<std::process::ChildStderr>), Box<dyn std::error::Error>> {
    let mut child = Command::new(BIN)
        .args([
            "run", "--video", STREET, "--model", MODEL, "--json", "--out",
        ])
        .arg(out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()?;
    let mut stderr = BufReader::new(child.stderr.take().ok_or("no stderr")?);
    let mut line = String::new();
    while stderr.read_line(&mut line)? > 0 && !line.contains("\"progress\"") {
        line.clear();
    }
    assert!(line.contains("\"progress\""), "no progress line: {line}");
    Ok((child, stderr))
}

fn signal(child: &Child, name: &str) -> TestResult {
    let status = Command::new("kill")
        .args([&format!("-{name}"), &child.id().to_string()])
        .status()?;
    assert!(status.success());
    Ok(())
}

fn rest_of(mut stderr: BufReader<std::process::ChildStderr>) -> String {
    let mut rest = String::new();
    let _ = std::io::Read::read_to_string(&mut stderr, &mut rest);
    rest
}

#[cfg(unix)]
#[test]
fn sigterm_finishes_the_outputs_and_exits_130() -> TestResult {
    use std::os::unix::process::ExitStatusExt;
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("out");
    let (child, stderr) = run_until_progress(&out)?;
    // What systemd, Docker and Kubernetes send: it killed the run (143), no outputs, five
    // partial files.
    signal(&child, "TERM")?;
    let rest = rest_of(stderr);
    let r = wait_at_most(child, Duration::from_secs(120))?;
    assert_eq!(r.status.signal(), None, "killed by a signal: {rest}");
    assert_eq!(r.status.code(), Some(130), "{rest}");
    let summary: serde_json::Value = serde_json::from_slice(&r.stdout)?;
    assert_eq!(summary["summary"]["interrupted"], true, "{summary}");
    let names = names_in(&out);
    for name in [
        "annotated.mp4",
        "tracks.csv",
        "mot.txt",
        "events.jsonl",
        "report.html",
    ] {
        assert!(names.iter().any(|n| n == name), "{name} missing: {names:?}");
    }
    assert!(!names.iter().any(|n| n.ends_with(".partial")), "{names:?}");
    Ok(())
}

#[cfg(unix)]
#[test]
fn a_second_ctrl_c_aborts_at_once_and_leaves_no_partial_files() -> TestResult {
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("out");
    let (child, stderr) = run_until_progress(&out)?;
    signal(&child, "INT")?;
    signal(&child, "INT")?;
    let rest = rest_of(stderr);
    let r = wait_at_most(child, Duration::from_secs(60))?;
    assert_eq!(r.status.code(), Some(130), "{rest}");
    // It printed a spurious detector error and left partial files in 2 of 3 tries.
    assert!(!rest.contains("error"), "{rest}");
    let names = names_in(&out);
    assert!(!names.iter().any(|n| n.ends_with(".partial")), "{names:?}");
    Ok(())
}

#[test]
fn a_second_run_into_a_folder_in_use_is_refused() -> TestResult {
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("out");
    let (first, stderr) = run_until_progress(&out)?;
    let second = traffic_net(&[
        "run",
        "--video",
        STREET,
        "--detections",
        "/dev/null",
        "--max-frames",
        "5",
        "--out",
        &out.to_string_lossy(),
    ])?;
    let message = text(&second.stderr);
    signal(&first, "INT")?;
    let rest = rest_of(stderr);
    let r = wait_at_most(first, Duration::from_secs(120))?;
    assert!(!second.status.success(), "{message}");
    assert!(
        message.contains("in use by another traffic-net run"),
        "{message}"
    );
    // The first run's outputs are whole: its video is readable to the last frame processed.
    assert_eq!(r.status.code(), Some(130), "{rest}");
    let summary: serde_json::Value = serde_json::from_slice(&r.stdout)?;
    let frames = summary["summary"]["frames"].as_u64().ok_or("no frames")?;
    let probe = traffic_net::video::probe(&out.join("annotated.mp4").to_string_lossy())?;
    assert_eq!(probe.frame_count, Some(frames));
    Ok(())
}

/// A short `run` without a model into `out`, under `umask` when given.
fn quick_run(out: &Path, extra: &[&str], umask: Option<&str>) -> std::io::Result<Output> {
    let mut args: Vec<String> = [
        BIN,
        "run",
        "--video",
        STREET,
        "--detections",
        "/dev/null",
        "--max-frames",
        "12",
        "--quiet",
        "--out",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    args.push(out.to_string_lossy().into_owned());
    args.extend(extra.iter().map(|s| s.to_string()));
    match umask {
        Some(mask) => Command::new("sh")
            .arg("-c")
            .arg(format!("umask {mask} && exec \"$@\""))
            .arg("sh")
            .args(&args)
            .output(),
        None => Command::new(&args[0]).args(&args[1..]).output(),
    }
}

#[cfg(unix)]
#[test]
fn outputs_get_the_mode_the_umask_gives() -> TestResult {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir()?;
    let satellite = dir.path().join("satellite.png");
    image::RgbImage::from_pixel(300, 500, image::Rgb([60, 60, 60])).save(&satellite)?;
    for (mask, mode) in [("022", 0o644), ("027", 0o640)] {
        let out = dir.path().join(format!("run{mask}"));
        let r = quick_run(&out, &[], Some(mask))?;
        assert!(r.status.success(), "{}", text(&r.stderr));
        let names = names_in(&out);
        assert!(names.iter().any(|n| n == "annotated.mp4"), "{names:?}");
        for name in names.iter().filter(|n| !n.starts_with('.')) {
            let m = std::fs::metadata(out.join(name))?.permissions().mode() & 0o777;
            assert_eq!(m, mode, "{name} under umask {mask}: {m:o}");
        }
        // The calibration and its overlay too (the overlay PNG was 0600).
        let calib = dir.path().join(format!("calib{mask}.json"));
        let overlay = dir.path().join(format!("overlay{mask}.png"));
        let r = Command::new("sh")
            .arg("-c")
            .arg(format!("umask {mask} && exec \"$@\""))
            .arg("sh")
            .args([BIN, "calibrate", "--satellite"])
            .arg(&satellite)
            .args([
                "--video",
                STREET,
                "--background-frames",
                "1",
                "--points",
                STREET_POINTS,
            ])
            .arg("--out")
            .arg(&calib)
            .arg("--overlay")
            .arg(&overlay)
            .output()?;
        assert!(r.status.success(), "{}", text(&r.stderr));
        for path in [&calib, &overlay] {
            let m = std::fs::metadata(path)?.permissions().mode() & 0o777;
            assert_eq!(m, mode, "{} under umask {mask}: {m:o}", path.display());
        }
    }
    Ok(())
}

#[test]
fn a_rerun_removes_what_the_earlier_run_wrote_and_this_one_does_not() -> TestResult {
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("out");
    std::fs::create_dir(&out)?;
    std::fs::write(out.join("notes.txt"), "the user's")?;
    let r = quick_run(&out, &[], None)?;
    assert!(r.status.success(), "{}", text(&r.stderr));
    assert!(out.join("annotated.mp4").is_file());
    // Without videos the old annotated.mp4 stayed beside the new files, without a word.
    let r = quick_run(&out, &["--no-video"], None)?;
    let stdout = text(&r.stdout);
    assert!(r.status.success(), "{}", text(&r.stderr));
    assert!(!out.join("annotated.mp4").exists(), "{:?}", names_in(&out));
    assert!(
        stdout.contains("removed") && stdout.contains("annotated.mp4"),
        "{stdout}"
    );
    assert_eq!(
        std::fs::read_to_string(out.join("notes.txt"))?,
        "the user's"
    );
    assert!(out.join("tracks.csv").is_file() && out.join("report.html").is_file());
    Ok(())
}

/// The street video rewritten with its index first, then cut to 40 % of its bytes: ffmpeg
/// decodes the first ~340 of its 905 frames and stops without an error.
fn truncated_video(dir: &Path) -> Result<PathBuf, Box<dyn std::error::Error>> {
    let whole = dir.join("faststart.mp4");
    let r = Command::new("ffmpeg")
        .args([
            "-v",
            "error",
            "-y",
            "-i",
            STREET,
            "-c",
            "copy",
            "-movflags",
            "+faststart",
        ])
        .arg(&whole)
        .output()?;
    assert!(r.status.success(), "{}", text(&r.stderr));
    let bytes = std::fs::read(&whole)?;
    let cut = dir.join("truncated.mp4");
    std::fs::write(&cut, &bytes[..bytes.len() * 4 / 10])?;
    Ok(cut)
}

#[test]
fn a_video_cut_short_is_said_on_stderr_and_in_the_report() -> TestResult {
    let dir = tempfile::tempdir()?;
    let video = truncated_video(dir.path())?;
    let out = dir.path().join("out");
    let r = traffic_net(&[
        "run",
        "--video",
        &video.to_string_lossy(),
        "--detections",
        "/dev/null",
        "--no-video",
        "--quiet",
        "--out",
        &out.to_string_lossy(),
    ])?;
    let stderr = text(&r.stderr);
    assert!(r.status.success(), "{stderr}");
    assert!(
        stderr.contains("warning") && stderr.contains("of the 905 frames"),
        "{stderr}"
    );
    let report = std::fs::read_to_string(out.join("report.html"))?;
    assert!(
        report.contains("the input ended early"),
        "no note in the report"
    );
    // The whole video says nothing.
    let r = quick_run(&dir.path().join("whole"), &["--no-video"], None)?;
    assert!(!text(&r.stderr).contains("warning"), "{}", text(&r.stderr));
    Ok(())
}

#[test]
fn detect_warns_of_a_jpeg_cut_short() -> TestResult {
    let dir = tempfile::tempdir()?;
    let whole = dir.path().join("frame.jpg");
    let r = Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-i", STREET, "-frames:v", "1"])
        .arg(&whole)
        .output()?;
    assert!(r.status.success(), "{}", text(&r.stderr));
    let bytes = std::fs::read(&whole)?;
    let cut = dir.path().join("cut.jpg");
    std::fs::write(&cut, &bytes[..bytes.len() / 2])?;
    let r = traffic_net(&[
        "detect",
        "--model",
        MODEL,
        &whole.to_string_lossy(),
        &cut.to_string_lossy(),
    ])?;
    let stderr = text(&r.stderr);
    assert!(r.status.success(), "{stderr}");
    let warnings: Vec<&str> = stderr.lines().filter(|l| l.contains("warning")).collect();
    assert_eq!(warnings.len(), 1, "{stderr}");
    assert!(
        warnings[0].contains("cut.jpg") && warnings[0].contains("truncated"),
        "{stderr}"
    );
    // An unreadable image in a batch is skipped and counted; the others are still detected.
    let broken = dir.path().join("broken.jpg");
    std::fs::write(&broken, b"not an image")?;
    let r = traffic_net(&[
        "detect",
        "--model",
        MODEL,
        &whole.to_string_lossy(),
        &broken.to_string_lossy(),
        &cut.to_string_lossy(),
    ])?;
    let (stdout, stderr) = (text(&r.stdout), text(&r.stderr));
    assert_eq!(r.status.code(), Some(1), "{stderr}");
    assert!(
        stdout.contains("frame.jpg") && stdout.contains("cut.jpg"),
        "{stdout}"
    );
    assert!(
        stderr.contains("broken.jpg") && stderr.contains("1 of 3 images"),
        "{stderr}"
    );
    Ok(())
}

/// CRC-32 of PNG chunks (bitwise; the test writes one chunk).
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

#[test]
fn an_image_too_large_to_decode_is_refused_with_its_size() -> TestResult {
    let dir = tempfile::tempdir()?;
    // A PNG header saying 20000×20000 RGB: the size is all a reader looks at first.
    let mut ihdr = b"IHDR".to_vec();
    ihdr.extend(20000u32.to_be_bytes());
    ihdr.extend(20000u32.to_be_bytes());
    ihdr.extend([8, 2, 0, 0, 0]);
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    png.extend(13u32.to_be_bytes());
    png.extend(&ihdr);
    png.extend(crc32(&ihdr).to_be_bytes());
    for chunk in [&b"IDAT"[..], &b"IEND"[..]] {
        png.extend(0u32.to_be_bytes());
        png.extend(chunk);
        png.extend(crc32(chunk).to_be_bytes());
    }
    let huge = dir.path().join("huge.png");
    std::fs::write(&huge, &png)?;
    let r = traffic_net(&["detect", "--model", MODEL, &huge.to_string_lossy()])?;
    let stderr = text(&r.stderr);
    assert!(!r.status.success());
    // It said just "Memory limit exceeded".
    assert!(
        stderr.contains("huge.png") && stderr.contains("20000×20000") && stderr.contains("MiB"),
        "{stderr}"
    );
    // The same as a road mask of `run`, named as such, before the output folder is touched.
    let out = dir.path().join("out");
    let calibration = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/street_pole_640x352.calib.json"
    );
    let r = quick_run(
        &out,
        &[
            "--calibration",
            calibration,
            "--road-mask",
            &huge.to_string_lossy(),
        ],
        None,
    )?;
    let stderr = text(&r.stderr);
    assert!(
        !r.status.success() && stderr.contains("road mask") && stderr.contains("20000×20000"),
        "{stderr}"
    );
    assert!(!out.exists());
    Ok(())
}

/// A points file for the street view against a 300×500 satellite frame.
fn calibrate_with(points: &serde_json::Value) -> Result<Output, Box<dyn std::error::Error>> {
    let dir = tempfile::tempdir()?;
    let satellite = dir.path().join("satellite.png");
    image::RgbImage::from_pixel(300, 500, image::Rgb([60, 60, 60])).save(&satellite)?;
    let file = dir.path().join("points.json");
    std::fs::write(&file, points.to_string())?;
    Ok(traffic_net(&[
        "calibrate",
        "--satellite",
        &satellite.to_string_lossy(),
        "--video",
        STREET,
        "--background-frames",
        "1",
        "--points",
        &file.to_string_lossy(),
        "--out",
        &dir.path().join("calib.json").to_string_lossy(),
    ])?)
}

#[test]
fn points_file_mistakes_are_refused_by_value() -> TestResult {
    let street: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(STREET_POINTS)?)?;
    let pairs = street["pairs"].as_array().ok_or("no pairs")?.clone();
    // Square ground pixels on the 300×500 frame: 0.001° of longitude over 300 px is 0.26 m a
    // pixel at 45.5° N, so 500 px span 0.0011713° of latitude.
    let (tl, br) = ([45.500_585_6, -73.6005], [45.499_414_4, -73.5995]);
    // The street pairs' satellite pixels as (lat, lon) under those bounds; `lon_shift` moves
    // every longitude.
    let lat_lon = |tl: [f64; 2], br: [f64; 2], lon_shift: f64| {
        let (good_tl, good_br) = ([45.500_585_6, -73.6005], [45.499_414_4, -73.5995]);
        serde_json::json!({
            "satellite_bounds": {"top_left": tl, "bottom_right": br},
            "pairs": pairs.iter().map(|p| {
                let x = p["satellite"][0].as_f64().unwrap_or(0.0);
                let y = p["satellite"][1].as_f64().unwrap_or(0.0);
                serde_json::json!({
                    "camera": p["camera"],
                    "lat_lon": [
                        good_tl[0] + (good_br[0] - good_tl[0]) * y / 500.0,
                        good_tl[1] + (good_br[1] - good_tl[1]) * x / 300.0 + lon_shift,
                    ],
                })
            }).collect::<Vec<_>>(),
        })
    };
    let good = calibrate_with(&lat_lon(tl, br, 0.0))?;
    assert!(good.status.success(), "{}", text(&good.stderr));
    // Swapped corners calibrated (exit 0) to a mirrored homography.
    let swapped = calibrate_with(&lat_lon(br, tl, 0.0))?;
    let e = text(&swapped.stderr);
    assert!(!swapped.status.success() && e.contains("north-west"), "{e}");
    // Longitude 201.5 was accepted and reported later as "homography is singular".
    let lon = calibrate_with(&lat_lon(tl, br, 275.1))?;
    let e = text(&lon.stderr);
    assert!(
        !lon.status.success() && e.contains("longitude 201.") && e.contains("outside −180…180"),
        "{e}"
    );
    // A camera point at x = 5278 in the 640-wide view was fitted without a word.
    let mut far =
        serde_json::from_str::<serde_json::Value>(&std::fs::read_to_string(STREET_POINTS)?)?;
    far["pairs"][2]["camera"] = serde_json::json!([5278, 170]);
    let r = calibrate_with(&far)?;
    let e = text(&r.stderr);
    assert!(
        !r.status.success() && e.contains("pair 3") && e.contains("outside the 640×352"),
        "{e}"
    );
    Ok(())
}

#[cfg(unix)]
#[test]
fn a_file_size_limit_mid_run_fails_clearly_and_leaves_no_partial_files() -> TestResult {
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("out");
    // 300 kB: the tables fit, the annotated video of the whole clip does not. Without care the
    // process died of SIGXFSZ with its partial files left.
    let r = Command::new("sh")
        .arg("-c")
        .arg("ulimit -f 300 && exec \"$@\"")
        .arg("sh")
        .args([
            BIN,
            "run",
            "--video",
            STREET,
            "--detections",
            "/dev/null",
            "--quiet",
            "--out",
        ])
        .arg(&out)
        .output()?;
    let stderr = text(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("annotated.mp4") || stderr.contains("video"),
        "{stderr}"
    );
    assert!(stderr.to_lowercase().contains("too large"), "{stderr}");
    let names = names_in(&out);
    assert!(
        !names.iter().any(|n| n.ends_with(".partial")),
        "partial files left: {names:?}"
    );
    // Nothing half-written under a final name: what is there is whole (here: nothing).
    assert!(!names.iter().any(|n| n == "annotated.mp4"), "{names:?}");
    Ok(())
}

#[test]
fn absurd_video_options_are_refused_in_plain_numbers() -> TestResult {
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("out");
    // --start 1e300 reached ffmpeg and came back as a 300-digit number in the message.
    for (flag, value, says) in [
        ("--start", "1e300", "from 0 to"),
        ("--fps", "1e9", "beyond any camera"),
    ] {
        let r = quick_run(&out, &[flag, value], None)?;
        let stderr = text(&r.stderr);
        assert_eq!(r.status.code(), Some(1), "{stderr}");
        assert!(stderr.contains(says) && stderr.len() < 200, "{stderr}");
    }
    assert!(!out.exists());
    // An --out below a file: the OS error once.
    let r = quick_run(Path::new("/dev/null/x"), &[], None)?;
    assert_eq!(
        text(&r.stderr).matches("os error 20").count(),
        1,
        "{}",
        text(&r.stderr)
    );
    Ok(())
}

#[cfg(unix)]
#[test]
fn ctrl_c_during_track_writes_nothing_and_exits_130() -> TestResult {
    use std::os::unix::process::ExitStatusExt;
    let dir = tempfile::tempdir()?;
    // Long enough to be still reading or tracking when the signal comes (~3 s in the dev
    // profile uninterrupted): 120 000 frames of 8 walkers.
    let mut det = String::new();
    for f in 1..=120_000u32 {
        for k in 0..8u32 {
            let x = 50 * k + f % 40;
            det.push_str(&format!("{f},-1,{x},100,20,50,0.9\n"));
        }
    }
    let det_path = dir.path().join("det.txt");
    std::fs::write(&det_path, det)?;
    let out = dir.path().join("res.txt");
    let child = Command::new(BIN)
        .args(["track", "--det"])
        .arg(&det_path)
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()?;
    // The handler is installed before the file is read; give the process time to start.
    std::thread::sleep(Duration::from_millis(300));
    signal(&child, "INT")?;
    let r = wait_at_most(child, Duration::from_secs(120))?;
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.signal(), None, "killed by the signal: {err}");
    assert_eq!(r.status.code(), Some(130), "{err}");
    assert!(err.contains("interrupted: nothing written"), "{err}");
    // No result, and no hidden temporary file beside it.
    assert_eq!(names_in(dir.path()), vec!["det.txt".to_string()]);
    Ok(())
}
