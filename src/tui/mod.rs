//! The mission console: a ratatui TUI over an engine session.
//!
//! The main loop is generic over the ratatui backend (tests drive it with `TestBackend`
//! and scripted keys); rendering is a pure function of the latest engine view and the UI
//! state. The screen is redrawn at most `fps` times a second, and only when the view or
//! the UI state changed, so an idle console sends nothing over a slow SSH link.

pub mod app;
pub mod events;
pub mod keymap;
pub mod map;
pub mod panels;
pub mod state;
pub mod testing;
pub mod theme;

use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use ratatui::Terminal;
use ratatui::backend::{Backend, CrosstermBackend};
use ratatui::crossterm::event::{Event, KeyEventKind};
use ratatui::crossterm::{cursor, execute, terminal};

use crate::app::session::{Command, Session};
use app::App;
use state::UiState;
use theme::{MarkerKind, Theme, ThemeKind};

/// Console settings from the command line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TuiOptions {
    pub fps: f64,
    pub theme: ThemeKind,
    pub marker: MarkerKind,
}

/// Where key presses and resizes come from.
pub trait EventSource {
    /// The next event, waiting at most `timeout`.
    fn next(&mut self, timeout: Duration) -> std::io::Result<Option<Event>>;
}

/// Why the console ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LoopEnd {
    /// The operator quit.
    #[default]
    Quit,
    /// SIGINT, SIGTERM or SIGHUP.
    Signal,
    /// The terminal went away (end of file, an error reading or writing it): a dropped SSH
    /// session, a killed tmux.
    HangUp,
}

impl LoopEnd {
    /// Why a console run counts as cut short, if it does: a signal or a hang-up before the
    /// survey's end; the operator's quit before a replay's end (a live survey over the
    /// network ends by quitting). A survey that was done loses nothing to a hang-up.
    pub fn cut_short(self, completed: bool, live: bool) -> Option<&'static str> {
        match self {
            _ if completed => None,
            LoopEnd::Signal => Some("stopped by a signal"),
            LoopEnd::HangUp => Some("the terminal hung up"),
            LoopEnd::Quit if live => None,
            LoopEnd::Quit => Some("quit before the survey's end"),
        }
    }
}

/// What the loop measured, and how it ended.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LoopStats {
    pub frames: u64,
    /// Mean time to build and flush a frame (milliseconds).
    pub mean_frame_ms: f64,
    pub end: LoopEnd,
}

/// Run the console until the operator quits or `stop` is raised (a signal).
pub fn run_loop<B: Backend, E: EventSource>(
    terminal: &mut Terminal<B>,
    session: &Session,
    ui: &mut UiState,
    theme: &Theme,
    fps_cap: f64,
    events: &mut E,
    stop: &AtomicBool,
) -> anyhow::Result<LoopStats> {
    let frame = Duration::from_secs_f64(1.0 / fps_cap.clamp(1.0, 120.0));
    let mut last_version = u64::MAX;
    let mut dirty = true;
    let mut last_draw: Option<Instant> = None;
    let (mut frames, mut frame_time) = (0u64, Duration::ZERO);
    let (mut window_start, mut window_frames, mut fps) = (Instant::now(), 0u32, 0.0);
    let end = loop {
        if stop.load(Ordering::Relaxed) {
            break LoopEnd::Signal;
        }
        let (version, view) = session.latest();
        dirty |= version != last_version;
        let due = last_draw.is_none_or(|t| t.elapsed() >= frame);
        if dirty && due {
            let started = Instant::now();
            // A terminal that cannot be written to is gone: finish, do not fail.
            let drawn = terminal.draw(|f| {
                f.render_widget(
                    &App {
                        view: &view,
                        ui,
                        theme,
                        fps,
                    },
                    f.area(),
                )
            });
            if drawn.is_err() {
                break LoopEnd::HangUp;
            }
            frame_time += started.elapsed();
            frames += 1;
            window_frames += 1;
            last_draw = Some(Instant::now());
            last_version = version;
            dirty = false;
        }
        if window_start.elapsed() >= Duration::from_secs(1) {
            fps = f64::from(window_frames) / window_start.elapsed().as_secs_f64();
            window_start = Instant::now();
            window_frames = 0;
        }
        // Idle: wake ten times a second to look for a new view; nothing is drawn unless it changed.
        let timeout = if dirty {
            last_draw.map_or(Duration::ZERO, |t| frame.saturating_sub(t.elapsed()))
        } else {
            Duration::from_millis(100)
        };
        let Ok(event) = events.next(timeout) else {
            break LoopEnd::HangUp;
        };
        match event {
            Some(Event::Key(key)) if key.kind != KeyEventKind::Release => {
                for cmd in ui.handle_key(key, &view) {
                    session.send(cmd);
                }
                dirty = true;
            }
            Some(Event::Resize(..)) => dirty = true,
            Some(Event::Mouse(m))
                if m.kind
                    == ratatui::crossterm::event::MouseEventKind::Down(
                        ratatui::crossterm::event::MouseButton::Left,
                    ) =>
            {
                let size = terminal.size().unwrap_or_default();
                let areas = app::Areas::of(
                    ratatui::layout::Rect::new(0, 0, size.width, size.height),
                    ui,
                );
                ui.click(m.column, m.row, &view, &areas);
                dirty = true;
            }
            _ => {}
        }
        if ui.quit {
            break LoopEnd::Quit;
        }
    };
    session.send(Command::Quit);
    let mean_frame_ms = if frames > 0 {
        frame_time.as_secs_f64() * 1e3 / frames as f64
    } else {
        0.0
    };
    Ok(LoopStats {
        frames,
        mean_frame_ms,
        end,
    })
}

