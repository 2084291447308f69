//! Inputs of live streams: TCP (robot connections, merged in arrival order, back-pressure
//! through a bounded queue) and UDP (one reading per datagram; dropped and counted when the
//! engine cannot keep up), both served on tokio (`net`), and stdin on a thread of its own.

use std::io::{BufReader, Read};
use std::net::{TcpListener, UdpSocket};
use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};

use super::net::{NetCounters, NetInput, NetOptions, Socket, serve};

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
    /// A connection closed, or stdin ended: cleanly, or on a read error (a connection
    /// reset, bytes with no line end in `MAX_UNTERMINATED_BYTES`), which the report says.
    Closed {
        source: Arc<str>,
        /// The error and the number of the line it cut short.
        failed: Option<(u64, String)>,
    },
    /// Something the event log should say about a connection (refused, timed out).
    Note { source: Arc<str>, text: String },
}

pub struct Inputs {
    pub rx: Receiver<Input>,
    /// What the network listener counted (refusals, time-outs, UDP queue drops).
    pub counters: Arc<NetCounters>,
    /// The network listener; dropping it closes every socket.
    pub net: Option<NetInput>,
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
    let failed = loop {
        match read_bounded_line(&mut reader, &mut buf, MAX_LINE_BYTES) {
            Ok(None) => break None,
            Err(e) => break Some((line + 1, e.to_string())),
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
    };
    let _ = tx.send(Input::Closed { source, failed });
}

/// Start listening.
pub fn start(listen: &Listen, options: NetOptions) -> anyhow::Result<Inputs> {
    let (tx, rx) = sync_channel(QUEUE);
    let (bound, socket, udp_inode) = match listen {
        Listen::Stdin => {
            std::thread::spawn(move || pump(std::io::stdin().lock(), Arc::from("stdin"), &tx));
            return Ok(Inputs {
                rx,
                counters: Arc::default(),
                net: None,
                bound: "-".into(),
                ends_on_close: true,
                udp_inode: None,
            });
        }
        Listen::Tcp(addr) => {
            let listener = TcpListener::bind(addr)
                .map_err(|e| bad_input(format!("--listen tcp://{addr}: {e}")))?;
            let bound = local_name("tcp", listener.local_addr(), addr);
            (bound, Socket::Tcp(listener), None)
        }
        Listen::Udp(addr) => {
            let socket = UdpSocket::bind(addr)
                .map_err(|e| bad_input(format!("--listen udp://{addr}: {e}")))?;
            let bound = local_name("udp", socket.local_addr(), addr);
            let inode = super::udp_drops::socket_inode(&socket);
            (bound, Socket::Udp(socket), inode)
        }
    };
    let (net, counters) = serve(socket, options, tx)?;
    Ok(Inputs {
        rx,
        counters,
        net: Some(net),
        bound,
        ends_on_close: false,
        udp_inode,
    })
}

/// `tcp://ADDR` of a bound socket (its real port when an ephemeral one was asked for).
fn local_name(scheme: &str, local: std::io::Result<std::net::SocketAddr>, asked: &str) -> String {
    let addr = local
        .map(|a| a.to_string())
        .unwrap_or_else(|_| asked.to_string());
    format!("{scheme}://{addr}")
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

    /// Two lines, then a read error, as a pipe or a device can give.
    struct FailsAfterTwoLines(std::io::Cursor<&'static [u8]>);

    impl Read for FailsAfterTwoLines {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            match self.0.read(buf)? {
                0 => Err(std::io::Error::other("device gone")),
                n => Ok(n),
            }
        }
    }

    #[test]
    fn stdin_that_fails_is_closed_with_the_error_and_the_line_it_cut_short() {
        let (tx, rx) = sync_channel(8);
        let reader = FailsAfterTwoLines(std::io::Cursor::new(b"a\nb\n"));
        pump(reader, Arc::from("stdin"), &tx);
        let got: Vec<Input> = rx.try_iter().collect();
        assert_eq!(got.len(), 3);
        let Input::Closed { source, failed } = &got[2] else {
            panic!("the last input is not the close")
        };
        assert_eq!(&**source, "stdin");
        assert_eq!(failed, &Some((3, "device gone".to_string())));
    }
}
