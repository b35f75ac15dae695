//! `traffic-net serve` on a simulated scene (no model): the API and its message schema, the
//! MJPEG streams, the token rule, a stalled client, a graceful stop, and the page in a real
//! browser (headless Chromium, skipped with a message only where it is not installed).

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_traffic-net");

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// Camera size of the scene in these tests: small, so a loaded CI machine keeps up.
const WIDTH: u32 = 320;
const HEIGHT: u32 = 180;

/// A running `serve` on a free loopback port; killed when dropped.
struct Serve {
    child: Option<Child>,
    addr: SocketAddr,
    /// Standard error after the address line.
    stderr: Receiver<String>,
}

impl Serve {
    fn start(extra: &[&str]) -> Result<Self, Box<dyn std::error::Error>> {
        let size = format!("{WIDTH}x{HEIGHT}");
        let mut args = vec![
            "serve",
            "--demo-scene",
            "urban-straight",
            "--demo-size",
            &size,
        ];
        if !extra.contains(&"--listen") {
            args.extend(["--listen", "127.0.0.1:0"]);
        }
        args.extend(extra);
        let mut child = Command::new(BIN)
            .args(&args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()?;
        let stderr = child.stderr.take().ok_or("no stderr")?;
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let deadline = Instant::now() + Duration::from_secs(120);
        let mut seen = String::new();
        while Instant::now() < deadline {
            match rx.recv_timeout(Duration::from_millis(200)) {
                Ok(line) => {
                    if let Some(rest) = line.split("listening on http://").nth(1) {
                        let addr: SocketAddr = rest.trim_end_matches('/').parse()?;
                        return Ok(Self {
                            child: Some(child),
                            addr,
                            stderr: rx,
                        });
                    }
                    seen.push_str(&line);
                    seen.push('\n');
                }
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                    if let Some(status) = child.try_wait()? {
                        return Err(format!("serve exited with {status}: {seen}").into());
                    }
                }
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
            }
        }
        let _ = child.kill();
        Err(format!("serve printed no address: {seen}").into())
    }

    fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    fn status(&self) -> Result<serde_json::Value, Box<dyn std::error::Error>> {
        json(self.addr, "/api/status", &[])
    }
}

impl Drop for Serve {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// A plain HTTP/1.1 GET: (status, headers, body).
fn get(
    addr: SocketAddr,
    path: &str,
    headers: &[&str],
) -> Result<(u16, String, Vec<u8>), Box<dyn std::error::Error>> {
    let mut s = TcpStream::connect(addr)?;
    s.set_read_timeout(Some(Duration::from_secs(30)))?;
    let mut request = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
    for h in headers {
        request.push_str(h);
        request.push_str("\r\n");
    }
    request.push_str("\r\n");
    s.write_all(request.as_bytes())?;
    let mut raw = Vec::new();
    s.read_to_end(&mut raw)?;
    let split = find(&raw, b"\r\n\r\n").ok_or("no end of headers")?;
    let head = String::from_utf8_lossy(&raw[..split]).to_string();
    let status: u16 = head.split_whitespace().nth(1).ok_or("no status")?.parse()?;
    let mut body = raw[split + 4..].to_vec();
    if head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        body = dechunk(&body)?;
    }
    Ok((status, head, body))
}

fn json(
    addr: SocketAddr,
    path: &str,
    headers: &[&str],
) -> Result<serde_json::Value, Box<dyn std::error::Error>> {
    let (status, _, body) = get(addr, path, headers)?;
    assert_eq!(status, 200, "{path}: {}", String::from_utf8_lossy(&body));
    Ok(serde_json::from_slice(&body)?)
}

fn find(haystack: &[u8], needle: &[u8]) -> Option<usize> {
    haystack.windows(needle.len()).position(|w| w == needle)
}

fn dechunk(mut body: &[u8]) -> Result<Vec<u8>, Box<dyn std::error::Error>> {
    let mut out = Vec::new();
    loop {
        let line_end = find(body, b"\r\n").ok_or("bad chunk")?;
        let size = usize::from_str_radix(std::str::from_utf8(&body[..line_end])?.trim(), 16)?;
        if size == 0 {
            return Ok(out);
        }
        let start = line_end + 2;
        out.extend_from_slice(&body[start..start + size]);
        body = &body[start + size + 2..];
    }
}

