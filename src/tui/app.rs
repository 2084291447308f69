//! The whole screen as a pure function of state: `impl Widget for &App`.

use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::text::Line;
use ratatui::widgets::{Paragraph, Widget, Wrap};

use super::map::MapWidget;
use super::panels;
use super::state::{PARAMS, UiState};
use super::theme::Theme;
use crate::app::view::EngineView;

/// Smallest screen the layout fits.
pub const MIN_WIDTH: u16 = 80;
/// 23: an 80x24 terminal inside tmux, whose status bar takes a row.
pub const MIN_HEIGHT: u16 = 23;

/// Where each panel goes on a screen of `area`: one function for drawing and for mouse hits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Areas {
    pub map: Rect,
    pub candidates: Rect,
    pub params: Rect,
    pub events: Rect,
    pub status: Rect,
}

impl Areas {
    pub fn of(area: Rect, ui: &UiState) -> Areas {
        let events_rows = match area.height {
            36.. => 8,
            24.. => 5,
            _ => 4,
        };
        let [main, events, status] = Layout::vertical([
            Constraint::Min(10),
            Constraint::Length(events_rows),
            Constraint::Length(1),
        ])
        .areas(area);
        let side_width = if area.width >= 120 { 48 } else { 44 };
        let [map, side] =
            Layout::horizontal([Constraint::Min(30), Constraint::Length(side_width)]).areas(main);
        // The parameter panel grows by the operator's message (a refused value) so that it
        // is never cut off: at 80x24 the eight parameters fill the panel exactly.
        let message_rows = ui
            .message
            .as_ref()
            .map_or(0, |m| (m.len() as u16).div_ceil(side_width - 2).min(3));
        let [candidates, params] = Layout::vertical([
            Constraint::Min(4),
            Constraint::Length(PARAMS.len() as u16 + 2 + message_rows),
        ])
        .areas(side);
        Areas {
            map,
            candidates,
            params,
            events,
            status,
        }
    }
}

pub struct App<'a> {
    pub view: &'a EngineView,
    pub ui: &'a UiState,
    pub theme: &'a Theme,
    /// Frames drawn per second, for the status line.
    pub fps: f64,
}

