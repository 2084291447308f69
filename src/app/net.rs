//! Network input on tokio: TCP robot connections and UDP datagrams, served by one
//! single-threaded runtime on its own thread, whatever the number of connections.
//!
//! What the old thread-per-connection listener lacked, each with its named limit:
//! - connections are bounded (`MAX_CONNECTIONS`, lowered to fit the descriptor limit);
//!   one over the bound is closed at once and counted;
//! - a connection silent for `--connection-timeout` is closed and counted;
//! - a failed `accept` (descriptors exhausted) backs off instead of spinning;
//! - with `--token-file`, a connection's first line must be the shared token;
//! - back-pressure as before: a connection is not read while the engine's queue is full.
//!
//! The runtime and every socket close when `NetInput` is dropped, so the descriptors are
//! free again before the report is written.

use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::SyncSender;
use std::time::Duration;

use tokio::io::{AsyncBufReadExt, AsyncRead, BufReader};
use tokio::sync::{Semaphore, mpsc, oneshot};

use super::inputs::{Input, QUEUE};
use crate::error::bad_input;
use crate::readings::file::{LineSplitter, MAX_LINE_BYTES, Split};

/// Robot connections served at once. A survey has a handful of robots; 64 leaves room for a
/// fleet and for reconnects while old sockets linger, and bounds what a flood can hold open.
pub const MAX_CONNECTIONS: usize = 64;

/// Descriptors kept free beyond the connections: the log, the report, the terminal, the
/// runtime's own, and a margin, so the result can always be written.
pub const FD_RESERVE: u64 = 32;

/// A connection silent this long is closed (default of `--connection-timeout`): ten minutes
/// covers a robot parked between passes; a robot gone for longer reconnects.
pub const DEFAULT_CONNECTION_TIMEOUT_S: f64 = 600.0;

/// Time a connection has to send the token line (`--token-file`).
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(5);

/// Wait after a failed `accept` (e.g. EMFILE) before the next: the failure repeats until a
/// descriptor is free, and retrying at once spins a core.
const ACCEPT_BACKOFF: Duration = Duration::from_millis(100);

/// Refused or timed-out connections named in the event log; the rest are only counted.
const NAMED_NOTES: u64 = 10;

/// A token shorter than this is guessable by trying.
pub const MIN_TOKEN_BYTES: usize = 16;
const MAX_TOKEN_BYTES: usize = 4096;

/// The shared secret of `--token-file`.
#[derive(Clone)]
pub struct Token(Vec<u8>);

impl std::fmt::Debug for Token {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Token(..)")
    }
}

impl Token {
    /// Read a token file: its first line, trimmed, at least `MIN_TOKEN_BYTES` long.
    pub fn load(path: &Path) -> anyhow::Result<Token> {
        let name = path.display();
        let meta = std::fs::metadata(path)
            .map_err(|e| bad_input(format!("--token-file {name}: cannot read: {e}")))?;
        if !meta.is_file() || meta.len() > MAX_TOKEN_BYTES as u64 {
            return Err(bad_input(format!(
                "--token-file {name}: not a token file (a regular file of at most {MAX_TOKEN_BYTES} bytes)"
            )));
        }
        let text = std::fs::read(path)
            .map_err(|e| bad_input(format!("--token-file {name}: cannot read: {e}")))?;
        let token = Token::parse(&text).ok_or_else(|| {
            bad_input(format!(
                "--token-file {name}: the token (first line) must be at least {MIN_TOKEN_BYTES} characters without spaces; make one with `head -c 24 /dev/urandom | base64 > {name}`"
            ))
        })?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt as _;
            if meta.permissions().mode() & 0o077 != 0 {
                crate::error::warn(&format!(
                    "--token-file {name} is readable by other users: `chmod 600 {name}`"
                ));
            }
        }
        Ok(token)
    }

    fn parse(text: &[u8]) -> Option<Token> {
        let first = text.split(|&b| b == b'\n').next()?;
        let token = first.trim_ascii();
        (token.len() >= MIN_TOKEN_BYTES && !token.iter().any(|b| b.is_ascii_whitespace()))
            .then(|| Token(token.to_vec()))
    }

    /// Whether a handshake line is the token; the comparison takes the same time wherever
    /// the first difference is, so timing does not reveal a prefix.
    pub fn matches(&self, line: &[u8]) -> bool {
        let line = line.trim_ascii();
        line.len() == self.0.len()
            && line
                .iter()
                .zip(&self.0)
                .fold(0u8, |acc, (a, b)| acc | (a ^ b))
                == 0
    }

    /// The handshake line a client sends.
    pub fn line(&self) -> Vec<u8> {
        let mut line = self.0.clone();
        line.push(b'\n');
        line
    }
}

