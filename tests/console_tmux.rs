//! The console end to end: the real binary in a real terminal (tmux), keys pressed, quit,
//! and the terminal restored. `.ci/run` installs tmux.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

struct Tmux {
    socket: String,
    dir: tempfile::TempDir,
}

impl Tmux {
    /// Start `radloc replay` on a copy of the Fig. 5 mission in a 110x32 tmux pane.
    fn start(name: &str, extra: &str) -> Tmux {
        Tmux::start_with(name, "replay", "missions/fig5-three-sources.toml", extra)
    }

    /// Start `radloc SUBCOMMAND <copy of MISSION> EXTRA` in a 110x32 tmux pane.
    fn start_with(name: &str, subcommand: &str, mission_file: &str, extra: &str) -> Tmux {
        Tmux::start_sized(name, subcommand, mission_file, extra, (110, 32))
    }

    /// The same in a tmux window of `size` (its status bar takes a row of it).
    fn start_sized(
        name: &str,
        subcommand: &str,
        mission_file: &str,
        extra: &str,
        size: (u16, u16),
    ) -> Tmux {
        let dir = tempfile::tempdir().unwrap();
        let mission = dir.path().join("console-e2e.toml");
        std::fs::copy(
            Path::new(env!("CARGO_MANIFEST_DIR")).join(mission_file),
            &mission,
        )
        .unwrap();
        let socket = format!("radloc-test-{}-{name}", std::process::id());
        let status = dir.path().join("status");
        let stty = dir.path().join("stty");
        let script = format!(
            "{} {subcommand} {} {extra}; echo $? > {}; stty -a > {}; sleep 60",
            env!("CARGO_BIN_EXE_radloc"),
            mission.display(),
            status.display(),
            stty.display()
        );
        let ok = Command::new("tmux")
            .args([
                "-L",
                &socket,
                "new-session",
                "-d",
                "-x",
                &size.0.to_string(),
                "-y",
                &size.1.to_string(),
                &script,
            ])
            .env_remove("NO_COLOR")
            .status()
            .expect("tmux is installed (.ci/run installs it)");
        assert!(ok.success());
        Tmux { socket, dir }
    }