/// Mouse button reports on, in SGR encoding; and off again.
const MOUSE_ON: &str = "\x1b[?1000h\x1b[?1006h";
const MOUSE_OFF: &str = "\x1b[?1006l\x1b[?1000l";

/// Put the terminal back as it was: raw mode off, main screen, cursor shown. Errors are
/// ignored: after SIGHUP there is no terminal left to restore.
fn restore_terminal() {
    let _ = std::io::Write::write_all(&mut std::io::stdout(), MOUSE_OFF.as_bytes());
    let _ = terminal::disable_raw_mode();
    let _ = execute!(
        std::io::stdout(),
        terminal::LeaveAlternateScreen,
        cursor::Show
    );
}

/// Restores the terminal when dropped, however the console ends.
struct TerminalGuard;

impl TerminalGuard {
    fn enter() -> anyhow::Result<TerminalGuard> {
        terminal::enable_raw_mode().context("entering raw mode")?;
        let guard = TerminalGuard;
        execute!(
            std::io::stdout(),
            terminal::EnterAlternateScreen,
            cursor::Hide
        )
        .context("entering the alternate screen")?;
        // Clicks only (X10 press reports, SGR encoded): crossterm's EnableMouseCapture also
        // asks for every mouse motion, a stream of reports over a slow SSH link.
        let _ = std::io::Write::write_all(&mut std::io::stdout(), MOUSE_ON.as_bytes());
        Ok(guard)
    }
}

impl Drop for TerminalGuard {
    fn drop(&mut self) {
        restore_terminal();
    }
}

/// A terminal without colour or braille glyphs (`TERM` dumb, vt100-class, ansi): the
/// console draws without colour and with dots.
pub fn plain_terminal(term: Option<&str>) -> bool {
    term.is_some_and(|t| t == "dumb" || t == "ansi" || t.starts_with("vt1") || t.starts_with("vt2"))
}

/// Whether the console can run here: stdout and stdin are terminals.
pub fn available() -> bool {
    std::io::stdout().is_terminal() && std::io::stdin().is_terminal()
}