/// Opens a stream and returns the socket after the response headers, with what came after
/// them (raw: chunked transfer encoding, so the caller looks for its own markers).
fn open_stream(
    addr: SocketAddr,
    path: &str,
) -> Result<(TcpStream, Vec<u8>, String), Box<dyn std::error::Error>> {
    let mut s = TcpStream::connect(addr)?;
    s.set_read_timeout(Some(Duration::from_secs(30)))?;
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\n\r\n").as_bytes())?;
    let mut raw = Vec::new();
    let mut buf = [0u8; 8192];
    while find(&raw, b"\r\n\r\n").is_none() {
        let n = s.read(&mut buf)?;
        if n == 0 {
            return Err("stream closed before its headers".into());
        }
        raw.extend_from_slice(&buf[..n]);
    }
    let split = find(&raw, b"\r\n\r\n").ok_or("no headers")?;
    let head = String::from_utf8_lossy(&raw[..split]).to_string();
    Ok((s, raw[split + 4..].to_vec(), head))
}

/// Reads from a chunked stream until `done` says the de-chunked bytes are enough.
fn read_until(
    s: &mut TcpStream,
    mut raw: Vec<u8>,
    limit: Duration,
    done: impl Fn(&[u8]) -> bool,
) -> Result<Vec<u8>, Box<dyn std::error::Error>> {
    let deadline = Instant::now() + limit;
    let mut buf = vec![0u8; 64 * 1024];
    loop {
        let data = dechunk_partial(&raw);
        if done(&data) {
            return Ok(data);
        }
        if Instant::now() > deadline {
            return Err(format!("stream: not enough after {limit:?}").into());
        }
        let n = s.read(&mut buf)?;
        if n == 0 {
            return Err("stream closed".into());
        }
        raw.extend_from_slice(&buf[..n]);
    }
}

/// The complete chunks of a chunked body so far.
fn dechunk_partial(mut body: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    while let Some(line_end) = find(body, b"\r\n") {
        let Some(size) = std::str::from_utf8(&body[..line_end])
            .ok()
            .and_then(|t| usize::from_str_radix(t.trim(), 16).ok())
        else {
            break;
        };
        let start = line_end + 2;
        if size == 0 || body.len() < start + size + 2 {
            break;
        }
        out.extend_from_slice(&body[start..start + size]);
        body = &body[start + size + 2..];
    }
    out
}

/// The JPEG parts of a multipart body: each `Content-Length` and the bytes after its headers.
fn jpeg_parts(data: &[u8]) -> Vec<&[u8]> {
    let mut parts = Vec::new();
    let mut rest = data;
    while let Some(at) = find(rest, b"Content-Length: ") {
        let after = &rest[at + 16..];
        let Some(eol) = find(after, b"\r\n") else {
            break;
        };
        let Some(len) = std::str::from_utf8(&after[..eol])
            .ok()
            .and_then(|t| t.trim().parse::<usize>().ok())
        else {
            break;
        };
        let Some(start) = find(after, b"\r\n\r\n").map(|p| p + 4) else {
            break;
        };
        if after.len() < start + len {
            break;
        }
        parts.push(&after[start..start + len]);
        rest = &after[start + len..];
    }
    parts
}

/// The server-sent events in `data`: (event name, JSON).
fn sse_messages(data: &[u8]) -> Vec<(String, serde_json::Value)> {
    let text = String::from_utf8_lossy(data);
    text.split("\n\n")
        .filter_map(|block| {
            let name = block.lines().find_map(|l| l.strip_prefix("event: "))?;
            let body = block.lines().find_map(|l| l.strip_prefix("data: "))?;
            Some((name.to_string(), serde_json::from_str(body).ok()?))
        })
        .collect()
}

fn wait_for(
    what: &str,
    limit: Duration,
    mut check: impl FnMut() -> Result<bool, Box<dyn std::error::Error>>,
) -> TestResult {
    let deadline = Instant::now() + limit;
    while Instant::now() < deadline {
        if check()? {
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(250));
    }
    Err(format!("{what}: not within {limit:?}").into())
}

