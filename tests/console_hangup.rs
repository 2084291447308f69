//! The console when its terminal goes away (sshd closing the pty of a dropped session), and
//! when a signal stops it: radloc exits within 2 s with its log finished, holding the
//! latest estimate, and the exit status says whether the survey was cut short.

use std::io::Read;
use std::path::Path;
use std::time::{Duration, Instant};

use portable_pty::{Child, CommandBuilder, MasterPty, PtySize, native_pty_system};
use radloc::tui::events::{Readiness, wait_readable};

struct Console {
    master: Option<Box<dyn MasterPty + Send>>,
    /// The master's reading side (a second descriptor: the terminal hangs up only once both
    /// are closed).
    reader: Option<Box<dyn Read + Send>>,
    child: Box<dyn Child + Send + Sync>,
    seen: String,
    _dir: tempfile::TempDir,
    log: std::path::PathBuf,
}

impl Console {
    /// `radloc replay` of the Fig. 5 mission at `speed` in an 80x24 pty.
    fn start(speed: &str) -> Console {
        let pair = native_pty_system()
            .openpty(PtySize {
                rows: 24,
                cols: 80,
                pixel_width: 0,
                pixel_height: 0,
            })
            .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("run.mcap");
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut cmd = CommandBuilder::new(env!("CARGO_BIN_EXE_radloc"));
        cmd.args([
            "replay",
            root.join("missions/fig5-three-sources.toml")
                .to_str()
                .unwrap(),
            "--log",
            log.to_str().unwrap(),
            "--speed",
            speed,
        ]);
        cmd.cwd(dir.path());
        cmd.env("TERM", "xterm-256color");
        let child = pair.slave.spawn_command(cmd).unwrap();
        drop(pair.slave);
        let reader = pair.master.try_clone_reader().unwrap();
        Console {
            reader: Some(reader),
            master: Some(pair.master),
            child,
            seen: String::new(),
            _dir: dir,
            log,
        }
    }

    /// Read what the console wrote for `how_long` (it must be read, or its writes block).
    fn pump(&mut self, how_long: Duration) {
        let end = Instant::now() + how_long;
        while Instant::now() < end {
            self.read_some();
        }
    }

    fn read_some(&mut self) {
        let (Some(master), Some(reader)) = (self.master.as_ref(), self.reader.as_mut()) else {
            return;
        };
        let fd = master.as_raw_fd().expect("a unix pty");
        // SAFETY: `fd` is the master's, which lives in `self.master` for this whole call.
        let fd = unsafe { std::os::fd::BorrowedFd::borrow_raw(fd) };
        if wait_readable(&fd, Duration::from_millis(50)).unwrap() == Readiness::Readable {
            let mut buf = [0u8; 65536];
            if let Ok(n) = reader.read(&mut buf) {
                self.seen.push_str(&String::from_utf8_lossy(&buf[..n]));
            }
        }
    }

    /// Read the terminal until it has shown `needle`.
    fn wait_for(&mut self, needle: &str) {
        let deadline = Instant::now() + Duration::from_secs(90);
        while !self.seen.contains(needle) {
            assert!(Instant::now() < deadline, "never showed {needle:?}");
            self.read_some();
        }
    }

    /// Close the terminal, as sshd does when the session drops.
    fn hang_up(&mut self) {
        self.reader.take();
        self.master.take();
    }

    /// Wait for the process to end; its exit code and how long it took.
    fn wait_exit(&mut self, limit: Duration) -> (u32, Duration) {
        let started = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return (status.exit_code(), started.elapsed());
            }
            if started.elapsed() > limit {
                let _ = self.child.kill();
                panic!("radloc still ran {limit:?} after the terminal went away");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// `wait_exit` for a console whose terminal is still open: keep reading it.
    fn wait_exit_reading(&mut self, limit: Duration) -> (u32, Duration) {
        let started = Instant::now();
        while started.elapsed() < limit {
            if let Some(status) = self.child.try_wait().unwrap() {
                return (status.exit_code(), started.elapsed());
            }
            self.read_some();
        }
        let _ = self.child.kill();
        panic!("radloc still ran {limit:?} after the signal");
    }

    fn pid(&self) -> i32 {
        self.child.process_id().unwrap() as i32
    }

    /// Sources in the log's last `/estimator/resolved`; the log must be finished.
    fn resolved_in_log(&self) -> usize {
        self.resolved_on_disk(true)
    }

    /// The same, read from the file as it stands (`finished`: and it must be finished).
    fn resolved_on_disk(&self, finished: bool) -> usize {
        let log = radloc::log::reader::read_log(&self.log, &|t| t == "/estimator/resolved")
            .expect("the log reads");
        assert!(
            log.complete || !finished,
            "the log was finished: {:?}",
            log.stopped
        );
        let last = log
            .messages
            .iter()
            .rev()
            .find(|m| m.topic == "/estimator/resolved")
            .expect("the log holds an estimate");
        let v: serde_json::Value = serde_json::from_slice(&last.data).unwrap();
        v["sources"].as_array().map_or(0, Vec::len)
    }
}

#[test]
fn closing_the_terminal_after_the_survey_finishes_the_log_and_exits_at_once() {
    let mut console = Console::start("0");
    console.wait_for("DONE");
    assert_eq!(
        console.resolved_on_disk(false),
        3,
        "the result is in the log as soon as it is made, not at quit"
    );
    console.hang_up();
    let (code, took) = console.wait_exit(Duration::from_secs(10));
    assert!(took < Duration::from_secs(2), "exit took {took:?}");
    assert_eq!(code, 0, "the survey was done: nothing was cut short");
    assert_eq!(console.resolved_in_log(), 3);
}

#[test]
fn closing_the_terminal_mid_survey_finishes_the_log_with_the_latest_estimate() {
    let mut console = Console::start("20");
    console.wait_for("REPLAY");
    console.pump(Duration::from_millis(1500));
    console.hang_up();
    let (code, took) = console.wait_exit(Duration::from_secs(10));
    assert!(took < Duration::from_secs(2), "exit took {took:?}");
    assert_eq!(code, 130, "cut short");
    // An estimate is made on the readings taken, though no time step had ended.
    console.resolved_in_log();
}

#[test]
fn sigterm_with_the_terminal_open_finishes_the_log_and_says_the_run_was_cut_short() {
    let mut console = Console::start("20");
    console.wait_for("REPLAY");
    console.pump(Duration::from_millis(500));
    let ok = std::process::Command::new("kill")
        .args(["-TERM", &console.pid().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
    let (code, took) = console.wait_exit_reading(Duration::from_secs(10));
    assert!(took < Duration::from_secs(2), "exit took {took:?}");
    assert_eq!(code, 130);
    console.resolved_in_log();
}