/// Run the console on the real terminal. The terminal is restored on quit, on error, on
/// panic, and on SIGTERM, SIGHUP and SIGINT.
pub fn run(session: &Session, opts: &TuiOptions) -> anyhow::Result<LoopStats> {
    let no_color = std::env::var_os("NO_COLOR").is_some_and(|v| !v.is_empty());
    let term = std::env::var("TERM").ok();
    let plain = plain_terminal(term.as_deref());
    let marker = if plain { MarkerKind::Dot } else { opts.marker };
    let theme = Theme::new(opts.theme, marker, no_color || plain);
    let stop = crate::app::signals::stop_flag()?;
    let _watchdog = crate::app::signals::Watchdog::arm(stop.clone(), session.closer());
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        restore_terminal();
        previous(info);
    }));
    let _guard = TerminalGuard::enter()?;
    let mut terminal =
        Terminal::new(CrosstermBackend::new(std::io::stdout())).context("opening the terminal")?;
    let mut ui = UiState::default();
    let stats = run_loop(
        &mut terminal,
        session,
        &mut ui,
        &theme,
        opts.fps,
        &mut events::TerminalEvents,
        &stop,
    );
    // ratatui's Terminal shows the cursor when dropped and `eprintln!`s when it cannot,
    // which panics on a terminal that hung up. The guard restores the cursor instead.
    std::mem::forget(terminal);
    stats
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::backend::TestBackend;
    use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
    use std::collections::VecDeque;

    /// Keys to press, each after a pause so the engine can publish in between.
    struct Script(VecDeque<Option<Event>>);

    impl EventSource for Script {
        fn next(&mut self, timeout: Duration) -> std::io::Result<Option<Event>> {
            std::thread::sleep(timeout.min(Duration::from_millis(20)));
            Ok(self.0.pop_front().flatten())
        }
    }

    fn press(c: KeyCode) -> Option<Event> {
        Some(Event::Key(KeyEvent::new(c, KeyModifiers::NONE)))
    }

    #[test]
    fn the_loop_draws_takes_keys_and_quits() {
        let session = Session::start_replay(testing::replay_setup(f64::INFINITY));
        let backend = TestBackend::new(100, 30);
        let mut terminal = Terminal::new(backend).unwrap();
        let theme = Theme::new(ThemeKind::Default, MarkerKind::Braille, false);
        let mut ui = UiState::default();
        let mut keys: VecDeque<Option<Event>> = std::iter::repeat_with(|| None).take(40).collect();
        keys.extend([
            press(KeyCode::Char('?')),
            None,
            press(KeyCode::Esc),
            press(KeyCode::Char('r')),
            None,
            None,
            press(KeyCode::Char('q')),
        ]);
        let stop = AtomicBool::new(false);
        let stats = run_loop(
            &mut terminal,
            &session,
            &mut ui,
            &theme,
            30.0,
            &mut Script(keys),
            &stop,
        )
        .unwrap();
        assert!(ui.quit);
        assert!(stats.frames >= 2);
        let screen = terminal.backend().to_string();
        assert!(screen.contains("candidates"), "{screen}");
        assert!(screen.contains("REPLAY"), "{screen}");
        let engine = session.finish().unwrap();
        assert!(
            engine.stats().estimates >= 2,
            "relabel ran: {:?}",
            engine.stats()
        );
    }

    #[test]
    fn dumb_and_vt100_terminals_get_a_plain_console() {
        for t in ["dumb", "vt100", "vt220", "ansi"] {
            assert!(plain_terminal(Some(t)), "{t}");
        }
        for t in ["xterm-256color", "screen", "tmux-256color", "linux"] {
            assert!(!plain_terminal(Some(t)), "{t}");
        }
        assert!(!plain_terminal(None));
    }

    #[test]
    fn signals_hang_ups_and_an_early_replay_quit_cut_a_run_short() {
        assert!(LoopEnd::Signal.cut_short(false, true).is_some());
        assert!(LoopEnd::HangUp.cut_short(false, false).is_some());
        assert!(LoopEnd::Quit.cut_short(false, false).is_some());
        assert_eq!(LoopEnd::HangUp.cut_short(true, false), None);
        assert_eq!(LoopEnd::Quit.cut_short(true, false), None);
        assert_eq!(LoopEnd::Quit.cut_short(false, true), None);
    }

    /// A terminal whose reads fail is gone: the loop ends as a hang-up, not as an error.
    struct DeadTerminal;

    impl EventSource for DeadTerminal {
        fn next(&mut self, _: Duration) -> std::io::Result<Option<Event>> {
            Err(events::hangup())
        }
    }

    #[test]
    fn a_terminal_that_hangs_up_ends_the_loop_as_a_hang_up() {
        let session = Session::start_replay(testing::replay_setup(1.0));
        let mut terminal = Terminal::new(TestBackend::new(80, 24)).unwrap();
        let theme = Theme::new(ThemeKind::Default, MarkerKind::Braille, true);
        let stats = run_loop(
            &mut terminal,
            &session,
            &mut UiState::default(),
            &theme,
            30.0,
            &mut DeadTerminal,
            &AtomicBool::new(false),
        )
        .unwrap();
        assert_eq!(stats.end, LoopEnd::HangUp);
        assert!(session.finish().is_some());
    }

    #[test]
    fn a_raised_stop_flag_ends_the_loop() {
        let session = Session::start_replay(testing::replay_setup(1.0));
        let mut terminal = Terminal::new(TestBackend::new(80, 24)).unwrap();
        let theme = Theme::new(ThemeKind::Default, MarkerKind::Braille, true);
        let stop = AtomicBool::new(true);
        let stats = run_loop(
            &mut terminal,
            &session,
            &mut UiState::default(),
            &theme,
            30.0,
            &mut Script(VecDeque::new()),
            &stop,
        )
        .unwrap();
        assert_eq!(stats.frames, 0);
        assert_eq!(stats.end, LoopEnd::Signal);
        assert!(session.finish().is_some());
    }
}