#[test]
fn the_api_describes_the_scene_as_it_moves() -> TestResult {
    let serve = Serve::start(&[])?;
    let first = serve.status()?;
    assert_eq!(first["version"], 1);
    assert_eq!(first["device"], "simulated");
    assert_eq!(first["state"], "running");
    assert_eq!(first["camera_size"], serde_json::json!([WIDTH, HEIGHT]));
    assert_eq!(first["counting"], "lines");
    assert!(first["metres_per_pixel"].as_f64().is_some_and(|m| m > 0.0));
    let frames0 = first["frames"].as_u64().ok_or("frames")?;
    wait_for("frames advancing", Duration::from_secs(30), || {
        Ok(serve.status()?["frames"].as_u64().unwrap_or(0) > frames0 + 10)
    })?;

    // Server-sent events: frame messages of the documented schema, frame numbers rising,
    // road users in metres.
    let (mut s, rest, head) = open_stream(serve.addr, "/api/events")?;
    assert!(head.contains("text/event-stream"), "{head}");
    let data = read_until(&mut s, rest, Duration::from_secs(60), |d| {
        sse_messages(d)
            .iter()
            .filter(|(name, m)| {
                name == "frame"
                    && m["road_users"]
                        .as_array()
                        .is_some_and(|r| r.iter().any(|u| u["position_m"].is_array()))
            })
            .count()
            >= 5
    })?;
    let frames: Vec<serde_json::Value> = sse_messages(&data)
        .into_iter()
        .filter(|(name, _)| name == "frame")
        .map(|(_, m)| m)
        .collect();
    let numbers: Vec<u64> = frames.iter().filter_map(|m| m["frame"].as_u64()).collect();
    assert_eq!(numbers.len(), frames.len());
    assert!(numbers.windows(2).all(|w| w[1] > w[0]), "{numbers:?}");
    for m in &frames {
        assert_eq!(m["version"], 1, "{m}");
        assert_eq!(m["type"], "frame", "{m}");
        assert!(m["time_s"].is_number(), "{m}");
    }
    let user = frames
        .iter()
        .flat_map(|m| m["road_users"].as_array().cloned().unwrap_or_default())
        .find(|u| u["position_m"].is_array())
        .ok_or("no road user with a position")?;
    assert!(user["id"].is_u64(), "{user}");
    assert!(user["class"].is_string(), "{user}");
    assert_eq!(
        user["camera_px"].as_array().map(Vec::len),
        Some(2),
        "{user}"
    );
    assert_eq!(user["bbox_px"].as_array().map(Vec::len), Some(4), "{user}");
    assert!(user["states"].is_array(), "{user}");
    assert!(user["wgs84"].is_null(), "not georeferenced: {user}");
    drop(s);

    // Counts: the scene's lines are counted as road users pass them.
    wait_for("a crossing counted", Duration::from_secs(90), || {
        let c = json(serve.addr, "/api/counts", &[])?;
        assert_eq!(c["version"], 1);
        assert_eq!(c["counting"], "lines");
        Ok(c["lines"].as_array().is_some_and(|l| !l.is_empty()))
    })?;
    let counts = json(serve.addr, "/api/counts", &[])?;
    let row = &counts["lines"][0];
    assert!(
        row["line"].is_string() && row["direction"].is_string(),
        "{row}"
    );
    assert!(row["count"].as_u64().is_some_and(|n| n > 0), "{row}");
    assert!(counts["classes"].as_object().is_some_and(|c| !c.is_empty()));

    // Metrics in the Prometheus text format.
    let (status, head, body) = get(serve.addr, "/metrics", &[])?;
    assert_eq!(status, 200);
    assert!(head.contains("text/plain; version=0.0.4"), "{head}");
    let text = String::from_utf8(body)?;
    let frames_total: f64 = text
        .lines()
        .find_map(|l| l.strip_prefix("traffic_net_frames_total "))
        .ok_or("no frames_total")?
        .parse()?;
    assert!(frames_total > 10.0, "{text}");
    for name in [
        "traffic_net_fps ",
        "traffic_net_detector_seconds_total ",
        "traffic_net_queue_depth{queue=\"events\"}",
        "traffic_net_reconnects_total ",
        "traffic_net_crossings_total ",
        "traffic_net_dropped_frames_total ",
    ] {
        assert!(text.contains(name), "{name} missing: {text}");
    }

    // A heat map of the run so far, on the satellite image; an unknown layer is 404.
    let (status, _, png) = get(serve.addr, "/api/heatmap/moving_vehicles.png", &[])?;
    assert_eq!(status, 200);
    let heat = image::load_from_memory(&png)?;
    let sat = &first["satellite_size"];
    assert_eq!(
        [u64::from(heat.width()), u64::from(heat.height())],
        [sat[0].as_u64().ok_or("w")?, sat[1].as_u64().ok_or("h")?]
    );
    assert_eq!(get(serve.addr, "/api/heatmap/nothing.png", &[])?.0, 404);
    assert_eq!(get(serve.addr, "/../../etc/passwd", &[])?.0, 404);

    // The page and its script and style come from the binary and load nothing from elsewhere.
    for path in ["/", "/app.js", "/style.css"] {
        let (status, head, body) = get(serve.addr, path, &[])?;
        assert_eq!(status, 200, "{path}");
        assert!(head.contains("content-security-policy"), "{head}");
        let text = String::from_utf8(body)?;
        assert!(
            !text.contains("http://") && !text.contains("https://"),
            "{path}"
        );
    }
    Ok(())
}

