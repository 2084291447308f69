//! The side and bottom panels: candidates, parameters, event log, status line, help.

use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Rect};
use ratatui::style::Style;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Cell, Clear, Paragraph, Row, Table, Widget, Wrap};

use super::keymap::KEYMAP;
use super::state::{PARAMS, UiState, shown};
use super::theme::Theme;
use crate::app::session::speed_label;
use crate::app::view::{EngineView, Feed};
use crate::estimate::labeling::Status;

fn titled<'a>(title: &'a str, theme: &Theme) -> Block<'a> {
    Block::bordered().title(Span::styled(title, theme.title))
}

pub fn candidates(view: &EngineView, ui: &UiState, theme: &Theme, area: Rect, buf: &mut Buffer) {
    let list = shown(view);
    let rejected = view.candidates.len() - list.len();
    let title = format!(
        " candidates ({} resolved, {} rejected) ",
        view.resolved.len(),
        rejected
    );
    // 3-D runs get a z column; a line source says so in its status.
    let volume = view.candidates.iter().any(|c| c.source.position.len() > 2);
    let mut names = vec!["#", "x", "y"];
    if volume {
        names.push("z");
    }
    names.extend(["uCi", "supp", "c_k", "status"]);
    let header = Row::new(names).style(theme.title);
    let rows = list.iter().enumerate().map(|(n, c)| {
        let style = if Some(n) == ui.selected_candidate {
            theme.selected
        } else if c.status == Status::Resolved {
            theme.candidate
        } else {
            Style::default()
        };
        let mark = if c.status == Status::Resolved {
            "*"
        } else {
            ""
        };
        let mut cells = vec![
            Cell::from(format!("{mark}{}", c.id)),
            Cell::from(format!("{:.2}", c.source.x())),
            Cell::from(format!("{:.2}", c.source.y())),
        ];
        if volume {
            cells.push(Cell::from(format!("{:.2}", c.source.z())));
        }
        let status = match (c.source.extent.is_some(), c.at_boundary) {
            (true, _) => format!("{} line", c.status.name()),
            (false, true) => format!("{} edge", c.status.name()),
            (false, false) => c.status.name().to_string(),
        };
        cells.extend([
            Cell::from(format!("{:.1}", c.source.strength_uci)),
            Cell::from(format!("{}", c.support)),
            Cell::from(format!("{:.2}", c.confidence)),
            Cell::from(status),
        ]);
        Row::new(cells).style(style)
    });
    let mut widths = vec![
        Constraint::Length(3),
        Constraint::Length(6),
        Constraint::Length(6),
    ];
    if volume {
        widths.push(Constraint::Length(6));
    }
    widths.extend([
        Constraint::Length(6),
        Constraint::Length(6),
        Constraint::Length(4),
        Constraint::Min(8),
    ]);
    let table = Table::new(rows, widths)
        .header(header)
        .column_spacing(1)
        .block(Block::bordered().title(Span::styled(title, theme.title)));
    Widget::render(table, area, buf);
}

fn format_value(v: f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e6 {
        format!("{v:.0}")
    } else if v.abs() >= 100.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.3}")
    }
}

pub fn params(view: &EngineView, ui: &UiState, theme: &Theme, area: Rect, buf: &mut Buffer) {
    let mut lines: Vec<Line> = PARAMS
        .iter()
        .enumerate()
        .map(|(i, spec)| {
            let selected = i == ui.selected_param;
            let value = match (&ui.editing, selected) {
                (Some(text), true) => format!("{text}_"),
                _ => {
                    let auto = if spec.is_auto(&view.params) {
                        " (auto)"
                    } else {
                        ""
                    };
                    format!(
                        "{} {}{auto}",
                        format_value(spec.value(&view.params, view.stats.bg_thresh)),
                        spec.unit
                    )
                }
            };
            let style = if selected {
                theme.selected
            } else {
                Style::default()
            };
            Line::from(vec![
                Span::styled(format!("{:<19}", spec.name), style),
                Span::raw(" "),
                Span::styled(value, style),
            ])
        })
        .collect();
    if let Some(msg) = &ui.message {
        lines.push(Line::styled(msg.clone(), theme.candidate));
    }
    let p = Paragraph::new(lines)
        .block(titled(" parameters (Up/Down, Left/Right, Enter) ", theme))
        .wrap(Wrap { trim: true });
    p.render(area, buf);
}

pub fn events(view: &EngineView, theme: &Theme, area: Rect, buf: &mut Buffer) {
    let rows = area.height.saturating_sub(2) as usize;
    let lines: Vec<Line> = view
        .events
        .iter()
        .rev()
        .take(rows)
        .rev()
        .map(|e| {
            Line::from(vec![
                Span::styled(format!("{:>7.1}s ", e.t), theme.dim),
                Span::raw(e.text.clone()),
            ])
        })
        .collect();
    Paragraph::new(lines)
        .block(titled(" events ", theme))
        .render(area, buf);
}

