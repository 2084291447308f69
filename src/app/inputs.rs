//! Input threads for live streams: TCP (any number of robot connections, merged in arrival
//! order, back-pressure through a bounded queue), UDP (one reading per datagram; dropped and
//! counted when the engine cannot keep up), and stdin.

use std::io::{BufReader, Read};
use std::net::{TcpListener, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};

use crate::error::bad_input;
use crate::readings::file::{MAX_LINE_BYTES, read_bounded_line};

/// Lines waiting for the engine at most (per stream, all sources together).
pub const QUEUE: usize = 4096;

/// `--listen`.
#[derive(Debug, Clone, PartialEq)]
pub enum Listen {
    Tcp(String),
    Udp(String),
    Stdin,
}

pub fn parse_listen(spec: &str) -> anyhow::Result<Listen> {
    if spec == "-" {
        return Ok(Listen::Stdin);
    }
    match spec.split_once("://") {
        Some(("tcp", addr)) if !addr.is_empty() => Ok(Listen::Tcp(addr.to_string())),
        Some(("udp", addr)) if !addr.is_empty() => Ok(Listen::Udp(addr.to_string())),
        _ => Err(bad_input(format!(
            "--listen `{spec}`: expected tcp://HOST:PORT, udp://HOST:PORT or -"
        ))),
    }
}

/// What the input threads deliver.
#[derive(Debug)]
pub enum Input {
    Line {
        source: Arc<str>,
        line: u64,
        bytes: Vec<u8>,
    },
    TooLong {
        source: Arc<str>,
        line: u64,
        len: usize,
    },
    /// A connection closed, or stdin ended.
    Closed { source: Arc<str> },
}

pub struct Inputs {
    pub rx: Receiver<Input>,
    /// UDP datagrams dropped because the queue was full.
    pub dropped: Arc<AtomicU64>,
    /// The bound address (for an ephemeral port), as `tcp://...` or `udp://...`.
    pub bound: String,
    /// The stream ends with this source (stdin).
    pub ends_on_close: bool,
    /// A UDP listener's socket inode, for the kernel's drop count (`udp_drops`).
    pub udp_inode: Option<u64>,
}

/// Read lines from `reader` into the queue until it ends; blocking sends hold the producer
/// back when the engine is behind (back-pressure).
fn pump<R: Read>(reader: R, source: Arc<str>, tx: &SyncSender<Input>) {
    let mut reader = BufReader::new(reader);
    let mut buf = Vec::new();
    let mut line = 0u64;
    loop {
        match read_bounded_line(&mut reader, &mut buf, MAX_LINE_BYTES) {
            Ok(None) | Err(_) => break,
            Ok(Some(Ok(()))) => {
                line += 1;
                if tx
                    .send(Input::Line {
                        source: source.clone(),
                        line,
                        bytes: std::mem::take(&mut buf),
                    })
                    .is_err()
                {
                    return;
                }
            }
            Ok(Some(Err(len))) => {
                line += 1;
                if tx
                    .send(Input::TooLong {
                        source: source.clone(),
                        line,
                        len,
                    })
                    .is_err()
                {
                    return;
                }
            }
        }
    }
    let _ = tx.send(Input::Closed { source });
}

/// Start listening.
pub fn start(listen: &Listen) -> anyhow::Result<Inputs> {
    let (tx, rx) = sync_channel(QUEUE);
    let dropped = Arc::new(AtomicU64::new(0));
    match listen {
        Listen::Stdin => {
            std::thread::spawn(move || pump(std::io::stdin().lock(), Arc::from("stdin"), &tx));
            Ok(Inputs {
                rx,
                dropped,
                bound: "-".into(),
                ends_on_close: true,
                udp_inode: None,
            })
        }
        Listen::Tcp(addr) => {
            let listener = TcpListener::bind(addr)
                .map_err(|e| bad_input(format!("--listen tcp://{addr}: {e}")))?;
            let bound = format!(
                "tcp://{}",
                listener
                    .local_addr()
                    .map(|a| a.to_string())
                    .unwrap_or_else(|_| addr.clone())
            );
            std::thread::spawn(move || {
                for stream in listener.incoming().flatten() {
                    let source: Arc<str> = Arc::from(format!(
                        "tcp:{}",
                        stream
                            .peer_addr()
                            .map(|a| a.to_string())
                            .unwrap_or_default()
                    ));
                    let tx = tx.clone();
                    std::thread::spawn(move || pump(stream, source, &tx));
                }
            });
            Ok(Inputs {
                rx,
                dropped,
                bound,
                ends_on_close: false,
                udp_inode: None,
            })
        }
        Listen::Udp(addr) => {
            let socket = UdpSocket::bind(addr)
                .map_err(|e| bad_input(format!("--listen udp://{addr}: {e}")))?;
            let bound = format!(
                "udp://{}",
                socket
                    .local_addr()
                    .map(|a| a.to_string())
                    .unwrap_or_else(|_| addr.clone())
            );
            let counter = dropped.clone();
            let udp_inode = super::udp_drops::socket_inode(&socket);
            std::thread::spawn(move || {
                let source: Arc<str> = Arc::from("udp");
                let mut buf = vec![0u8; 65_536];
                let mut line = 0u64;
                while let Ok((n, _)) = socket.recv_from(&mut buf) {
                    line += 1;
                    let bytes = buf[..n].to_vec();
                    match tx.try_send(Input::Line {
                        source: source.clone(),
                        line,
                        bytes,
                    }) {
                        Ok(()) => {}
                        Err(TrySendError::Full(_)) => {
                            counter.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(TrySendError::Disconnected(_)) => break,
                    }
                }
            });
            Ok(Inputs {
                rx,
                dropped,
                bound,
                ends_on_close: false,
                udp_inode,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn listen_specs_parse_and_bad_ones_are_refused() {
        assert_eq!(
            parse_listen("tcp://127.0.0.1:9000").unwrap(),
            Listen::Tcp("127.0.0.1:9000".into())
        );
        assert_eq!(
            parse_listen("udp://0.0.0.0:1").unwrap(),
            Listen::Udp("0.0.0.0:1".into())
        );
        assert_eq!(parse_listen("-").unwrap(), Listen::Stdin);
        assert!(parse_listen("http://x").is_err());
        assert!(parse_listen("tcp://").is_err());
    }
}