#[test]
fn the_streams_are_jpegs_of_the_right_size() -> TestResult {
    let serve = Serve::start(&[])?;
    let status = serve.status()?;
    for (path, size) in [
        ("/stream.mjpg", [WIDTH, HEIGHT]),
        (
            "/bev.mjpg",
            [0, 1].map(|k| {
                (status["satellite_size"][k].as_f64().unwrap_or(0.0)
                    * status["map_scale"].as_f64().unwrap_or(0.0))
                .round() as u32
            }),
        ),
    ] {
        let (mut s, rest, head) = open_stream(serve.addr, path)?;
        assert!(
            head.contains("multipart/x-mixed-replace; boundary=frame"),
            "{head}"
        );
        let data = read_until(&mut s, rest, Duration::from_secs(60), |d| {
            jpeg_parts(d).len() >= 2
        })?;
        let parts = jpeg_parts(&data);
        assert!(data.starts_with(b"--frame\r\nContent-Type: image/jpeg\r\n"));
        for part in parts {
            let jpeg = image::load_from_memory_with_format(part, image::ImageFormat::Jpeg)?;
            assert_eq!([jpeg.width(), jpeg.height()], size, "{path}");
        }
    }
    Ok(())
}

#[test]
fn a_network_address_needs_the_token_on_every_request() -> TestResult {
    // Without a token it does not start.
    let r = Command::new(BIN)
        .args([
            "serve",
            "--demo-scene",
            "urban-straight",
            "--listen",
            "0.0.0.0:0",
        ])
        .output()?;
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("--token"), "{err}");

    let token = "s3cret-token-0123456789";
    let serve = Serve::start(&["--listen", "0.0.0.0:0", "--token", token])?;
    let addr = SocketAddr::from(([127, 0, 0, 1], serve.addr.port()));
    for path in [
        "/",
        "/api/status",
        "/stream.mjpg",
        "/api/events",
        "/metrics",
    ] {
        assert_eq!(get(addr, path, &[])?.0, 401, "{path} without a token");
        assert_eq!(
            get(
                addr,
                path,
                &["Authorization: Bearer s3cret-token-0123456780"]
            )?
            .0,
            401,
            "{path} with a wrong token"
        );
        let wrong = format!("{path}?token=s3cret-token-012345678");
        assert_eq!(get(addr, &wrong, &[])?.0, 401, "{wrong}");
    }
    let bearer = format!("Authorization: Bearer {token}");
    let status = json(addr, "/api/status", &[&bearer])?;
    assert_eq!(status["version"], 1);
    let (code, _, _) = get(addr, &format!("/api/counts?token={token}"), &[])?;
    assert_eq!(code, 200);
    // The browser's form for <img> and EventSource.
    let (mut s, rest, head) = open_stream(addr, &format!("/stream.mjpg?token={token}"))?;
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    let data = read_until(&mut s, rest, Duration::from_secs(60), |d| {
        !jpeg_parts(d).is_empty()
    })?;
    assert!(!jpeg_parts(&data).is_empty());
    // Nothing the server says names the token.
    let page = get(addr, &format!("/?token={token}"), &[])?.2;
    assert!(!String::from_utf8(page)?.contains(token));
    Ok(())
}

