//! The side and bottom panels: candidates, parameters, event log, status line, help.

use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Rect};
use ratatui::style::Style;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Cell, Clear, Paragraph, Row, Table, Widget, Wrap};

use super::keymap::KEYMAP;
use super::state::{PARAMS, UiState};
use super::theme::Theme;
use crate::app::command::speed_label;
use crate::app::view::{EngineView, Feed, HeldFor};
use crate::estimate::labeling::Status;

fn titled<'a>(title: &'a str, theme: &Theme) -> Block<'a> {
    Block::bordered().title(Span::styled(title, theme.title))
}

pub fn candidates(view: &EngineView, ui: &UiState, theme: &Theme, area: Rect, buf: &mut Buffer) {
    let list = ui.shown(view);
    let rejected = view
        .candidates
        .iter()
        .filter(|c| c.status == Status::Rejected)
        .count();
    let title = format!(
        " candidates ({} resolved, {} rejected{}) ",
        view.resolved.len(),
        rejected,
        match (rejected, ui.show_rejected) {
            (0, _) => "",
            (_, false) => ": x",
            (_, true) => " listed",
        }
    );
    // 3-D runs get a z column; a line source says so in its status. Under 48 columns
    // (80-column terminals) support goes to the detail view so the status reads whole.
    let volume = view.candidates.iter().any(|c| c.source.position.len() > 2);
    let with_support = area.width >= 48 + if volume { 7 } else { 0 };
    let mut names = vec!["#", "x", "y"];
    if volume {
        names.push("z");
    }
    names.push("uCi");
    if with_support {
        names.push("supp");
    }
    names.extend(["c_k", "status"]);
    let header = Row::new(names).style(theme.title);
    let rows = list.iter().enumerate().map(|(n, c)| {
        let style = if Some(n) == ui.selected_candidate {
            theme.selected
        } else if c.status == Status::Resolved {
            theme.candidate
        } else if c.status == Status::Rejected {
            theme.dim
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
        cells.push(Cell::from(format!("{:.1}", c.source.strength_uci)));
        if with_support {
            cells.push(Cell::from(format!("{}", c.support)));
        }
        cells.extend([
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
    widths.push(Constraint::Length(6));
    if with_support {
        widths.push(Constraint::Length(6));
    }
    widths.extend([Constraint::Length(4), Constraint::Min(9)]);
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

/// `REPLAY x20 | ... | ? help`, fitted to `width` columns: the wide form from 130 columns,
/// a compact one below, and when even that is too long the least useful parts are left out
/// (frames a second first, the mode and the help hint never).
pub fn status_text(view: &EngineView, fps: f64, width: u16) -> String {
    let wide = width >= 130;
    let mode = match view.feed {
        Feed::Replay { speed } => format!("REPLAY {}", speed_label(speed)),
        // The outer loop re-filters the history, or a time step's end waits for its
        // estimate: sources shown lag the input until then.
        Feed::Live {
            held: held @ 1..,
            held_for,
            ..
        } => match held_for {
            HeldFor::Refilter => format!("LIVE re-filtering, {held} inputs wait"),
            HeldFor::Estimate => format!("LIVE estimating, {held} inputs wait"),
            HeldFor::CatchUp => format!("LIVE catching up, {held} inputs wait"),
        },
        Feed::Live { waiting: false, .. } => "LIVE".to_string(),
        Feed::Live { waiting: true, .. } => "LIVE waiting for data".to_string(),
    };
    let state = if view.paused {
        " PAUSED"
    } else if view.finished {
        " DONE"
    } else {
        ""
    };
    let s = &view.stats;
    // (text, keep priority: the lowest goes first when the line is too long)
    let mut parts: Vec<(String, u8)> = Vec::new();
    // Warnings are spelled out in the event log; the status line keeps their count in view.
    match view.warnings.len() {
        0 => {}
        n if wide => parts.push((
            format!("{n} warning{} (event log)", if n == 1 { "" } else { "s" }),
            9,
        )),
        n => parts.push((format!("!{n}"), 9)),
    }
    parts.push((format!("{mode}{state}"), 10));
    let log = match (&view.log_path, wide) {
        (Some(p), true) => format!("log {p}"),
        (Some(_), false) => "REC".to_string(),
        (None, _) => "log off".to_string(),
    };
    parts.push((log, 5));
    if let Some(a) = view.arrival {
        // Live: how fast the robot's readings come, and how old the last one is.
        let age = a
            .last_age_s
            .map_or("none yet".to_string(), |s| format!("{s:.0}s ago"));
        parts.push((
            if wide {
                format!("arriving {:.1}/s, last {age}", a.rate_per_s)
            } else {
                format!("in {:.1}/s last {age}", a.rate_per_s)
            },
            8,
        ));
    }
    let (t, steps, reads, chk, parts_n) = if wide {
        (
            format!("t {:.0}s", view.time_s),
            format!("step {} it {}", s.time_steps, s.iteration),
            format!("readings {} rej {}", s.readings, view.rejected),
            format!("checksum {:.0}/{:.0}", s.checksum, s.bg_thresh),
            format!("particles {}", view.particle_count),
        )
    } else {
        (
            format!("t{:.0}s", view.time_s),
            format!("st{} it{}", s.time_steps, s.iteration),
            format!("rd {} rej {}", s.readings, view.rejected),
            format!("chk {:.0}/{:.0}", s.checksum, s.bg_thresh),
            format!("{}p", view.particle_count),
        )
    };
    parts.extend([(t, 7), (steps, 6), (reads, 8), (chk, 4), (parts_n, 2)]);
    // The last reading's rate, and its dose rate when the detector's preset gives one.
    if let Some(&(_, _, cps)) = view.path.last() {
        let dose = view.cps_per_usv_h.filter(|k| *k > 0.0).map(|k| cps / k);
        parts.push((
            match (dose, wide) {
                (Some(d), true) => format!("now {cps:.1} cps {d:.3} uSv/h"),
                (Some(d), false) => format!("{d:.3}uSv/h"),
                (None, true) => format!("now {cps:.1} cps"),
                (None, false) => format!("{cps:.0}cps"),
            },
            if dose.is_some() { 7 } else { 2 },
        ));
    }
    if view.arrival.is_none() {
        // A replay's processing speed (a live feed's pace is the robot's, shown above).
        parts.push((format!("{:.0} r/s", view.engine_rate), 3));
    }
    parts.push((format!("{fps:.0} fps"), 1));
    parts.push(("? help".to_string(), 10));
    let sep = if wide { " | " } else { " " };
    let fits = |parts: &[(String, u8)]| {
        parts.iter().map(|(p, _)| p.chars().count()).sum::<usize>()
            + sep.len() * parts.len().saturating_sub(1)
            <= width as usize
    };
    while !fits(&parts) {
        let Some(i) = parts
            .iter()
            .enumerate()
            .filter(|(_, (_, k))| *k < 10)
            .min_by_key(|(_, (_, k))| *k)
            .map(|(i, _)| i)
        else {
            break;
        };
        parts.remove(i);
    }
    parts
        .into_iter()
        .map(|(p, _)| p)
        .collect::<Vec<_>>()
        .join(sep)
}

pub fn status(view: &EngineView, theme: &Theme, fps: f64, area: Rect, buf: &mut Buffer) {
    let text = status_text(view, fps, area.width);
    Paragraph::new(Line::styled(text, theme.selected)).render(area, buf);
}

/// The whole event log over the screen: scrolled with Up/Down/PgUp/PgDn, filtered with `/`.
pub fn event_log(view: &EngineView, ui: &UiState, theme: &Theme, area: Rect, buf: &mut Buffer) {
    let Some(log) = &ui.event_log else {
        return;
    };
    let list = log.matching(view);
    let rows = area.height.saturating_sub(2) as usize;
    let end = list.len().saturating_sub(log.back);
    let start = end.saturating_sub(rows);
    let lines: Vec<Line> = list[start..end]
        .iter()
        .map(|e| {
            Line::from(vec![
                Span::styled(format!("{:>7.1}s ", e.t), theme.dim),
                Span::raw(e.text.clone()),
            ])
        })
        .collect();
    let filter = match (log.typing, log.filter.is_empty()) {
        (true, _) => format!(" filter: {}_ ", log.filter),
        (false, false) => format!(" filter: {} ", log.filter),
        (false, true) => String::new(),
    };
    let title = format!(
        " events {}-{} of {}{filter}(Up/Down PgUp/PgDn, / filter, Esc) ",
        start + usize::from(end > start),
        end,
        list.len()
    );
    Clear.render(area, buf);
    Paragraph::new(lines)
        .block(titled(&title, theme))
        .render(area, buf);
}

/// The selected candidate in full: where, how strong, `c_k`, support, the nearest other
/// candidates, and how well the readings around it are explained.
pub fn detail(view: &EngineView, ui: &UiState, theme: &Theme, area: Rect, buf: &mut Buffer) {
    let list = ui.shown(view);
    let Some(c) = ui.selected_candidate.and_then(|i| list.get(i)) else {
        return;
    };
    let mut lines = vec![
        Line::from(format!("position  {}", c.source.position_text())),
        Line::from(format!(
            "strength  {:.1} uCi ({})",
            c.source.strength_uci,
            c.source.kind()
        )),
        Line::from(format!(
            "c_k       {:.3} (threshold {:.2})",
            c.confidence, view.params.confidence_thresh
        )),
        Line::from(format!(
            "support   {} particles (strength threshold {:.2} uCi)",
            c.support, view.params.source_thresh_uci
        )),
        Line::from(format!(
            "status    {}{}",
            c.status.name(),
            if c.at_boundary {
                ", at the area's edge"
            } else {
                ""
            }
        )),
    ];
    let mut others: Vec<_> = view
        .candidates
        .iter()
        .filter(|o| o.id != c.id)
        .map(|o| (o.source.distance(&c.source), o))
        .collect();
    others.sort_by(|a, b| a.0.total_cmp(&b.0));
    let near: Vec<String> = others
        .iter()
        .take(3)
        .map(|(d, o)| format!("#{} at {d:.2} m", o.id))
        .collect();
    lines.push(Line::from(format!(
        "nearest   {}",
        if near.is_empty() {
            "none".to_string()
        } else {
            near.join(", ")
        }
    )));
    match view.fits.iter().find(|f| f.id == c.id) {
        Some(f) if f.readings > 0 => {
            lines.push(Line::from(format!(
                "readings  {} within {:.1} m: {:.0} counts",
                f.readings, view.params.fusion_range_m, f.observed_counts
            )));
            lines.push(Line::from(format!(
                "model     {:.0} counts without it, {:.0} with it",
                f.expected_without, f.expected_with
            )));
            lines.push(Line::from(format!(
                "residual  worst {:.1} sd with it in the model",
                f.worst_residual
            )));
        }
        _ => lines.push(Line::from("readings  none near it yet")),
    }
    let width = 72.min(area.width);
    let height = (lines.len() as u16 + 2).min(area.height);
    let popup = Rect {
        x: area.x + (area.width - width) / 2,
        y: area.y + area.height.saturating_sub(height) / 2,
        width,
        height,
    };
    Clear.render(popup, buf);
    Paragraph::new(lines)
        .wrap(Wrap { trim: true })
        .block(titled(
            &format!(" candidate #{} (Esc closes) ", c.id),
            theme,
        ))
        .render(popup, buf);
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
    fn the_status_line_fits_80_columns_paused_and_keeps_the_help_hint() {
        let mut view = crate::tui::testing::sample_view();
        view.paused = true;
        view.warnings = vec!["a".into(), "b".into()];
        view.log_path = Some("logs/fig5-three-sources-20261215T010203Z.mcap".into());
        for width in [80u16, 100, 130, 200] {
            let line = status_text(&view, 25.0, width);
            assert!(line.chars().count() <= width as usize, "{width}: {line}");
            assert!(line.ends_with("? help"), "{width}: {line}");
            assert!(line.contains("PAUSED"), "{width}: {line}");
        }
        // A live feed shows its arrival rate and the last reading's age, not engine speed.
        view.feed = Feed::Live {
            waiting: false,
            held: 0,
            held_for: HeldFor::CatchUp,
        };
        view.arrival = Some(crate::app::view::Arrival {
            rate_per_s: 2.0,
            last_age_s: Some(3.2),
        });
        let line = status_text(&view, 25.0, 80);
        assert!(line.contains("in 2.0/s last 3s ago"), "{line}");
        assert!(!line.contains("r/s"), "{line}");
        // While the outer loop re-filters, the operator sees that the sources shown lag.
        view.feed = Feed::Live {
            waiting: true,
            held: 412,
            held_for: HeldFor::Refilter,
        };
        let line = status_text(&view, 25.0, 80);
        assert!(
            line.contains("LIVE re-filtering, 412 inputs wait"),
            "{line}"
        );
        // And while a time step's end waits for the estimate it adopts, or the engine
        // takes in what waited.
        for (held_for, said) in [
            (HeldFor::Estimate, "LIVE estimating, 12 inputs wait"),
            (HeldFor::CatchUp, "LIVE catching up, 12 inputs wait"),
        ] {
            view.feed = Feed::Live {
                waiting: false,
                held: 12,
                held_for,
            };
            let line = status_text(&view, 25.0, 80);
            assert!(line.contains(said), "{line}");
        }
    }

    #[test]
    fn the_status_line_gives_the_last_readings_dose_rate_when_the_detector_is_calibrated() {
        let mut view = crate::tui::testing::sample_view();
        let cps = view.path.last().unwrap().2;
        let wide = status_text(&view, 25.0, 200);
        assert!(wide.contains(&format!("now {cps:.1} cps")), "{wide}");
        assert!(!wide.contains("uSv/h"), "{wide}");
        // A bGeigie Nano: 334 CPM per uSv/h.
        view.cps_per_usv_h = Some(334.0 / 60.0);
        let dose = format!("{:.3}", cps / (334.0 / 60.0));
        let wide = status_text(&view, 25.0, 200);
        assert!(wide.contains(&format!("{dose} uSv/h")), "{wide}");
        let narrow = status_text(&view, 25.0, 80);
        assert!(narrow.contains(&format!("{dose}uSv/h")), "{narrow}");
    }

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
        assert!(!status_text(&view, 25.0, 80).starts_with('!'));
        view.warnings = vec!["a".into(), "b".into()];
        assert!(status_text(&view, 25.0, 80).starts_with("!2 "));
        assert!(status_text(&view, 25.0, 200).starts_with("2 warnings (event log) | "));
    }
}
