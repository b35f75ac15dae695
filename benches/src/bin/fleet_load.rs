//! Load test of the NATS publisher: N simulated cameras (traffic-sim, no model, paced at the
//! scene's 30 fps like real cameras) publishing through one nats-server on loopback, with the
//! messages per second the server confirmed and the end-to-end latency (frame analysed →
//! message received by a subscriber), beside the server's own ceiling measured in the same run
//! (a JetStream publish loop of messages of the same size, 256 in flight).
//!
//! `cargo run --release -p benches --bin fleet_load -- --cameras 1,4,16 --seconds 10`
//! (starts its own `nats-server -js` on a free port unless `--nats URL` is given).

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use futures_util::StreamExt;
use traffic_net::demo::{DemoOptions, DemoScene, live_demo};
use traffic_net::fleet::{PublishOptions, PublishStats, Publisher};
use traffic_net::messages::{Envelope, Message};
use traffic_net::pipeline::{FrameAnalysis, PipelineError, RunArtifacts, Sink, SinkOutput};
use traffic_net::pipeline::{Pipeline, Progress};

#[derive(Parser)]
struct Args {
    /// Camera counts to try, comma-separated.
    #[arg(long, default_value = "1,4,16", value_delimiter = ',')]
    cameras: Vec<usize>,
    /// Seconds per camera count.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// An existing server (default: a fresh nats-server on a free port).
    #[arg(long)]
    nats: Option<String>,
}

/// When each (camera, frame) was handed to the publisher.
type Stamps = Arc<Mutex<HashMap<(String, u64), Instant>>>;

/// Stamps each frame, then hands it to the publisher.
struct Stamped {
    camera: String,
    stamps: Stamps,
    inner: Publisher,
}

impl Sink for Stamped {
    fn frame(&mut self, a: &FrameAnalysis) -> Result<(), PipelineError> {
        if let Ok(mut s) = self.stamps.lock() {
            s.insert((self.camera.clone(), a.frame.index), Instant::now());
        }
        self.inner.frame(a)
    }
    fn finish(&mut self, run: &RunArtifacts) -> Result<SinkOutput, PipelineError> {
        self.inner.finish(run)
    }
}

struct Server {
    child: Option<std::process::Child>,
    _store: tempfile::TempDir,
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn start_server() -> Result<(String, Server)> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let store = tempfile::tempdir()?;
    let child = std::process::Command::new("nats-server")
        .args(["-js", "-a", "127.0.0.1", "-p", &port.to_string(), "-sd"])
        .arg(store.path())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .context("starting nats-server (apt-get install nats-server)")?;
    let t0 = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        anyhow::ensure!(
            t0.elapsed() < Duration::from_secs(10),
            "nats-server did not start"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok((
        format!("nats://127.0.0.1:{port}"),
        Server {
            child: Some(child),
            _store: store,
        },
    ))
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1]
}

struct Row {
    cameras: usize,
    msgs_per_s: f64,
    frames_per_s: f64,
    p50_ms: f64,
    p95_ms: f64,
    p99_ms: f64,
    dropped: u64,
    mean_bytes: f64,
}