#[test]
fn connections_beyond_max_clients_get_503_and_slow_heads_are_cut() -> TestResult {
    let serve = Serve::start(&["--max-clients", "3", "--header-timeout", "1"])?;
    let mut streams = Vec::new();
    for path in ["/stream.mjpg", "/api/events", "/bev.mjpg"] {
        let (s, _, head) = open_stream(serve.addr, path)?;
        assert!(head.starts_with("HTTP/1.1 200"), "{path}: {head}");
        streams.push(s);
    }
    // A fourth is refused at once, with an answer that says why.
    let (code, head, body) = get(serve.addr, "/api/status", &[])?;
    assert_eq!(code, 503, "{head}");
    assert!(String::from_utf8_lossy(&body).contains("too many clients"));
    // A place is free again once a client leaves.
    drop(streams.pop());
    wait_for(
        "a place after a client left",
        Duration::from_secs(10),
        || Ok(get(serve.addr, "/api/status", &[])?.0 == 200),
    )?;
    drop(streams);

    // Three connections that send their headers a byte now and then (slowloris) hold the
    // places only until the header timeout.
    let t0 = Instant::now();
    let mut slow = Vec::new();
    for _ in 0..3 {
        let mut s = TcpStream::connect(serve.addr)?;
        s.write_all(b"GET /api/status HTTP/1.1\r\nHost: x\r\n")?;
        slow.push(s);
    }
    for s in &mut slow {
        s.set_read_timeout(Some(Duration::from_millis(200)))?;
    }
    let mut cut = vec![false; slow.len()];
    while cut.contains(&false) && t0.elapsed() < Duration::from_secs(8) {
        for (s, cut) in slow.iter_mut().zip(&mut cut) {
            // A header line every 200 ms: bytes keep coming, the head never ends.
            let alive = !*cut
                && s.write_all(b"X-Slow: 1\r\n").is_ok()
                && matches!(s.read(&mut [0u8; 64]),
                    Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut));
            *cut = !alive;
        }
    }
    let cut = cut.iter().filter(|c| **c).count();
    assert_eq!(
        cut,
        slow.len(),
        "slow heads still open after {:?}",
        t0.elapsed()
    );
    assert!(
        t0.elapsed() >= Duration::from_millis(800),
        "cut before the timeout"
    );
    assert_eq!(get(serve.addr, "/api/status", &[])?.0, 200);

    // Request heads are bounded.
    let big = format!("X-Big: {}", "a".repeat(32 * 1024));
    let (code, _, _) = get(serve.addr, "/api/status", &[&big])?;
    assert_eq!(code, 431);
    Ok(())
}

#[test]
fn fifty_clients_are_served_by_default() -> TestResult {
    let serve = Serve::start(&[])?;
    let mut streams = Vec::new();
    for k in 0..50 {
        let path = ["/api/events", "/stream.mjpg"][k % 2];
        let (s, _, head) = open_stream(serve.addr, path)?;
        assert!(head.starts_with("HTTP/1.1 200"), "client {k}: {head}");
        streams.push(s);
    }
    let status = serve.status()?;
    assert_eq!(status["clients"]["camera"], 25, "{status}");
    assert_eq!(status["clients"]["events"], 25, "{status}");
    Ok(())
}

/// Resident memory of a process, kB.
fn rss_kb(pid: u32) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    text.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
}

#[test]
fn a_stalled_client_neither_slows_the_pipeline_nor_grows_memory() -> TestResult {
    let serve = Serve::start(&["--no-pace"])?;
    // Opens the camera stream and never reads it again.
    let (_stalled, _, head) = open_stream(serve.addr, "/stream.mjpg")?;
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    let (_stalled_events, _, _) = open_stream(serve.addr, "/api/events")?;
    // Let the socket buffers fill.
    std::thread::sleep(Duration::from_secs(3));
    let before = serve.status()?;
    let rss_before = rss_kb(serve.pid());
    std::thread::sleep(Duration::from_secs(6));
    let after = serve.status()?;
    let rss_after = rss_kb(serve.pid());
    let (f0, f1) = (
        before["frames"].as_u64().ok_or("frames")?,
        after["frames"].as_u64().ok_or("frames")?,
    );
    // Hundreds of frames pass while the client reads nothing (no pacing: as fast as it goes).
    assert!(
        f1 > f0 + 50,
        "the pipeline stalled with the client: {f0} → {f1}"
    );
    assert!(
        after["fps"].as_f64().is_some_and(|fps| fps > 0.0),
        "{after}"
    );
    // The stalled clients are still counted as connected.
    assert_eq!(after["clients"]["camera"], 1, "{after}");
    assert_eq!(after["clients"]["events"], 1, "{after}");
    // A client that does read gets current frames meanwhile.
    let (mut s, rest, _) = open_stream(serve.addr, "/stream.mjpg")?;
    let data = read_until(&mut s, rest, Duration::from_secs(60), |d| {
        jpeg_parts(d).len() >= 2
    })?;
    assert!(jpeg_parts(&data).len() >= 2);
    if let (Some(a), Some(b)) = (rss_before, rss_after) {
        // Frames are ~170 kB raw here and hundreds went by: a queue per client would show.
        assert!(
            b < a + 40_000,
            "memory grew from {a} kB to {b} kB with a stalled client"
        );
        eprintln!(
            "resident memory with a stalled client: {a} kB → {b} kB over {} frames",
            f1 - f0
        );
    }
    Ok(())
}