/// How the listener treats connections.
#[derive(Debug, Clone)]
pub struct NetOptions {
    pub connection_timeout: Duration,
    pub token: Option<Token>,
}

impl Default for NetOptions {
    fn default() -> Self {
        NetOptions {
            connection_timeout: Duration::from_secs_f64(DEFAULT_CONNECTION_TIMEOUT_S),
            token: None,
        }
    }
}

/// What the listener counted, for the report.
#[derive(Debug, Default)]
pub struct NetCounters {
    pub accepted: AtomicU64,
    /// Closed at once: `MAX_CONNECTIONS` were open.
    pub refused_full: AtomicU64,
    /// Closed: no token, or a wrong one, within `HANDSHAKE_TIMEOUT`.
    pub refused_token: AtomicU64,
    /// Closed after `connection_timeout` without a byte.
    pub idle_closed: AtomicU64,
    /// `accept` failures (descriptors exhausted, ...).
    pub accept_errors: AtomicU64,
    /// UDP lines (a datagram each, or a batch's) received but dropped because the engine's
    /// queue was full.
    pub udp_dropped: AtomicU64,
    /// The connection bound in force (`MAX_CONNECTIONS` or lower for the descriptor limit).
    pub max_connections: AtomicU64,
}

impl NetCounters {
    fn notes(&self) -> u64 {
        self.refused_full.load(Ordering::Relaxed)
            + self.refused_token.load(Ordering::Relaxed)
            + self.idle_closed.load(Ordering::Relaxed)
    }

    /// Warnings for the report: every limit that bit, with what to do.
    pub fn warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        let full = get(&self.refused_full);
        if full > 0 {
            out.push(format!(
                "{full} TCP connection{} refused: {} were open already (the bound, from MAX_CONNECTIONS and the descriptor limit); close stale robot connections or raise `ulimit -n`",
                plural(full),
                get(&self.max_connections)
            ));
        }
        let token = get(&self.refused_token);
        if token > 0 {
            out.push(format!(
                "{token} TCP connection{} refused for a missing or wrong token: check the robots' token file, or look for who else is connecting",
                plural(token)
            ));
        }
        let idle = get(&self.idle_closed);
        if idle > 0 {
            out.push(format!(
                "{idle} TCP connection{} closed after --connection-timeout without input: a robot that pauses longer must reconnect, or raise --connection-timeout",
                plural(idle)
            ));
        }
        let accept = get(&self.accept_errors);
        if accept > 0 {
            out.push(format!(
                "accepting a TCP connection failed {accept} time{} (out of file descriptors?): raise `ulimit -n`",
                plural(accept)
            ));
        }
        out
    }
}

fn plural(n: u64) -> &'static str {
    if n == 1 { "" } else { "s" }
}

