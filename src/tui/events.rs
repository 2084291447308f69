//! Key presses and resizes from the real terminal, and noticing when the terminal is gone.
//!
//! crossterm alone cannot be trusted with a terminal that went away: when sshd or tmux
//! closes the pty, reads return end-of-file forever and crossterm 0.29's reader loops on
//! them inside `event::poll` without returning (measured: 40-66 % of a core, never an
//! error), so the console never gets to finish its log. This source looks at the terminal
//! itself first, with `poll(2)`: a hang-up (POLLHUP, POLLERR, POLLNVAL) ends the console
//! before crossterm is asked to read.

use std::io;
use std::os::fd::AsFd;
use std::time::Duration;

use ratatui::crossterm::event::{self, Event};
use rustix::event::{PollFd, PollFlags, Timespec};

use super::EventSource;

/// The error `next` returns when the terminal hung up.
pub fn hangup() -> io::Error {
    io::Error::new(io::ErrorKind::UnexpectedEof, "the terminal hung up")
}

/// What `poll(2)` says of the terminal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Readiness {
    Idle,
    Readable,
    HungUp,
}

/// Wait up to `timeout` for `fd` to become readable or hang up.
pub fn wait_readable<F: AsFd>(fd: &F, timeout: Duration) -> io::Result<Readiness> {
    let mut fds = [PollFd::new(fd, PollFlags::IN)];
    let spec = Timespec {
        tv_sec: timeout.as_secs() as i64,
        tv_nsec: i64::from(timeout.subsec_nanos()) as _,
    };
    match rustix::event::poll(&mut fds, Some(&spec)) {
        Ok(_) => {}
        Err(rustix::io::Errno::INTR) => return Ok(Readiness::Idle),
        Err(e) => return Err(e.into()),
    }
    let got = fds[0].revents();
    Ok(
        if got.intersects(PollFlags::HUP | PollFlags::ERR | PollFlags::NVAL) {
            Readiness::HungUp
        } else if got.contains(PollFlags::IN) {
            Readiness::Readable
        } else {
            Readiness::Idle
        },
    )
}

/// The terminal on stdin (crossterm reads from stdin when it is a terminal, which the
/// console requires: `tui::available`).
pub struct TerminalEvents;

impl TerminalEvents {
    /// An event crossterm already holds or can read without waiting; the terminal is
    /// checked for a hang-up first, so crossterm never reads a dead terminal.
    fn ready_event(&mut self) -> io::Result<Option<Event>> {
        if wait_readable(&io::stdin(), Duration::ZERO)? == Readiness::HungUp {
            return Err(hangup());
        }
        if event::poll(Duration::ZERO)? {
            return event::read().map(Some);
        }
        Ok(None)
    }
}

impl EventSource for TerminalEvents {
    fn next(&mut self, timeout: Duration) -> io::Result<Option<Event>> {
        // Several keys can arrive in one read; crossterm keeps the rest, so ask it first.
        if let Some(e) = self.ready_event()? {
            return Ok(Some(e));
        }
        match wait_readable(&io::stdin(), timeout)? {
            Readiness::HungUp => Err(hangup()),
            // Idle still asks crossterm: a resize arrives as a signal, not as input.
            Readiness::Readable | Readiness::Idle => self.ready_event(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;
    use std::os::unix::net::UnixStream;

    #[test]
    fn a_closed_peer_reads_as_a_hang_up_and_data_as_readable() {
        let (mut a, b) = UnixStream::pair().unwrap();
        assert_eq!(
            wait_readable(&b, Duration::from_millis(10)).unwrap(),
            Readiness::Idle
        );
        a.write_all(b"q").unwrap();
        assert_eq!(
            wait_readable(&b, Duration::from_millis(10)).unwrap(),
            Readiness::Readable
        );
        drop(a);
        assert_eq!(
            wait_readable(&b, Duration::from_millis(10)).unwrap(),
            Readiness::HungUp
        );
    }
}
