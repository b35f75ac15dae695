//! The live view: one more sink beside the files, and an HTTP server that shows what it sees
//! while the run goes on: the annotated camera and the BEV digital twin as MJPEG, every road
//! user and event as server-sent events ([`messages`]), counts, heat maps, health and
//! Prometheus metrics, and a self-contained page that puts them together.
//!
//! The pipeline never waits for a client. Each frame goes into a one-frame slot that an
//! encoder thread draws and encodes (once, for every client, and only while someone watches);
//! clients read the latest JPEG from a watch channel and the messages from one bounded ring,
//! so a slow client skips frames (counted for it in `/metrics`) and memory stays flat.
//!
//! ```no_run
//! use traffic_net::pipeline::{FnDetector, Pipeline};
//! use traffic_net::serve::{LiveInfo, LiveView, ServerOptions};
//! use traffic_net::video::{self, VideoOptions};
//!
//! let source = video::open("rtsp://10.0.0.5/stream", &VideoOptions::default())?;
//! let info = LiveInfo {
//!     video: "camera 5".into(),
//!     detector: "nothing".into(),
//!     device: "cpu".into(),
//!     camera_size: [source.info().width, source.info().height],
//!     fps: source.info().fps,
//!     calibration: None,
//!     satellite: None,
//!     counting: None,
//! };
//! let (view, sink) = LiveView::new(info)?;
//! let server = view.serve(&ServerOptions::loopback(8080))?;
//! println!("live view on http://{}/", server.local_addr());
//! let detector = FnDetector::new("nothing", |_frame| Ok(Vec::new()));
//! let source = view.watch_source(source, false);
//! Pipeline::builder(source, view.watch_detector(Box::new(detector)))
//!     .sink(sink)
//!     .build()?
//!     .run()?;
//! server.shutdown();
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod conn;
mod http;
mod hub;
/// The messages of `/api/events` (shared with the NATS publisher).
pub use crate::messages;

pub use hub::LiveInfo;

use crate::pipeline::{DetectorError, FrameDetector, PipelineError, Sink};
use crate::video::{Frame, FrameSource, VideoError, VideoInfo};
use hub::Shared;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// Errors of the live view.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ServeError {
    /// The address could not be bound.
    #[error(
        "--listen {addr}: cannot listen there ({source}); choose a free port or another address"
    )]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// Why.
        source: std::io::Error,
    },
    /// A non-loopback address without a token.
    #[error(
        "--listen {addr}: the live view would be open to the network without a password; give --token or --token-file, or listen on 127.0.0.1"
    )]
    TokenRequired {
        /// The address.
        addr: SocketAddr,
    },
    /// The token is not usable.
    #[error("token: {0}")]
    BadToken(String),
    /// The server's threads could not start.
    #[error("live view: {0}")]
    Start(#[source] std::io::Error),
    /// The sink could not be made (bad counting settings).
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
}

/// Shortest token accepted: a token is a password that anyone on the network can try.
pub const MIN_TOKEN_LEN: usize = 16;

/// Where and how the server listens.
#[derive(Debug, Clone)]
pub struct ServerOptions {
    /// The address (port 0: any free port, see [`Server::local_addr`]).
    pub listen: SocketAddr,
    /// The access token: every request must carry it as `Authorization: Bearer TOKEN` or
    /// `?token=TOKEN`. Required when `listen` is not a loopback address.
    pub token: Option<String>,
    /// Connections at once, streams included; one more is answered 503 and closed (this
    /// bounds the memory, file descriptors and encoder readers a crowd can take).
    pub max_clients: usize,
    /// Time a client has to send a request's head once it connected or its previous answer
    /// was sent; a slower one is disconnected (so idle or trickling connections cannot hold
    /// the `max_clients` places).
    pub header_timeout: Duration,
}

impl ServerOptions {
    /// Default of [`ServerOptions::max_clients`]: a control room's screens with room to spare.
    pub const DEFAULT_MAX_CLIENTS: usize = 64;
    /// Default of [`ServerOptions::header_timeout`].
    pub const DEFAULT_HEADER_TIMEOUT: Duration = Duration::from_secs(10);

    /// `127.0.0.1:port` without a token, with the default limits.
    pub fn loopback(port: u16) -> Self {
        Self {
            listen: SocketAddr::from(([127, 0, 0, 1], port)),
            token: None,
            max_clients: Self::DEFAULT_MAX_CLIENTS,
            header_timeout: Self::DEFAULT_HEADER_TIMEOUT,
        }
    }
}