/// The running listener: dropping it stops the runtime and closes every socket.
pub struct NetInput {
    shutdown: Option<oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for NetInput {
    fn drop(&mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The connection bound under the process's descriptor limit.
fn connection_bound() -> usize {
    let limit = rustix::process::getrlimit(rustix::process::Resource::Nofile).current;
    match limit {
        Some(n) => (n.saturating_sub(FD_RESERVE) as usize).clamp(1, MAX_CONNECTIONS),
        None => MAX_CONNECTIONS,
    }
}

/// Shared state of the serving tasks.
struct Ctx {
    tx: mpsc::Sender<Input>,
    counters: Arc<NetCounters>,
    options: NetOptions,
}

impl Ctx {
    /// Tell the event log, for the first few.
    async fn note(&self, source: &Arc<str>, text: String) {
        if self.counters.notes() <= NAMED_NOTES {
            let _ = self
                .tx
                .send(Input::Note {
                    source: source.clone(),
                    text,
                })
                .await;
        }
    }
}

/// A bound socket to serve.
pub enum Socket {
    Tcp(std::net::TcpListener),
    Udp(std::net::UdpSocket),
}

/// Serve `socket` on a runtime thread; lines go to `out` (blocking: back-pressure).
pub fn serve(
    socket: Socket,
    options: NetOptions,
    out: SyncSender<Input>,
) -> anyhow::Result<(NetInput, Arc<NetCounters>)> {
    let counters = Arc::new(NetCounters::default());
    counters
        .max_connections
        .store(connection_bound() as u64, Ordering::Relaxed);
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| anyhow::anyhow!("cannot start the network runtime: {e}"))?;
    // The engine's queue is a blocking channel; a bridge thread carries lines into it, so
    // a task awaiting room in the async queue is the back-pressure on its connection.
    let (tx, mut rx) = mpsc::channel::<Input>(QUEUE);
    std::thread::Builder::new()
        .name("radloc-net-bridge".into())
        .spawn(move || {
            while let Some(input) = rx.blocking_recv() {
                if out.send(input).is_err() {
                    break;
                }
            }
        })?;
    let (shutdown, stop) = oneshot::channel::<()>();
    let ctx = Arc::new(Ctx {
        tx,
        counters: counters.clone(),
        options,
    });
    let thread = std::thread::Builder::new()
        .name("radloc-net".into())
        .spawn(move || {
            runtime.block_on(async move {
                let serving = async {
                    match socket {
                        Socket::Tcp(l) => accept_loop(l, ctx).await,
                        Socket::Udp(s) => receive_datagrams(s, ctx).await,
                    }
                };
                tokio::select! {
                    _ = serving => {}
                    _ = stop => {}
                }
            });
            // Dropping the runtime here closes every connection and the listener.
        })?;
    Ok((
        NetInput {
            shutdown: Some(shutdown),
            thread: Some(thread),
        },
        counters,
    ))
}

async fn accept_loop(listener: std::net::TcpListener, ctx: Arc<Ctx>) {
    let listener = match listener
        .set_nonblocking(true)
        .and_then(|()| tokio::net::TcpListener::from_std(listener))
    {
        Ok(l) => l,
        Err(e) => {
            crate::error::warn(&format!("the TCP listener failed: {e}"));
            return;
        }
    };
    let slots = Arc::new(Semaphore::new(
        ctx.counters.max_connections.load(Ordering::Relaxed) as usize,
    ));
    loop {
        match listener.accept().await {
            Ok((stream, peer)) => {
                let source: Arc<str> = Arc::from(format!("tcp:{peer}"));
                match slots.clone().try_acquire_owned() {
                    Ok(permit) => {
                        ctx.counters.accepted.fetch_add(1, Ordering::Relaxed);
                        let ctx = ctx.clone();
                        tokio::spawn(async move {
                            serve_connection(stream, source, peer, &ctx).await;
                            drop(permit);
                        });
                    }
                    Err(_) => {
                        drop(stream);
                        ctx.counters.refused_full.fetch_add(1, Ordering::Relaxed);
                        let bound = ctx.counters.max_connections.load(Ordering::Relaxed);
                        ctx.note(&source, format!("refused: {bound} connections open"))
                            .await;
                    }
                }
            }
            Err(_) => {
                ctx.counters.accept_errors.fetch_add(1, Ordering::Relaxed);
                tokio::time::sleep(ACCEPT_BACKOFF).await;
            }
        }
    }
}

/// One line, bounded (see `LineSplitter`): `None` at the end of the connection.
async fn read_line<R: AsyncRead + Unpin>(
    reader: &mut BufReader<R>,
    buf: &mut Vec<u8>,
) -> std::io::Result<Option<Result<(), usize>>> {
    let mut splitter = LineSplitter::new(MAX_LINE_BYTES);
    buf.clear();
    loop {
        let chunk = reader.fill_buf().await?;
        if chunk.is_empty() {
            return Ok(splitter.at_end());
        }
        let (used, split) = splitter.feed(chunk, buf)?;
        reader.consume(used);
        if let Split::Line(line) = split {
            return Ok(Some(line));
        }
    }
}

async fn serve_connection(
    stream: tokio::net::TcpStream,
    source: Arc<str>,
    peer: SocketAddr,
    ctx: &Ctx,
) {
    let mut reader = BufReader::new(stream);
    let mut buf = Vec::new();
    if let Some(token) = &ctx.options.token {
        let handshake = tokio::time::timeout(HANDSHAKE_TIMEOUT, read_line(&mut reader, &mut buf));
        let ok = matches!(handshake.await, Ok(Ok(Some(Ok(()))))) && token.matches(&buf);
        if !ok {
            ctx.counters.refused_token.fetch_add(1, Ordering::Relaxed);
            ctx.note(&source, format!("refused {peer}: no valid token"))
                .await;
            return;
        }
    }
    let mut line = 0u64;
    let mut failed = None;
    loop {
        let next = tokio::time::timeout(
            ctx.options.connection_timeout,
            read_line(&mut reader, &mut buf),
        )
        .await;
        let input = match next {
            Err(_) => {
                ctx.counters.idle_closed.fetch_add(1, Ordering::Relaxed);
                let secs = ctx.options.connection_timeout.as_secs_f64();
                ctx.note(&source, format!("closed after {secs} s without input"))
                    .await;
                break;
            }
            Ok(Ok(None)) => break,
            Ok(Err(e)) => {
                failed = Some((line + 1, e.to_string()));
                break;
            }
            Ok(Ok(Some(Ok(())))) => {
                line += 1;
                Input::Line {
                    source: source.clone(),
                    line,
                    bytes: std::mem::take(&mut buf),
                }
            }
            Ok(Ok(Some(Err(len)))) => {
                line += 1;
                Input::TooLong {
                    source: source.clone(),
                    line,
                    len,
                }
            }
        };
        if ctx.tx.send(input).await.is_err() {
            return;
        }
    }
    let _ = ctx.tx.send(Input::Closed { source, failed }).await;
}

/// A datagram's lines, a reading each; when the queue is full a line is dropped and counted
/// (a UDP sender cannot be held back).
async fn receive_datagrams(socket: std::net::UdpSocket, ctx: Arc<Ctx>) {
    let socket = match socket
        .set_nonblocking(true)
        .and_then(|()| tokio::net::UdpSocket::from_std(socket))
    {
        Ok(s) => s,
        Err(e) => {
            crate::error::warn(&format!("the UDP socket failed: {e}"));
            return;
        }
    };
    let source: Arc<str> = Arc::from("udp");
    let mut buf = vec![0u8; 65_536];
    let mut line = 0u64;
    loop {
        let n = match socket.recv_from(&mut buf).await {
            Ok((n, _)) => n,
            Err(e) => {
                // Said, not retried: an error here is not transient, and a retry would spin.
                let failed = Some((line + 1, e.to_string()));
                let _ = ctx.tx.send(Input::Closed { source, failed }).await;
                return;
            }
        };
        // A datagram may carry several lines (a robot that batches its readings): each is
        // a line of its own, as on TCP. (Taken whole, a batch was one bad JSON line.)
        for part in buf[..n].split_inclusive(|&b| b == b'\n') {
            line += 1;
            let input = Input::Line {
                source: source.clone(),
                line,
                bytes: part.to_vec(),
            };
            match ctx.tx.try_send(input) {
                Ok(()) => {}
                Err(mpsc::error::TrySendError::Full(_)) => {
                    ctx.counters.udp_dropped.fetch_add(1, Ordering::Relaxed);
                }
                Err(mpsc::error::TrySendError::Closed(_)) => return,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_token_must_be_long_and_matches_only_itself() {
        assert!(Token::parse(b"short\n").is_none());
        assert!(Token::parse(b"has a space in it somewhere\n").is_none());
        let t = Token::parse(b"  0123456789abcdefXYZ \nsecond line").unwrap();
        assert!(t.matches(b"0123456789abcdefXYZ\r\n"));
        assert!(!t.matches(b"0123456789abcdefXY"));
        assert!(!t.matches(b"0123456789abcdefXYz"));
        assert!(!t.matches(b""));
        assert_eq!(t.line(), b"0123456789abcdefXYZ\n");
    }

    #[test]
    fn the_connection_bound_leaves_descriptors_for_the_result() {
        let bound = connection_bound();
        assert!((1..=MAX_CONNECTIONS).contains(&bound));
        if let Some(n) = rustix::process::getrlimit(rustix::process::Resource::Nofile).current {
            assert!(bound as u64 + FD_RESERVE <= n.max(FD_RESERVE + 1));
        }
    }
}