/// `REPLAY x20 | ... | 25 fps`, one line; `compact` for terminals under 130 columns.
pub fn status_text(view: &EngineView, fps: f64, compact: bool) -> String {
    let mode = match view.feed {
        Feed::Replay { speed } => format!("REPLAY {}", speed_label(speed)),
        Feed::Live { waiting: false } => "LIVE".to_string(),
        Feed::Live { waiting: true } => "LIVE waiting for data".to_string(),
    };
    let state = if view.paused {
        " PAUSED"
    } else if view.finished {
        " DONE"
    } else {
        ""
    };
    let log = view
        .log_path
        .as_deref()
        .map_or("log off".to_string(), |p| format!("log {p}"));
    let s = &view.stats;
    // Warnings are spelled out in the event log; the status line keeps their count in view.
    let warn = match view.warnings.len() {
        0 => String::new(),
        n if compact => format!("!{n} "),
        n => format!(
            "{n} warning{} (event log) | ",
            if n == 1 { "" } else { "s" }
        ),
    };
    if compact {
        let log = if view.log_path.is_some() {
            "REC"
        } else {
            "log off"
        };
        return format!(
            "{warn}{mode}{state} {log} t{:.0}s st{} it{} rd {} rej {} chk {:.0}/{:.0} {}p {:.0}r/s {:.0}fps ?",
            view.time_s,
            s.time_steps,
            s.iteration,
            s.readings,
            view.rejected,
            s.checksum,
            s.bg_thresh,
            view.particle_count,
            view.engine_rate,
            fps
        );
    }
    format!(
        "{warn}{mode}{state} | {log} | t {:.0}s | step {} it {} | readings {} rej {} | checksum {:.0}/{:.0} | particles {} | {:.0} r/s | {:.0} fps | ? help",
        view.time_s,
        s.time_steps,
        s.iteration,
        s.readings,
        view.rejected,
        s.checksum,
        s.bg_thresh,
        view.particle_count,
        view.engine_rate,
        fps
    )
}

pub fn status(view: &EngineView, theme: &Theme, fps: f64, area: Rect, buf: &mut Buffer) {
    let text = status_text(view, fps, area.width < 130);
    Paragraph::new(Line::styled(text, theme.selected)).render(area, buf);
}

pub fn help(theme: &Theme, area: Rect, buf: &mut Buffer) {
    let width = 72.min(area.width);
    let height = (KEYMAP.len() as u16 + 4).min(area.height);
    let popup = Rect {
        x: area.x + (area.width - width) / 2,
        y: area.y + (area.height - height) / 2,
        width,
        height,
    };
    Clear.render(popup, buf);
    let mut lines: Vec<Line> = KEYMAP
        .iter()
        .map(|b| {
            Line::from(vec![
                Span::styled(format!("{:<12}", b.label), theme.title),
                Span::raw(b.help),
            ])
        })
        .collect();
    lines.push(Line::styled(
        "map: *n resolved, n candidate, x truth, @ robot",
        theme.dim,
    ));
    Paragraph::new(lines)
        .block(titled(" keys (Esc closes) ", theme))
        .render(popup, buf);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_candidate_table_gets_a_z_column_for_3d_sources_and_names_lines() {
        use crate::estimate::labeling::Candidate;
        use crate::model::Source;
        let mut view = crate::tui::testing::sample_view();
        let candidate = |source: Source| Candidate {
            id: 0,
            source,
            support: 50,
            confidence: 0.9,
            status: Status::Resolved,
            at_boundary: false,
        };
        view.candidates = vec![
            candidate(Source {
                position: vec![1.0, 2.0, 3.25],
                strength_uci: 40.0,
                extent: None,
                dipole: None,
            }),
            candidate(Source::line(&[4.0, 5.0, 1.0], &[6.0, 5.0, 1.0], 80.0)),
        ];
        let area = Rect::new(0, 0, 60, 6);
        let mut buf = Buffer::empty(area);
        let ui = crate::tui::state::UiState::default();
        let theme = Theme::new(
            crate::tui::theme::ThemeKind::Default,
            crate::tui::theme::MarkerKind::Braille,
            true,
        );
        candidates(&view, &ui, &theme, area, &mut buf);
        let text: String = (0..area.height)
            .map(|y| {
                (0..area.width)
                    .map(|x| buf[(x, y)].symbol().to_string())
                    .collect::<String>()
                    + "\n"
            })
            .collect();
        assert!(text.contains(" z "), "{text}");
        assert!(text.contains("3.25"), "{text}");
        assert!(text.contains("resolved line"), "{text}");
    }

    #[test]
    fn the_status_line_counts_the_warnings_and_points_to_the_event_log() {
        let mut view = crate::tui::testing::sample_view();
        view.warnings.clear();
        assert!(!status_text(&view, 25.0, true).starts_with('!'));
        view.warnings = vec!["a".into(), "b".into()];
        assert!(status_text(&view, 25.0, true).starts_with("!2 "));
        assert!(status_text(&view, 25.0, false).starts_with("2 warnings (event log) | "));
    }
}