#[cfg(unix)]
#[test]
fn sigterm_finishes_the_files_and_closes_the_streams() -> TestResult {
    use std::os::unix::process::ExitStatusExt;
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("out");
    let out_arg = out.to_string_lossy().to_string();
    let mut serve = Serve::start(&["--out", &out_arg, "--no-video"])?;
    wait_for("frames", Duration::from_secs(60), || {
        Ok(serve.status()?["frames"].as_u64().unwrap_or(0) > 20)
    })?;
    let (mut events, rest, _) = open_stream(serve.addr, "/api/events")?;
    let status = Command::new("kill")
        .args(["-TERM", &serve.pid().to_string()])
        .status()?;
    assert!(status.success());
    // The event stream ends (the server closes it) instead of hanging.
    let mut raw = rest;
    let mut buf = [0u8; 8192];
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        match events.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => raw.extend_from_slice(&buf[..n]),
            Err(e) => return Err(format!("event stream not closed: {e}").into()),
        }
        assert!(Instant::now() < deadline, "event stream still open");
    }
    let exit = exit_after_sigterm(serve.child.take().ok_or("no child")?)?;
    let rest: Vec<String> = serve.stderr.try_iter().collect();
    assert_eq!(exit.signal(), None, "{rest:?}");
    assert_eq!(exit.code(), Some(130), "{rest:?}");
    for name in ["tracks.csv", "events.jsonl", "report.html", "counts.csv"] {
        assert!(out.join(name).is_file(), "{name} not written: {rest:?}");
    }
    Ok(())
}