    fn screen(&self) -> String {
        let out = Command::new("tmux")
            .args(["-L", &self.socket, "capture-pane", "-p"])
            .output()
            .unwrap();
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    fn keys(&self, keys: &[&str]) {
        for k in keys {
            Command::new("tmux")
                .args(["-L", &self.socket, "send-keys", k])
                .status()
                .unwrap();
            std::thread::sleep(Duration::from_millis(300));
        }
    }

    fn wait_screen(&self, needle: &str) -> String {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let s = self.screen();
            if s.contains(needle) || Instant::now() > deadline {
                return s;
            }
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    fn file(&self, name: &str) -> Option<String> {
        let deadline = Instant::now() + Duration::from_secs(30);
        let path: PathBuf = self.dir.path().join(name);
        while Instant::now() < deadline {
            if let Ok(s) = std::fs::read_to_string(&path)
                && !s.is_empty()
            {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        None
    }

    /// Pid of the radloc process of this session.
    fn radloc_pid(&self) -> Option<u32> {
        let mission = self
            .dir
            .path()
            .join("console-e2e.toml")
            .display()
            .to_string();
        std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
            let pid: u32 = e.file_name().to_str()?.parse().ok()?;
            let cmd = std::fs::read(e.path().join("cmdline")).ok()?;
            let cmd = String::from_utf8_lossy(&cmd);
            (cmd.starts_with(env!("CARGO_BIN_EXE_radloc")) && cmd.contains(&mission)).then_some(pid)
        })
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = Command::new("tmux")
            .args(["-L", &self.socket, "kill-server"])
            .status();
    }
}

/// radloc exited with `code` and left the terminal as it found it.
fn assert_restored(t: &Tmux, code: &str) {
    let status = t.file("status").expect("radloc exited");
    assert_eq!(status.trim(), code, "exit status");
    let stty = t.file("stty").expect("stty ran");
    assert!(
        stty.contains(" icanon") && stty.contains(" echo"),
        "terminal left in raw mode: {stty}"
    );
}

#[test]
fn operator_watches_sources_resolve_relabels_and_quits_cleanly() {
    let t = Tmux::start("keys", "--speed 0");
    let screen = t.wait_screen("DONE");
    assert!(screen.contains("candidates (3 resolved"), "{screen}");
    // Select the position bandwidth, raise it, relabel, open and close help, quit.
    t.keys(&["Down", "S-Right", "r"]);
    let screen = t.wait_screen("relabel:");
    assert!(
        screen.contains("0.750 m"),
        "bandwidth not changed: {screen}"
    );
    assert!(screen.contains("relabel:"), "{screen}");
    t.keys(&["?"]);
    assert!(t.wait_screen("keys (Esc closes)").contains("relabel now"));
    t.keys(&["Escape", "q"]);
    assert_restored(&t, "0");
}

#[test]
fn sigterm_ends_the_console_and_restores_the_terminal() {
    let t = Tmux::start("sigterm", "--speed 1");
    t.wait_screen("candidates");
    let pid = t.radloc_pid().expect("radloc is running");
    Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status()
        .unwrap();
    // Cut short: the replay had not reached its end.
    assert_restored(&t, "130");
}

#[test]
fn a_live_stream_shows_in_the_console_as_live() {
    use std::io::Write;
    let port = 40000 + (std::process::id() % 20000) as u16;
    let t = Tmux::start_with(
        "live",
        "stream",
        "missions/live-two-sources.toml",
        &format!("--listen tcp://127.0.0.1:{port} --no-log"),
    );
    let screen = t.wait_screen("LIVE waiting for data");
    assert!(screen.contains("LIVE waiting for data"), "{screen}");
    let mut conn = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
    for k in 0..100 {
        let (x, y) = (1.0 + 2.0 * (k % 10) as f64, 1.0 + 2.0 * (k / 10) as f64);
        writeln!(
            conn,
            r#"{{"t": {k}, "x": {x}, "y": {y}, "counts": {}, "pass": 0}}"#,
            5 + (k % 7)
        )
        .unwrap();
    }
    writeln!(conn, "garbage").unwrap();
    drop(conn);
    let screen = t.wait_screen("rd 100 rej 1");
    assert!(screen.contains("rd 100 rej 1"), "{screen}");
    assert!(screen.contains("LIVE"), "{screen}");
    // A live mission asks before it stops.
    t.keys(&["q"]);
    assert!(t.wait_screen("stop the live").contains("stop the live"));
    t.keys(&["y"]);
    assert_restored(&t, "0");
}

#[test]
fn an_80x24_window_inside_tmux_fits_and_the_paused_status_keeps_its_help_hint() {
    let t = Tmux::start_sized(
        "small",
        "replay",
        "missions/fig5-three-sources.toml",
        "--speed 5 --no-log",
        (80, 24),
    );
    let screen = t.wait_screen("REPLAY");
    assert!(!screen.contains("too small"), "{screen}");
    t.keys(&["Space"]);
    let screen = t.wait_screen("PAUSED");
    let status = screen
        .lines()
        .rev()
        .find(|l| l.contains("PAUSED"))
        .unwrap_or("");
    assert!(status.trim_end().ends_with("? help"), "{screen}");
    assert!(
        screen.contains("status"),
        "the table's status column reads whole: {screen}"
    );
    t.keys(&["q"]);
    assert_restored(&t, "130");
}

#[test]
fn killing_the_tmux_session_finishes_the_log_with_the_result() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("killed.mcap");
    let t = Tmux::start(
        "kill-session",
        &format!("--speed 0 --log {}", log.display()),
    );
    t.wait_screen("DONE");
    let pid = t.radloc_pid().expect("radloc is running");
    Command::new("tmux")
        .args(["-L", &t.socket, "kill-session"])
        .status()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(2);
    while Path::new(&format!("/proc/{pid}")).exists() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        !Path::new(&format!("/proc/{pid}/cmdline")).exists()
            || std::fs::read(format!("/proc/{pid}/cmdline")).is_ok_and(|c| c.is_empty()),
        "radloc outlived its terminal by 2 s"
    );
    let contents = radloc::log::reader::read_log(&log, &|t| t == "/estimator/resolved").unwrap();
    assert!(contents.complete, "{:?}", contents.stopped);
    assert!(
        contents
            .messages
            .iter()
            .any(|m| m.topic == "/estimator/resolved")
    );
}
