//! Stream input against a local server (raw TCP or HTTP) that plays an MPEG-TS clip and drops
//! the connection half-way: the source reconnects with back-off and goes on, and gives up with a
//! clear error once the server is gone for longer than the configured attempts.

use std::io::{BufRead, BufReader, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use traffic_net::video::{self, VideoError, VideoOptions};

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// Frames of the test clip.
const CLIP_FRAMES: u64 = 30;

/// A 96×64, 10 fps MPEG-TS clip of `CLIP_FRAMES` frames (streamable: no index to seek to).
fn clip(dir: &std::path::Path) -> Result<Vec<u8>, Box<dyn std::error::Error>> {
    clip_of(dir, CLIP_FRAMES)
}

fn clip_of(dir: &std::path::Path, frames: u64) -> Result<Vec<u8>, Box<dyn std::error::Error>> {
    let path = dir.join("clip.ts");
    let status = Command::new("ffmpeg")
        .args([
            "-nostdin",
            "-v",
            "error",
            "-y",
            "-f",
            "lavfi",
            "-i",
            "testsrc=size=96x64:rate=10",
            "-frames:v",
            &frames.to_string(),
            "-c:v",
            "mpeg2video",
            "-g",
            "5",
            "-f",
            "mpegts",
        ])
        .arg(&path)
        .status()?;
    assert!(status.success(), "ffmpeg could not make the test clip");
    Ok(std::fs::read(path)?)
}

/// What the server does with its n-th connection.
#[derive(Clone, Copy)]
enum Serve {
    /// Send the whole clip, then close.
    Whole,
    /// Send the first half of the clip's bytes, then drop the connection.
    Half,
    /// Send the clip slowly, as a live camera does (one TS packet per millisecond).
    Live,
}

/// How the server speaks.
#[derive(Clone, Copy, PartialEq)]
enum Protocol {
    /// The clip's bytes straight on the socket (`tcp://`).
    Tcp,
    /// An HTTP/1.1 answer with the clip (`http://`).
    Http,
    /// An RTSP camera sending the clip as RTP/MP2T packets interleaved on the RTSP connection
    /// (`rtsp://`, what the source asks for with `-rtsp_transport tcp`).
    Rtsp,
}

/// Serves connections by `plan`, then closes every further connection at once (a dead camera).
/// Returns the URL and a counter of connections accepted.
fn serve(
    protocol: Protocol,
    bytes: Vec<u8>,
    plan: Vec<Serve>,
) -> Result<(String, Arc<AtomicUsize>), Box<dyn std::error::Error>> {
    let listener = TcpListener::bind("127.0.0.1:0")?;
    let address = listener.local_addr()?;
    let url = match protocol {
        Protocol::Tcp => format!("tcp://{address}"),
        Protocol::Http => format!("http://{address}/live.ts"),
        Protocol::Rtsp => format!("rtsp://{address}/live"),
    };
    let count = Arc::new(AtomicUsize::new(0));
    let seen = Arc::clone(&count);
    let base = url.clone();
    std::thread::spawn(move || {
        for stream in listener.incoming() {
            let Ok(mut stream) = stream else { continue };
            let n = seen.fetch_add(1, Ordering::SeqCst);
            let part = match plan.get(n) {
                Some(Serve::Whole) => &bytes[..],
                Some(Serve::Half) => &bytes[..bytes.len() / 2],
                Some(Serve::Live) => {
                    for packet in bytes.chunks(TS_PACKET) {
                        if stream.write_all(packet).is_err() {
                            break;
                        }
                        std::thread::sleep(Duration::from_millis(1));
                    }
                    &bytes[..0]
                }
                None => &bytes[..0],
            };
            // Errors only end this connection; the client sees them as a dropped stream.
            let _ = match protocol {
                Protocol::Tcp => stream.write_all(part),
                Protocol::Http => serve_http(&mut stream, &bytes, part.len()),
                Protocol::Rtsp => serve_rtsp(&mut stream, &base, part),
            };
            // Closing with unread client bytes would reset the connection, which can lose data
            // still on its way: end our side, then read until the client closes.
            let _ = stream.shutdown(Shutdown::Write);
            let _ = stream.set_read_timeout(Some(Duration::from_secs(2)));
            let _ = std::io::copy(&mut stream, &mut std::io::sink());
        }
    });
    Ok((url, count))
}

/// Reads one request (RTSP or HTTP): its lines up to the blank one, without a body.
fn read_request(reader: &mut impl BufRead) -> std::io::Result<Vec<String>> {
    let mut lines = Vec::new();
    loop {
        let mut line = String::new();
        if reader.read_line(&mut line)? == 0 {
            return Err(std::io::ErrorKind::UnexpectedEof.into());
        }
        let line = line.trim_end().to_string();
        if line.is_empty() {
            return Ok(lines);
        }
        lines.push(line);
    }
}

/// An HTTP server: the request is read, the answer states the clip's length and ends at `end`
/// (the clip's length, or a drop before it; 0: the camera is down).
fn serve_http(stream: &mut TcpStream, clip: &[u8], end: usize) -> std::io::Result<()> {
    read_request(&mut BufReader::new(stream.try_clone()?))?;
    if end == 0 {
        return stream.write_all(
            b"HTTP/1.1 503 Service Unavailable\r\nConnection: close\r\nContent-Length: 0\r\n\r\n",
        );
    }
    write!(
        stream,
        "HTTP/1.1 200 OK\r\nContent-Type: video/mp2t\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        clip.len()
    )?;
    stream.write_all(&clip[..end])
}

/// MPEG-TS packet size, and TS packets per RTP packet (RFC 2250: 7 fit an Ethernet MTU).
const TS_PACKET: usize = 188;
const TS_PER_RTP: usize = 7;

/// A minimal RTSP server: OPTIONS, DESCRIBE (one MP2T stream), SETUP (interleaved TCP), PLAY,
/// then `part` as RTP packets on interleaved channel 0.
fn serve_rtsp(stream: &mut TcpStream, url: &str, part: &[u8]) -> std::io::Result<()> {
    if part.is_empty() {
        return Ok(());
    }
    let mut reader = BufReader::new(stream.try_clone()?);
    let sdp = "v=0\r\no=- 1 1 IN IP4 127.0.0.1\r\ns=test\r\nc=IN IP4 0.0.0.0\r\nt=0 0\r\n\
               m=video 0 RTP/AVP 33\r\na=rtpmap:33 MP2T/90000\r\na=control:track1\r\n";
    loop {
        let request = read_request(&mut reader)?;
        let method = request
            .first()
            .and_then(|l| l.split(' ').next())
            .unwrap_or("")
            .to_string();
        let cseq = request
            .iter()
            .find_map(|l| l.strip_prefix("CSeq:"))
            .map_or("0", str::trim)
            .to_string();
        let head = format!("RTSP/1.0 200 OK\r\nCSeq: {cseq}\r\n");
        match method.as_str() {
            "OPTIONS" => write!(
                stream,
                "{head}Public: OPTIONS, DESCRIBE, SETUP, PLAY, TEARDOWN\r\n\r\n"
            )?,
            "DESCRIBE" => write!(
                stream,
                "{head}Content-Base: {url}/\r\nContent-Type: application/sdp\r\nContent-Length: {}\r\n\r\n{sdp}",
                sdp.len()
            )?,
            "SETUP" => write!(
                stream,
                "{head}Transport: RTP/AVP/TCP;unicast;interleaved=0-1\r\nSession: 1234\r\n\r\n"
            )?,
            "PLAY" => {
                write!(stream, "{head}Session: 1234\r\nRange: npt=0.000-\r\n\r\n")?;
                break;
            }
            _ => write!(stream, "{head}\r\n")?,
        }
    }
    let payload = TS_PACKET * TS_PER_RTP;
    for (seq, chunk) in part.chunks(payload).enumerate() {
        let length = (12 + chunk.len()) as u16;
        let mut packet = vec![b'$', 0];
        packet.extend_from_slice(&length.to_be_bytes());
        // RTP header: version 2, payload type 33 (MP2T), sequence, 90 kHz time, SSRC.
        packet.extend_from_slice(&[0x80, 33]);
        packet.extend_from_slice(&(seq as u16).to_be_bytes());
        packet.extend_from_slice(&((seq as u32) * 900).to_be_bytes());
        packet.extend_from_slice(&0x5452_4146_u32.to_be_bytes());
        packet.extend_from_slice(chunk);
        stream.write_all(&packet)?;
    }
    Ok(())
}

fn options(max_reconnects: u32) -> VideoOptions {
    VideoOptions {
        fps_override: Some(10.0),
        max_reconnects,
        initial_backoff: Duration::from_millis(20),
        max_backoff: Duration::from_millis(80),
        ..Default::default()
    }
}

#[test]
fn a_dropped_stream_reconnects_and_goes_on_then_gives_up_clearly() -> TestResult {
    dropped_stream_reconnects(Protocol::Tcp)
}

#[test]
fn a_dropped_rtsp_stream_reconnects_and_goes_on_then_gives_up_clearly() -> TestResult {
    dropped_stream_reconnects(Protocol::Rtsp)
}

#[test]
fn a_dropped_http_stream_reconnects_and_goes_on_then_gives_up_clearly() -> TestResult {
    dropped_stream_reconnects(Protocol::Http)
}

fn dropped_stream_reconnects(protocol: Protocol) -> TestResult {
    let dir = tempfile::tempdir()?;
    let bytes = clip(dir.path())?;
    // Connection 1: ffprobe. 2: the decoder, dropped half-way. 3: after the reconnect, whole.
    let (url, connections) = serve(
        protocol,
        bytes,
        vec![Serve::Whole, Serve::Half, Serve::Whole],
    )?;
    let mut source = video::open(&url, &options(3))?;
    assert_eq!((source.info().width, source.info().height), (96, 64));
    let mut indices = Vec::new();
    let error = loop {
        match source.next_frame() {
            Ok(Some(frame)) => {
                assert_eq!(frame.image.dimensions(), (96, 64));
                indices.push(frame.index);
            }
            Ok(None) => break None,
            Err(e) => break Some(e),
        }
    };
    // The half connection gave some frames, the reconnected one the whole clip again.
    let n = indices.len() as u64;
    assert!(
        n > CLIP_FRAMES && n < 2 * CLIP_FRAMES,
        "{n} frames from a half and a whole clip"
    );
    // Frame numbers go on across the reconnect (no restart at 0), one per frame.
    assert!(indices.windows(2).all(|w| w[1] == w[0] + 1), "{indices:?}");
    // A stream never just ends: once the server is dead the source tries 3 more times and stops.
    let error = error.ok_or("the dead stream ended without an error")?;
    assert!(
        matches!(error, VideoError::StreamLost { attempts: 3, .. }),
        "{error:?}"
    );
    let message = error.to_string();
    assert!(
        message.contains(&url) && message.contains("lost after 3 reconnect attempts"),
        "{message}"
    );
    // probe + half + whole + 3 attempts at the dead server.
    assert_eq!(connections.load(Ordering::SeqCst), 6);
    Ok(())
}

#[test]
fn a_stream_that_never_answers_fails_at_open() -> TestResult {
    // Bind then drop a listener: nothing listens on that port any more.
    let port = TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let url = format!("tcp://127.0.0.1:{port}");
    let err = video::open(&url, &options(1))
        .err()
        .ok_or("opening a dead stream succeeded")?;
    let message = err.to_string();
    assert!(
        message.contains(&url) && message.contains("not a readable video"),
        "{message}"
    );
    // A camera URL's password never reaches a message (nor a log or the report).
    let with_password = format!("tcp://admin:s3cret@127.0.0.1:{port}");
    let message = video::open(&with_password, &options(1))
        .err()
        .ok_or("opening a dead stream succeeded")?
        .to_string();
    assert!(
        message.contains(&format!("tcp://***@127.0.0.1:{port}")) && !message.contains("s3cret"),
        "{message}"
    );
    Ok(())
}

#[test]
fn a_run_whose_stream_is_lost_writes_its_outputs_and_fails_clearly() -> TestResult {
    let dir = tempfile::tempdir()?;
    let bytes = clip(dir.path())?;
    // ffprobe, then one whole clip for the run; then the camera is gone.
    let (url, _) = serve(Protocol::Tcp, bytes, vec![Serve::Whole, Serve::Whole])?;
    // One box moving right on every frame (MOTChallenge: frame, id, left, top, w, h, score).
    let det = dir.path().join("det.txt");
    let lines: String = (1..=CLIP_FRAMES)
        .map(|f| format!("{f},-1,{},20,16,12,0.9,-1,-1,-1\n", 10 + f))
        .collect();
    std::fs::write(&det, lines)?;
    let out = dir.path().join("out");
    let r = Command::new(env!("CARGO_BIN_EXE_traffic-net"))
        .args(["run", "--video", &url, "--detections"])
        .arg(&det)
        .args([
            "--fps",
            "10",
            "--reconnects",
            "1",
            "--no-video",
            "--quiet",
            "--out",
        ])
        .arg(&out)
        .output()?;
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(
        !r.status.success(),
        "a lost stream must not exit 0: {stderr}"
    );
    // Warnings about the drop and the reconnect come first; the one error line last.
    let errors: Vec<&str> = stderr.lines().filter(|l| l.contains("error:")).collect();
    assert_eq!(errors.len(), 1, "{stderr}");
    assert_eq!(stderr.lines().last(), Some(errors[0]), "{stderr}");
    assert!(
        errors[0].contains("lost after 1 reconnect attempts")
            && errors[0].contains(&format!("the outputs of the {CLIP_FRAMES} frames")),
        "{stderr}"
    );
    // The frames read before the loss are all in the outputs.
    let mot = std::fs::read_to_string(out.join("mot.txt"))?;
    let frames: std::collections::BTreeSet<&str> =
        mot.lines().filter_map(|l| l.split(',').next()).collect();
    assert!(
        frames.len() as u64 >= CLIP_FRAMES - 5,
        "{} frames tracked",
        frames.len()
    );
    let report = std::fs::read_to_string(out.join("report.html"))?;
    assert!(
        report.contains("the run ended early"),
        "no note in the report"
    );
    Ok(())
}

/// Ctrl-C in a terminal signals the whole foreground process group — the run and its ffmpeg
/// children. The run must still finish and write its outputs (the encoder must not die with it).
#[cfg(unix)]
#[test]
fn ctrl_c_during_a_live_stream_finishes_the_outputs() -> TestResult {
    use std::io::BufRead;
    use std::os::unix::process::CommandExt;
    let dir = tempfile::tempdir()?;
    // 600 frames at ~1.5 kB each, one 188-byte packet per ms: ~60 frames a second for 10 s.
    let bytes = clip_of(dir.path(), 600)?;
    let (url, _) = serve(Protocol::Tcp, bytes, vec![Serve::Whole, Serve::Live])?;
    let out = dir.path().join("out");
    let mut child = Command::new(env!("CARGO_BIN_EXE_traffic-net"))
        .args(["run", "--video", &url, "--detections", "/dev/null"])
        .args(["--fps", "10", "--json", "--out"])
        .arg(&out)
        .process_group(0)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()?;
    // Progress lines come once a second on stderr: after the first, press "Ctrl-C".
    let mut stderr = BufReader::new(child.stderr.take().ok_or("no stderr")?);
    let mut line = String::new();
    while stderr.read_line(&mut line)? > 0 && !line.contains("\"progress\"") {
        line.clear();
    }
    assert!(line.contains("\"progress\""), "no progress line: {line}");
    let status = Command::new("kill")
        .args(["-INT", "--", &format!("-{}", child.id())])
        .status()?;
    assert!(status.success());
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stderr, &mut rest)?;
    let output = child.wait_with_output()?;
    // Interrupted, with the outputs finalised: 130, so a script does not take it for a whole run.
    assert_eq!(output.status.code(), Some(130), "{rest}");
    let summary: serde_json::Value = serde_json::from_slice(&output.stdout)?;
    let summary = &summary["summary"];
    assert_eq!(summary["interrupted"], true, "{summary}");
    let frames = summary["frames"].as_u64().ok_or("no frame count")?;
    assert!(frames > 0 && frames < 600, "{frames} frames");
    // The video holds every frame processed: the encoder was not killed by the signal.
    let probe = traffic_net::video::probe(&out.join("annotated.mp4").to_string_lossy())?;
    assert_eq!(probe.frame_count, Some(frames), "{probe:?}");
    for name in ["tracks.csv", "mot.txt", "events.jsonl", "report.html"] {
        assert!(out.join(name).is_file(), "{name} missing: {rest}");
    }
    Ok(())
}
