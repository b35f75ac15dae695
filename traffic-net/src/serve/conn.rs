//! The accept loop: at most `max_clients` connections at once (one more is answered 503 and
//! closed), a request head must arrive within `header_timeout` (a client that opens
//! connections and sends its headers a byte at a time cannot hold them), and request heads are
//! small. Each connection is served by hyper with the router; a shutdown stops accepting, asks
//! every connection to close, and waits for them a grace period.

use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::Semaphore;

/// Largest request head (request line and headers); hyper answers 431 beyond it. The longest
/// real request is a browser's GET of a heat map with a token, well under 2 kB.
const MAX_HEAD_BYTES: usize = 16 * 1024;

/// Refusals being sent at once; a flood beyond that is closed without an answer.
const MAX_REFUSING: usize = 16;

/// How long a refused client is given to take the 503.
const REFUSE_TIMEOUT: Duration = Duration::from_secs(2);

const REFUSAL: &[u8] = b"HTTP/1.1 503 Service Unavailable\r\n\
content-type: text/plain; charset=utf-8\r\n\
retry-after: 5\r\n\
connection: close\r\n\
content-length: 34\r\n\
\r\n\
too many clients; try again later\n";

/// The limits of one server.
#[derive(Debug, Clone, Copy)]
pub(super) struct Limits {
    pub(super) max_clients: usize,
    pub(super) header_timeout: Duration,
    /// How long a shutdown waits for connections to close.
    pub(super) grace: Duration,
}

/// Accepts and serves connections until `stop` fires; then closes them (see the module doc).
pub(super) async fn serve(
    listener: TcpListener,
    router: Router,
    limits: Limits,
    stop: tokio::sync::oneshot::Receiver<()>,
) {
    let max_clients = limits.max_clients.clamp(1, Semaphore::MAX_PERMITS);
    let connections = Arc::new(Semaphore::new(max_clients));
    let refusing = Arc::new(Semaphore::new(MAX_REFUSING));
    let (closing_tx, closing_rx) = tokio::sync::watch::channel(false);
    let mut stop = std::pin::pin!(stop);
    loop {
        let stream = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok((stream, _)) => stream,
                Err(e) => {
                    // Out of file descriptors and the like: wait for some to be freed instead
                    // of spinning.
                    log::warn!("live view: accept failed: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    continue;
                }
            },
            _ = &mut stop => break,
        };
        let Ok(permit) = Arc::clone(&connections).try_acquire_owned() else {
            if let Ok(refusal) = Arc::clone(&refusing).try_acquire_owned() {
                tokio::spawn(async move {
                    let _ = tokio::time::timeout(REFUSE_TIMEOUT, refuse(stream)).await;
                    drop(refusal);
                });
            }
            continue;
        };
        let service = TowerToHyperService::new(router.clone());
        let mut closing = closing_rx.clone();
        tokio::spawn(async move {
            let _permit = permit;
            let mut builder = hyper::server::conn::http1::Builder::new();
            builder
                .timer(TokioTimer::new())
                .header_read_timeout(limits.header_timeout)
                .max_buf_size(MAX_HEAD_BYTES);
            let conn = builder.serve_connection(TokioIo::new(stream), service);
            let mut conn = std::pin::pin!(conn);
            tokio::select! {
                _ = conn.as_mut() => return,
                _ = closing.wait_for(|closing| *closing) => conn.as_mut().graceful_shutdown(),
            }
            let _ = conn.await;
        });
    }
    drop(listener);
    closing_tx.send_replace(true);
    // Every permit back: every connection closed.
    let all = u32::try_from(max_clients).unwrap_or(u32::MAX);
    let _ = tokio::time::timeout(limits.grace, connections.acquire_many(all)).await;
}

/// Answers 503 and closes. The request is read (and dropped) after the answer, so the close is
/// not a reset that could destroy the answer before the client reads it.
async fn refuse(mut stream: TcpStream) {
    if stream.write_all(REFUSAL).await.is_err() {
        return;
    }
    let _ = stream.shutdown().await;
    let mut sink = [0u8; 1024];
    while matches!(stream.read(&mut sink).await, Ok(n) if n > 0) {}
}