/// Checks a token: long enough, and only characters that pass unchanged in a URL query (so
/// the `?token=` form needs no decoding and compares byte for byte).
pub fn check_token(token: &str) -> Result<(), ServeError> {
    if token.len() < MIN_TOKEN_LEN {
        return Err(ServeError::BadToken(format!(
            "{} characters; give at least {MIN_TOKEN_LEN} (e.g. `openssl rand -hex 16`)",
            token.len()
        )));
    }
    if let Some(c) = token
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || "-._~".contains(*c)))
    {
        return Err(ServeError::BadToken(format!(
            "contains {c:?}; use letters, digits and - . _ ~ only"
        )));
    }
    Ok(())
}

/// The live view of one run: hands out the sink, the source and detector wrappers that
/// measure for it, and the server.
pub struct LiveView {
    shared: Arc<Shared>,
    encoder: Option<std::thread::JoinHandle<()>>,
}

impl LiveView {
    /// The live view and its sink (add it with [`crate::PipelineBuilder::sink`]).
    ///
    /// # Errors
    /// [`ServeError::Pipeline`] when the counting settings are not valid.
    pub fn new(info: LiveInfo) -> Result<(Self, Box<dyn Sink>), ServeError> {
        let shared = Arc::new(Shared::new(&info));
        let sink = hub::LiveSink::new(Arc::clone(&shared), info)?;
        let for_encoder = Arc::clone(&shared);
        let encoder = std::thread::Builder::new()
            .name("live-jpeg".into())
            .spawn(move || hub::encode_loop(&for_encoder))
            .map_err(ServeError::Start)?;
        Ok((
            Self {
                shared,
                encoder: Some(encoder),
            },
            Box::new(sink),
        ))
    }

    /// Starts the HTTP server on its own threads.
    ///
    /// # Errors
    /// [`ServeError::TokenRequired`] for a non-loopback address without a token,
    /// [`ServeError::BadToken`], [`ServeError::Bind`].
    pub fn serve(&self, options: &ServerOptions) -> Result<Server, ServeError> {
        http::start(Arc::clone(&self.shared), options)
    }

    /// `source` with its reconnects reported to the live view; with `pace`, frames are
    /// delivered at the video's rate (a file or a simulated scene would otherwise run as fast as
    /// the machine allows, and the view would not move like the street).
    pub fn watch_source(&self, source: Box<dyn FrameSource>, pace: bool) -> Box<dyn FrameSource> {
        Box::new(WatchedSource {
            inner: if pace {
                crate::video::paced(source)
            } else {
                source
            },
            shared: Arc::clone(&self.shared),
        })
    }

    /// `detector` with its time reported to the live view.
    pub fn watch_detector(&self, detector: Box<dyn FrameDetector>) -> Box<dyn FrameDetector> {
        Box::new(TimedDetector {
            inner: detector,
            shared: Arc::clone(&self.shared),
        })
    }
}

impl Drop for LiveView {
    fn drop(&mut self) {
        self.shared.close();
        if let Some(t) = self.encoder.take() {
            let _ = t.join();
        }
    }
}

/// The running server; [`Server::shutdown`] closes every stream and waits for it.
pub struct Server {
    addr: SocketAddr,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    shared: Arc<Shared>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Server {
    /// The address it listens on (with the port chosen when port 0 was asked for).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Ends every stream, stops accepting, and waits for the server's threads.
    pub fn shutdown(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        self.shared.shutdown.send_replace(true);
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.stop();
    }
}

struct WatchedSource {
    inner: Box<dyn FrameSource>,
    shared: Arc<Shared>,
}

impl FrameSource for WatchedSource {
    fn info(&self) -> &VideoInfo {
        self.inner.info()
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, VideoError> {
        let frame = self.inner.next_frame();
        self.shared
            .reconnects
            .store(self.inner.reconnects(), Ordering::Relaxed);
        frame
    }

    fn name(&self) -> String {
        self.inner.name()
    }

    fn ended_early(&self) -> Option<String> {
        self.inner.ended_early()
    }

    fn reconnects(&self) -> u64 {
        self.inner.reconnects()
    }
}

struct TimedDetector {
    inner: Box<dyn FrameDetector>,
    shared: Arc<Shared>,
}

impl FrameDetector for TimedDetector {
    fn detect_batch(
        &mut self,
        frames: &[Frame],
    ) -> Result<Vec<Vec<traffic_detect::Detection>>, DetectorError> {
        let t0 = Instant::now();
        let out = self.inner.detect_batch(frames);
        self.shared
            .detector_nanos
            .fetch_add(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
        out
    }

    fn batch_size(&self) -> usize {
        self.inner.batch_size()
    }

    fn name(&self) -> String {
        self.inner.name()
    }

    fn shared_load(&mut self) -> Option<f64> {
        self.inner.shared_load()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_token_must_be_long_and_url_safe() {
        assert!(check_token("0123456789abcdef").is_ok());
        assert!(matches!(check_token("short"), Err(ServeError::BadToken(_))));
        assert!(matches!(
            check_token("0123456789abcdef&x=1"),
            Err(ServeError::BadToken(_))
        ));
    }
}