impl Widget for &App<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        if area.width < MIN_WIDTH || area.height < MIN_HEIGHT {
            let text = format!(
                "terminal too small: radloc needs {MIN_WIDTH}x{MIN_HEIGHT}, this one is {}x{}. Enlarge it, or press q to quit.",
                area.width, area.height
            );
            Paragraph::new(Line::raw(text))
                .wrap(Wrap { trim: true })
                .render(area, buf);
            return;
        }
        let areas = Areas::of(area, self.ui);
        let Areas {
            map,
            candidates: cands,
            params,
            events,
            status,
        } = areas;
        MapWidget {
            view: self.view,
            ui: self.ui,
            theme: self.theme,
        }
        .render(map, buf);
        panels::candidates(self.view, self.ui, self.theme, cands, buf);
        panels::params(self.view, self.ui, self.theme, params, buf);
        panels::events(self.view, self.theme, events, buf);
        panels::status(self.view, self.theme, self.fps, status, buf);
        if self.ui.event_log.is_some() {
            let [log, _] =
                Layout::vertical([Constraint::Min(3), Constraint::Length(1)]).areas(area);
            panels::event_log(self.view, self.ui, self.theme, log, buf);
        }
        if self.ui.detail {
            panels::detail(self.view, self.ui, self.theme, area, buf);
        }
        if self.ui.help {
            panels::help(self.theme, area, buf);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tui::state::UiState;
    use crate::tui::testing::sample_view;
    use crate::tui::theme::{MarkerKind, ThemeKind};
    use ratatui::Terminal;
    use ratatui::backend::TestBackend;

    fn render(width: u16, height: u16, ui: &UiState, theme: &Theme) -> Terminal<TestBackend> {
        render_view(&sample_view(), width, height, ui, theme)
    }

    fn render_view(
        view: &EngineView,
        width: u16,
        height: u16,
        ui: &UiState,
        theme: &Theme,
    ) -> Terminal<TestBackend> {
        let mut terminal = Terminal::new(TestBackend::new(width, height)).unwrap();
        terminal
            .draw(|f| {
                f.render_widget(
                    &App {
                        view,
                        ui,
                        theme,
                        fps: 25.0,
                    },
                    f.area(),
                )
            })
            .unwrap();
        terminal
    }

    fn theme() -> Theme {
        Theme::new(ThemeKind::Default, MarkerKind::Braille, false)
    }

    #[test]
    fn renders_the_fig5_state_at_80x24() {
        let t = render(80, 24, &UiState::default(), &theme());
        insta::assert_snapshot!(t.backend().to_string());
    }

    #[test]
    fn renders_the_fig5_state_at_120x40_with_a_selected_candidate() {
        let ui = UiState {
            selected_candidate: Some(1),
            selected_param: 2,
            ..UiState::default()
        };
        let t = render(120, 40, &ui, &theme());
        insta::assert_snapshot!(t.backend().to_string());
    }

    #[test]
    fn a_refused_value_is_shown_in_full_at_80x24() {
        use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
        let view = sample_view();
        let mut ui = UiState {
            selected_param: 1,
            ..UiState::default()
        };
        let key = |c| KeyEvent::new(c, KeyModifiers::NONE);
        for typed in ["1e9", "abc", "nan", "-5", "0"] {
            ui.handle_key(key(KeyCode::Enter), &view);
            for c in typed.chars() {
                ui.handle_key(key(KeyCode::Char(c)), &view);
            }
            assert!(
                ui.handle_key(key(KeyCode::Enter), &view).is_empty(),
                "{typed}"
            );
            let screen = render(80, 24, &ui, &theme()).backend().to_string();
            let flat: String = screen.split_whitespace().collect::<Vec<_>>().join(" ");
            let msg = ui.message.clone().unwrap_or_default();
            // The message's last word is on screen: it was not cut off.
            let last = msg
                .split_whitespace()
                .last()
                .unwrap_or("?")
                .trim_matches('│');
            assert!(flat.contains("refused"), "{typed}: {screen}");
            assert!(screen.contains(last), "{typed}: `{msg}` cut off:\n{screen}");
        }
    }

    fn press(ui: &mut UiState, c: ratatui::crossterm::event::KeyCode) {
        let view = sample_view();
        let k = ratatui::crossterm::event::KeyEvent::new(
            c,
            ratatui::crossterm::event::KeyModifiers::NONE,
        );
        ui.handle_key(k, &view);
    }

    #[test]
    fn renders_80x23_as_inside_tmux() {
        let t = render(80, 23, &UiState::default(), &theme());
        insta::assert_snapshot!(t.backend().to_string());
    }

    #[test]
    fn the_event_log_opens_scrolls_and_filters() {
        use ratatui::crossterm::event::KeyCode;
        let mut ui = UiState::default();
        press(&mut ui, KeyCode::Char('e'));
        let screen = render(80, 24, &ui, &theme()).backend().to_string();
        assert!(screen.contains("events 1-1 of 1"), "{screen}");
        press(&mut ui, KeyCode::Char('/'));
        for c in "nothing".chars() {
            press(&mut ui, KeyCode::Char(c));
        }
        press(&mut ui, KeyCode::Enter);
        let screen = render(80, 24, &ui, &theme()).backend().to_string();
        assert!(screen.contains("of 0 filter: nothing"), "{screen}");
        press(&mut ui, KeyCode::Esc);
        assert!(ui.event_log.is_none());
        press(&mut ui, KeyCode::Char('e'));
        insta::assert_snapshot!(render(80, 24, &ui, &theme()).backend().to_string());
    }

    #[test]
    fn the_detail_view_shows_the_selected_candidates_evidence() {
        use ratatui::crossterm::event::KeyCode;
        let mut ui = UiState::default();
        press(&mut ui, KeyCode::Char('i'));
        assert!(ui.detail);
        let screen = render(80, 24, &ui, &theme()).backend().to_string();
        let view = sample_view();
        let first = crate::tui::state::shown(&view)[0].id;
        assert!(screen.contains(&format!("candidate #{first}")), "{screen}");
        assert!(screen.contains("c_k       0.9"), "{screen}");
        assert!(screen.contains("residual  worst"), "{screen}");
        insta::assert_snapshot!(screen);
    }

    #[test]
    fn x_lists_the_rejected_candidates() {
        use ratatui::crossterm::event::KeyCode;
        // An engine seed whose run leaves rejected candidates (the sample's leaves none).
        let view = crate::tui::testing::view_with_seed(2000, 8);
        let rejected = view
            .candidates
            .iter()
            .filter(|c| c.status == crate::estimate::labeling::Status::Rejected)
            .count();
        assert!(
            rejected > 0,
            "the fixture has no rejected candidate to list"
        );
        let mut ui = UiState::default();
        let rows = |ui: &UiState| {
            let screen = render_view(&view, 80, 24, ui, &theme())
                .backend()
                .to_string();
            screen
                .lines()
                .filter(|l| l.contains(" rejected    "))
                .count()
        };
        assert_eq!(rows(&ui), 0);
        press(&mut ui, KeyCode::Char('x'));
        assert_eq!(rows(&ui), 1);
    }

    #[test]
    fn a_click_on_a_table_row_or_near_a_map_mark_selects_that_candidate() {
        let view = sample_view();
        let mut ui = UiState::default();
        let areas = Areas::of(Rect::new(0, 0, 80, 24), &ui);
        // Third row of the table (border, header, rows).
        ui.click(
            areas.candidates.x + 3,
            areas.candidates.y + 4,
            &view,
            &areas,
        );
        assert_eq!(ui.selected_candidate, Some(2));
        // On the map, where candidate 0 is drawn.
        let screen = render(80, 24, &UiState::default(), &theme())
            .backend()
            .to_string();
        let mark = format!("*{}", crate::tui::state::shown(&view)[0].id);
        let (row, line) = screen
            .lines()
            .enumerate()
            .find(|(_, l)| l.chars().take(36).collect::<String>().contains(&mark))
            .unwrap();
        let col = line.chars().position(|c| c == '*').unwrap() - 1;
        ui.click(col as u16 + 1, row as u16, &view, &areas);
        assert_eq!(ui.selected_candidate, Some(0), "{line}");
    }

    #[test]
    fn help_overlay_lists_every_binding_of_the_keymap() {
        let ui = UiState {
            help: true,
            ..UiState::default()
        };
        let screen = render(100, 32, &ui, &theme()).backend().to_string();
        for b in crate::tui::keymap::KEYMAP {
            assert!(screen.contains(b.help), "help lacks `{}`", b.help);
        }
    }

    #[test]
    fn a_finished_survey_with_a_map_draws_the_map_and_m_goes_back_to_the_particles() {
        use crate::app::session::Session;
        use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
        let mut setup = crate::tui::testing::replay_setup(f64::INFINITY);
        setup.map_plan.mode = crate::mission::MapMode::Always;
        let session = Session::start_replay(setup);
        let started = std::time::Instant::now();
        let view = loop {
            let (_, v) = session.latest();
            if v.finished && v.contamination.is_some() {
                break v;
            }
            assert!(
                started.elapsed().as_secs() < 60,
                "no map after the replay: {:?}",
                v.events
            );
            std::thread::sleep(std::time::Duration::from_millis(10));
        };
        assert!(
            view.events
                .iter()
                .any(|e| e.text.starts_with("contamination map: ")),
            "{:?}",
            view.events
        );
        let colour = Theme::new(ThemeKind::Default, MarkerKind::Braille, false);
        let draw = |ui: &UiState| {
            let mut t = Terminal::new(TestBackend::new(160, 40)).unwrap();
            t.draw(|f| {
                f.render_widget(
                    &App {
                        view: &view,
                        ui,
                        theme: &colour,
                        fps: 25.0,
                    },
                    f.area(),
                )
            })
            .unwrap();
            t.backend().to_string()
        };
        let mut ui = UiState::default();
        let map = draw(&ui);
        let title = map.lines().next().unwrap_or_default().to_string();
        assert!(title.contains("contamination map"), "{title}");
        assert!(title.contains("uCi/m^2"), "{title}");
        // The map of a finished survey is already fitted: m draws the particles, no command.
        let m = KeyEvent::new(KeyCode::Char('m'), KeyModifiers::NONE);
        assert!(ui.handle_key(m, &view).is_empty());
        let particles = draw(&ui);
        let title = particles.lines().next().unwrap_or_default().to_string();
        assert!(!title.contains("contamination map"), "{title}");
        assert!(title.contains("mass x uniform"), "{title}");
        assert!(ui.handle_key(m, &view).is_empty());
        assert_eq!(draw(&ui), map);
        // On a survey still running, m asks the engine for a map fitted now.
        let running = crate::tui::testing::sample_view();
        let mut ui = UiState::default();
        assert_eq!(
            ui.handle_key(m, &running),
            vec![crate::app::command::Command::FitMap]
        );
        assert!(session.finish().is_some());
    }

    #[test]
    fn a_3d_run_is_drawn_from_the_side_on_v() {
        use crate::app::replay::{ReplayOptions, prepare};
        let prep = prepare(&ReplayOptions {
            mission: std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("missions/office-3d.toml"),
            ..ReplayOptions::default()
        })
        .unwrap();
        let mut engine = crate::engine::Localizer::new(prep.config.clone());
        engine.solve(&prep.passes);
        let readings = prep.passes.iter().flatten().cloned().collect();
        let view = crate::tui::testing::finished_view(
            &engine,
            "office-3d",
            prep.truth.as_deref(),
            readings,
            Vec::new(),
        );
        let side = view
            .side
            .as_ref()
            .expect("a 3-D view has a side projection");
        assert!(
            side.particles
                .iter()
                .all(|&(_, z)| z >= side.z_min - 1e-9 && z <= side.z_max + 1e-9)
        );
        let draw = |ui: &UiState| {
            let mut t = Terminal::new(TestBackend::new(120, 40)).unwrap();
            t.draw(|f| {
                f.render_widget(
                    &App {
                        view: &view,
                        ui,
                        theme: &theme(),
                        fps: 25.0,
                    },
                    f.area(),
                )
            })
            .unwrap();
            t.backend().to_string()
        };
        let top = draw(&UiState::default());
        assert!(top.contains("x-y (v: side)"), "{top}");
        let mut ui = UiState::default();
        let v = ratatui::crossterm::event::KeyEvent::new(
            ratatui::crossterm::event::KeyCode::Char('v'),
            ratatui::crossterm::event::KeyModifiers::NONE,
        );
        assert!(ui.handle_key(v, &view).is_empty());
        let side_screen = draw(&ui);
        assert!(side_screen.contains("x-z (v: top)"), "{side_screen}");
        assert_ne!(top, side_screen);
        // Of the two resolved sources, the one higher up (z) sits lower in y: from above
        // it is drawn lower on the map, from the side higher.
        let mut resolved: Vec<_> = view
            .candidates
            .iter()
            .filter(|c| c.status == crate::estimate::labeling::Status::Resolved)
            .collect();
        assert_eq!(resolved.len(), 2);
        resolved.sort_by(|a, b| b.source.z().total_cmp(&a.source.z()));
        let (high, low) = (resolved[0], resolved[1]);
        assert!(high.source.y() < low.source.y());
        let (high, low) = (format!("*{}", high.id), format!("*{}", low.id));
        let row_of = |screen: &str, mark: &str| {
            screen
                .lines()
                .position(|l| l.chars().take(72).collect::<String>().contains(mark))
                .unwrap_or_else(|| panic!("{mark} not on the map:\n{screen}"))
        };
        assert!(row_of(&top, &low) < row_of(&top, &high), "{top}");
        assert!(
            row_of(&side_screen, &high) < row_of(&side_screen, &low),
            "{side_screen}"
        );
    }

    #[test]
    fn a_small_terminal_gets_a_note_instead_of_a_broken_layout() {
        let screen = render(60, 20, &UiState::default(), &theme())
            .backend()
            .to_string();
        assert!(screen.contains("terminal too small"), "{screen}");
    }

    #[test]
    fn density_is_coloured_and_no_color_drops_it() {
        let coloured = render(120, 40, &UiState::default(), &theme());
        let plain = render(
            120,
            40,
            &UiState::default(),
            &Theme::new(ThemeKind::Default, MarkerKind::Braille, true),
        );
        let bgs = |t: &Terminal<TestBackend>| {
            t.backend()
                .buffer()
                .content()
                .iter()
                .filter(|c| c.bg != ratatui::style::Color::Reset)
                .count()
        };
        assert!(bgs(&coloured) > 50, "{}", bgs(&coloured));
        let fgs = plain
            .backend()
            .buffer()
            .content()
            .iter()
            .filter(|c| {
                c.fg != ratatui::style::Color::Reset || c.bg != ratatui::style::Color::Reset
            })
            .count();
        assert_eq!(fgs, 0);
    }

    #[test]
    fn block_markers_replace_braille_for_fonts_without_it() {
        let braille = render(120, 40, &UiState::default(), &theme())
            .backend()
            .to_string();
        let block = render(
            120,
            40,
            &UiState::default(),
            &Theme::new(ThemeKind::Default, MarkerKind::Block, false),
        )
        .backend()
        .to_string();
        let has_braille = |s: &str| s.chars().any(|c| ('\u{2801}'..='\u{28FF}').contains(&c));
        assert!(has_braille(&braille));
        assert!(!has_braille(&block));
    }
}