#[cfg(unix)]
/// Waits at most a minute for `child` to exit after a SIGTERM; kills it and fails past that.
fn exit_after_sigterm(
    mut child: std::process::Child,
) -> Result<std::process::ExitStatus, Box<dyn std::error::Error>> {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if let Some(s) = child.try_wait()? {
            return Ok(s);
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            return Err("serve did not stop after SIGTERM".into());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[cfg(unix)]
#[test]
fn an_ended_video_stays_on_view_until_sigterm_then_exits_0() -> TestResult {
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("out");
    let out_arg = out.to_string_lossy().to_string();
    let mut serve = Serve::start(&[
        "--out",
        &out_arg,
        "--no-video",
        "--no-pace",
        "--max-frames",
        "40",
    ])?;
    wait_for("the run ending", Duration::from_secs(60), || {
        Ok(serve.status()?["state"] == "ended")
    })?;
    // Still served after the end, with the files already finished.
    std::thread::sleep(Duration::from_millis(500));
    let status = serve.status()?;
    assert_eq!(status["frames"], 40, "{status}");
    assert!(out.join("report.html").is_file());
    let term = Command::new("kill")
        .args(["-TERM", &serve.pid().to_string()])
        .status()?;
    assert!(term.success());
    let exit = exit_after_sigterm(serve.child.take().ok_or("no child")?)?;
    let rest: Vec<String> = serve.stderr.try_iter().collect();
    // The video was processed to its end: a complete run, not an interrupted or aborted one.
    assert_eq!(exit.code(), Some(0), "{rest:?}");
    assert!(!rest.iter().any(|l| l.contains("aborted")), "{rest:?}");
    Ok(())
}

fn chromium() -> Option<&'static str> {
    ["chromium", "chromium-browser", "google-chrome"]
        .into_iter()
        .find(|name| {
            Command::new(name)
                .arg("--version")
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        })
}

/// Headless Chromium driven over the DevTools protocol on a pipe (`--remote-debugging-pipe`:
/// JSON messages ended by a NUL byte on file descriptors 3 and 4, wired here through two named
/// pipes by the shell). The command-line `--dump-dom` cannot be used: it dumps at the load
/// event, before the live page has anything to show, and `--virtual-time-budget` never ends
/// while a stream is open.
struct Browser {
    child: Child,
    to_browser: std::fs::File,
    from_browser: Receiver<serde_json::Value>,
    next_id: u64,
    session: String,
    _dir: tempfile::TempDir,
}

impl Browser {
    fn open(program: &str, url: &str) -> Result<Self, Box<dyn std::error::Error>> {
        let dir = tempfile::tempdir()?;
        let (input, output) = (dir.path().join("in"), dir.path().join("out"));
        for fifo in [&input, &output] {
            assert!(Command::new("mkfifo").arg(fifo).status()?.success());
        }
        let profile = dir.path().join("profile");
        let child = Command::new("sh")
            .arg("-c")
            .arg(
                "exec \"$0\" --headless --no-sandbox --disable-gpu --disable-dev-shm-usage \
                 --no-first-run --hide-scrollbars --window-size=1600,1000 \
                 --user-data-dir=\"$1\" --remote-debugging-pipe about:blank 3<\"$2\" 4>\"$3\"",
            )
            .args([Path::new(program), &profile, &input, &output])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()?;
        // The shell opens fd 3 (our writing end) first, then fd 4.
        let to_browser = std::fs::OpenOptions::new().write(true).open(&input)?;
        let from = std::fs::File::open(&output)?;
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            let mut reader = BufReader::new(from);
            let mut message = Vec::new();
            while reader.read_until(0, &mut message).is_ok_and(|n| n > 0) {
                message.pop();
                if let Ok(v) = serde_json::from_slice(&message)
                    && tx.send(v).is_err()
                {
                    break;
                }
                message.clear();
            }
        });
        let mut browser = Self {
            child,
            to_browser,
            from_browser: rx,
            next_id: 0,
            session: String::new(),
            _dir: dir,
        };
        let target = browser.call("Target.createTarget", serde_json::json!({"url": url}))?;
        let id = target["targetId"]
            .as_str()
            .ok_or("no target id")?
            .to_string();
        let attached = browser.call(
            "Target.attachToTarget",
            serde_json::json!({"targetId": id, "flatten": true}),
        )?;
        browser.session = attached["sessionId"]
            .as_str()
            .ok_or("no session")?
            .to_string();
        Ok(browser)
    }

    /// Sends a command (to the page once attached) and waits for its result.
    fn call(
        &mut self,
        method: &str,
        params: serde_json::Value,
    ) -> Result<serde_json::Value, Box<dyn std::error::Error>> {
        self.next_id += 1;
        let mut message =
            serde_json::json!({"id": self.next_id, "method": method, "params": params});
        if !self.session.is_empty() {
            message["sessionId"] = self.session.clone().into();
        }
        let mut bytes = serde_json::to_vec(&message)?;
        bytes.push(0);
        self.to_browser.write_all(&bytes)?;
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let reply = self.from_browser.recv_timeout(left)?;
            if reply["id"] == self.next_id {
                if let Some(e) = reply.get("error") {
                    return Err(format!("{method}: {e}").into());
                }
                return Ok(reply["result"].clone());
            }
        }
    }

    /// The value of a JavaScript expression in the page.
    fn eval(&mut self, expression: &str) -> Result<serde_json::Value, Box<dyn std::error::Error>> {
        let r = self.call(
            "Runtime.evaluate",
            serde_json::json!({"expression": expression, "returnByValue": true}),
        )?;
        Ok(r["result"]["value"].clone())
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Decodes standard base64 (the screenshot's encoding).
fn base64(text: &str) -> Vec<u8> {
    let value = |c: u8| match c {
        b'A'..=b'Z' => Some(c - b'A'),
        b'a'..=b'z' => Some(c - b'a' + 26),
        b'0'..=b'9' => Some(c - b'0' + 52),
        b'+' => Some(62),
        b'/' => Some(63),
        _ => None,
    };
    let sextets: Vec<u8> = text.bytes().filter_map(value).collect();
    let mut out = Vec::with_capacity(sextets.len() * 3 / 4);
    for group in sextets.chunks(4) {
        let mut n = 0u32;
        for (k, s) in group.iter().enumerate() {
            n |= u32::from(*s) << (18 - 6 * k);
        }
        out.extend(n.to_be_bytes()[1..group.len()].iter().copied());
    }
    out
}

/// What the page shows, read from its elements.
const PAGE_STATE: &str = r#"JSON.stringify({
  shown: Number(document.getElementById("map-count").textContent),
  ids: document.getElementById("map-ids").textContent,
  total: Number(document.getElementById("counts-total").textContent),
  rows: document.getElementById("counts").children.length,
  state: document.getElementById("state").textContent,
  frames: Number(document.getElementById("frames").textContent),
  camera: document.getElementById("camera").naturalWidth,
})"#;