fn run_cameras(url: &str, n: usize, seconds: f64) -> Result<Row> {
    let stamps: Stamps = Arc::default();
    let latencies: Arc<Mutex<Vec<f64>>> = Arc::default();
    let bytes = Arc::new(AtomicU64::new(0));
    let received = Arc::new(AtomicU64::new(0));
    let done = Arc::new(AtomicBool::new(false));
    // The subscriber: every camera's frames, as a consumer of the bus would see them.
    let subscriber = {
        let (url, stamps, latencies) = (url.to_string(), stamps.clone(), latencies.clone());
        let (bytes, received, done) = (bytes.clone(), received.clone(), done.clone());
        std::thread::spawn(move || -> Result<()> {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()?;
            rt.block_on(async {
                let client = async_nats::connect(url.as_str()).await?;
                let mut sub = client.subscribe("traffic.*.tracks").await?;
                client.flush().await?;
                while !done.load(Ordering::SeqCst) {
                    let Ok(Some(m)) =
                        tokio::time::timeout(Duration::from_millis(200), sub.next()).await
                    else {
                        continue;
                    };
                    let now = Instant::now();
                    bytes.fetch_add(m.payload.len() as u64, Ordering::Relaxed);
                    received.fetch_add(1, Ordering::Relaxed);
                    let camera = m
                        .subject
                        .as_str()
                        .split('.')
                        .nth(1)
                        .unwrap_or("")
                        .to_string();
                    if let Ok(Envelope {
                        message: Message::Frame(f),
                        ..
                    }) = serde_json::from_slice::<Envelope>(&m.payload)
                    {
                        let t = stamps
                            .lock()
                            .ok()
                            .and_then(|mut s| s.remove(&(camera, f.frame)));
                        if let (Some(t), Ok(mut l)) = (t, latencies.lock()) {
                            l.push(now.duration_since(t).as_secs_f64() * 1e3);
                        }
                    }
                }
                Ok::<_, anyhow::Error>(())
            })
        })
    };
    std::thread::sleep(Duration::from_millis(300));
    let scenes = [
        DemoScene::UrbanStraight,
        DemoScene::Intersection,
        DemoScene::Curved,
        DemoScene::Motorway,
    ];
    let mut runs = Vec::new();
    let mut stats: Vec<PublishStats> = Vec::new();
    let stop = Arc::new(AtomicBool::new(false));
    let started = Instant::now();
    for k in 0..n {
        let demo = live_demo(&DemoOptions {
            scene: scenes[k % scenes.len()],
            seed: 100 + k as u64,
            image_size: Some([320, 180]),
            render: false,
            videos: false,
            progress: Progress::Quiet,
            ..DemoOptions::default()
        })?;
        let camera = format!("load-{k}");
        let publisher = Publisher::start(PublishOptions::new(url, camera.as_str()), None)?;
        stats.push(publisher.stats());
        let pipeline = Pipeline::builder(traffic_net::video::paced(demo.source), demo.detector)
            .calibration(demo.calibration)
            .states(demo.states)
            .progress(Progress::Quiet)
            .stop_flag(Arc::clone(&stop))
            .sink(Box::new(Stamped {
                camera,
                stamps: stamps.clone(),
                inner: publisher,
            }))
            .build()?;
        runs.push(std::thread::spawn(move || pipeline.run()));
    }
    std::thread::sleep(Duration::from_secs_f64(seconds));
    stop.store(true, Ordering::SeqCst);
    let mut frames = 0;
    for r in runs {
        frames += r
            .join()
            .map_err(|_| anyhow::anyhow!("a camera panicked"))??
            .frames;
    }
    let wall = started.elapsed().as_secs_f64();
    std::thread::sleep(Duration::from_millis(500));
    done.store(true, Ordering::SeqCst);
    subscriber
        .join()
        .map_err(|_| anyhow::anyhow!("the subscriber panicked"))??;
    let (published, dropped) = stats.iter().fold((0, 0), |(p, d), s| {
        let r = s.report();
        (p + r.published, d + r.dropped + r.unsent)
    });
    let mut l = latencies
        .lock()
        .map_err(|_| anyhow::anyhow!("poisoned"))?
        .clone();
    l.sort_by(f64::total_cmp);
    let n_rx = received.load(Ordering::Relaxed).max(1);
    Ok(Row {
        cameras: n,
        msgs_per_s: published as f64 / wall,
        frames_per_s: frames as f64 / wall,
        p50_ms: percentile(&l, 0.5),
        p95_ms: percentile(&l, 0.95),
        p99_ms: percentile(&l, 0.99),
        dropped,
        mean_bytes: bytes.load(Ordering::Relaxed) as f64 / n_rx as f64,
    })
}

/// The server's own ceiling: JetStream publishes of `size`-byte messages, 256 in flight.
fn server_ceiling(url: &str, size: usize, seconds: f64) -> Result<(f64, f64, f64)> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async {
        let client = async_nats::connect(url).await?;
        let js = async_nats::jetstream::new(client);
        js.get_or_create_stream(async_nats::jetstream::stream::Config {
            name: "CEILING".into(),
            subjects: vec!["ceiling.>".into()],
            storage: async_nats::jetstream::stream::StorageType::File,
            ..Default::default()
        })
        .await?;
        let payload = bytes::Bytes::from(vec![b'x'; size]);
        let t0 = Instant::now();
        let mut n = 0u64;
        let mut lat = Vec::new();
        while t0.elapsed().as_secs_f64() < seconds {
            let mut acks = Vec::with_capacity(256);
            for i in 0..256u64 {
                let sent = Instant::now();
                let publish = async_nats::jetstream::message::PublishMessage::build()
                    .payload(payload.clone())
                    .message_id(format!("c{}", n + i));
                acks.push((sent, js.send_publish("ceiling.x", publish).await?));
            }
            for (sent, ack) in acks {
                ack.await?;
                lat.push(sent.elapsed().as_secs_f64() * 1e3);
                n += 1;
            }
        }
        lat.sort_by(f64::total_cmp);
        Ok::<_, anyhow::Error>((
            n as f64 / t0.elapsed().as_secs_f64(),
            percentile(&lat, 0.5),
            percentile(&lat, 0.99),
        ))
    })
}

fn main() -> Result<()> {
    let args = Args::parse();
    let (url, _server) = match &args.nats {
        Some(u) => (u.clone(), None),
        None => {
            let (u, s) = start_server()?;
            (u, Some(s))
        }
    };
    println!(
        "| cameras | frames/s analysed | messages/s confirmed | frame message | latency p50 / p95 / p99 (ms) | dropped |"
    );
    println!("|---|---|---|---|---|---|");
    let mut size = 1000.0;
    for &n in &args.cameras {
        let r = run_cameras(&url, n, args.seconds)?;
        size = r.mean_bytes;
        println!(
            "| {} | {:.0} ({:.1} per camera) | {:.0} | {:.0} B | {:.1} / {:.1} / {:.1} | {} |",
            r.cameras,
            r.frames_per_s,
            r.frames_per_s / r.cameras as f64,
            r.msgs_per_s,
            r.mean_bytes,
            r.p50_ms,
            r.p95_ms,
            r.p99_ms,
            r.dropped
        );
    }
    let (rate, p50, p99) = server_ceiling(&url, size as usize, args.seconds.min(10.0))?;
    println!(
        "\nserver ceiling (same run, {size:.0} B messages, 256 in flight): {rate:.0} messages/s, ack latency p50 {p50:.1} ms, p99 {p99:.1} ms"
    );
    Ok(())
}
