//! Stream input against a local TCP server that plays an MPEG-TS clip and drops the connection
//! half-way: the source reconnects with back-off and goes on, and gives up with a clear error
//! once the server is gone for longer than the configured attempts.

use std::io::Write;
use std::net::TcpListener;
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
            &CLIP_FRAMES.to_string(),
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
}

/// Serves connections by `plan`, then closes every further connection at once (a dead camera).
/// Returns the URL and a counter of connections accepted.
fn serve(
    bytes: Vec<u8>,
    plan: Vec<Serve>,
) -> Result<(String, Arc<AtomicUsize>), Box<dyn std::error::Error>> {
    let listener = TcpListener::bind("127.0.0.1:0")?;
    let url = format!("tcp://{}", listener.local_addr()?);
    let count = Arc::new(AtomicUsize::new(0));
    let seen = Arc::clone(&count);
    std::thread::spawn(move || {
        for stream in listener.incoming() {
            let Ok(mut stream) = stream else { continue };
            let n = seen.fetch_add(1, Ordering::SeqCst);
            let part = match plan.get(n) {
                Some(Serve::Whole) => &bytes[..],
                Some(Serve::Half) => &bytes[..bytes.len() / 2],
                None => &bytes[..0],
            };
            let _ = stream.write_all(part);
            let _ = stream.flush();
            // Dropping the stream closes the connection.
        }
    });
    Ok((url, count))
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
    let dir = tempfile::tempdir()?;
    let bytes = clip(dir.path())?;
    // Connection 1: ffprobe. 2: the decoder, dropped half-way. 3: after the reconnect, whole.
    let (url, connections) = serve(bytes, vec![Serve::Whole, Serve::Half, Serve::Whole])?;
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
    Ok(())
}