#[test]
fn the_page_shows_road_users_and_counts_in_a_browser() -> TestResult {
    let Some(program) = chromium() else {
        eprintln!("skipped: no chromium (or chromium-browser) installed; .ci/install installs it");
        return Ok(());
    };
    let serve = Serve::start(&[])?;
    let mut browser = Browser::open(program, &format!("http://{}/", serve.addr))?;
    let mut page = serde_json::Value::Null;
    let read = |browser: &mut Browser| -> Result<serde_json::Value, Box<dyn std::error::Error>> {
        let text = browser.eval(PAGE_STATE)?;
        Ok(serde_json::from_str(text.as_str().unwrap_or("null"))?)
    };
    wait_for(
        "road users on the map and the camera",
        Duration::from_secs(60),
        || {
            page = read(&mut browser)?;
            Ok(page["shown"].as_u64().is_some_and(|n| n > 0) && page["camera"] == WIDTH)
        },
    )
    .map_err(|e| format!("{e}: {page}"))?;
    assert!(!page["ids"].as_str().unwrap_or("").is_empty(), "{page}");
    assert!(
        page["state"]
            .as_str()
            .is_some_and(|s| s.starts_with("running")),
        "{page}"
    );
    assert!(page["frames"].as_u64().is_some_and(|n| n > 0), "{page}");
    let first = page["total"].as_u64().ok_or("total")?;
    // The counts go up as the scene's traffic crosses its lines.
    wait_for("the counts changing", Duration::from_secs(120), || {
        page = read(&mut browser)?;
        Ok(page["total"].as_u64().is_some_and(|n| n > first))
    })
    .map_err(|e| format!("{e}: {page}"))?;
    assert!(page["rows"].as_u64().is_some_and(|n| n > 0), "{page}");
    let shot = browser.call(
        "Page.captureScreenshot",
        serde_json::json!({"format": "png"}),
    )?;
    let png = base64(shot["data"].as_str().ok_or("no screenshot")?);
    let image = image::load_from_memory_with_format(&png, image::ImageFormat::Png)?;
    assert!(
        image.width() >= 800 && image.height() >= 500,
        "{}×{}",
        image.width(),
        image.height()
    );
    let dir = tempfile::tempdir()?;
    std::fs::write(dir.path().join("serve.png"), &png)?;
    if let Ok(keep) = std::env::var("TRAFFIC_NET_SCREENSHOT") {
        std::fs::write(keep, &png)?;
    }
    Ok(())
}

#[test]
fn serve_reads_the_analysis_options_of_run() -> TestResult {
    // `serve` shares run's analysis options: a bad size table is refused, naming the file,
    // before anything listens; a simulated scene brings its own and refuses another.
    let dir = tempfile::tempdir()?;
    let priors = dir.path().join("priors.json");
    std::fs::write(
        &priors,
        r#"{"spaceship": {"length_m": 9, "width_m": 3, "height_m": 3}}"#,
    )?;
    let street = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/data/video/street_pole_640x352.mp4"
    );
    let calib = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/street_pole_640x352.calib.json"
    );
    let r = Command::new(BIN)
        .args(["serve", "--video", street, "--calibration", calib])
        .args(["--detections", "/dev/null", "--listen", "127.0.0.1:0"])
        .arg("--size-priors")
        .arg(&priors)
        .output()?;
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("unknown class `spaceship`"), "{err}");
    assert!(err.contains("priors.json"), "{err}");
    assert!(!err.contains("listening"), "{err}");
    let mask = dir.path().join("missing_mask.png");
    let r = Command::new(BIN)
        .args(["serve", "--video", street, "--calibration", calib])
        .args(["--detections", "/dev/null", "--listen", "127.0.0.1:0"])
        .arg("--road-mask")
        .arg(&mask)
        .output()?;
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("missing_mask.png"), "{err}");
    let r = Command::new(BIN)
        .args(["serve", "--demo-scene", "urban-straight", "--size-priors"])
        .arg(&priors)
        .output()?;
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("cannot be used with"), "{err}");
    Ok(())
}
