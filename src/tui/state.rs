//! The console's own state and what keys do to it. Pure: a key and the current view in,
//! commands for the engine out.

use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

use super::keymap::{Action, lookup};
use crate::app::command::Command;
use crate::app::view::{EngineView, Feed};
use crate::engine::Params;
use crate::estimate::labeling::Status;

/// Replay speeds `[` and `]` step through.
pub const SPEEDS: [f64; 10] = [
    0.5,
    1.0,
    2.0,
    5.0,
    10.0,
    20.0,
    50.0,
    100.0,
    1000.0,
    f64::INFINITY,
];

/// How a parameter changes with Left/Right (fine) and Shift-Left/Right (coarse).
#[derive(Debug, Clone, Copy)]
enum Step {
    /// Multiply by the factor (scale parameters).
    Times(f64, f64),
    /// Add (thresholds in 0..1).
    Plus(f64, f64),
    /// Integer steps.
    Count(f64, f64),
}

/// A parameter the panel shows and edits.
pub struct ParamSpec {
    pub name: &'static str,
    pub unit: &'static str,
    get: fn(&Params, f64) -> f64,
    set: fn(&mut Params, f64),
    step: Step,
}

impl ParamSpec {
    /// The value; `auto_bg` is the `bg_thresh` in force when it is automatic.
    pub fn value(&self, p: &Params, auto_bg: f64) -> f64 {
        (self.get)(p, auto_bg)
    }

    pub fn is_auto(&self, p: &Params) -> bool {
        self.name == "bg_thresh" && p.bg_thresh.is_none()
    }
}

pub const PARAMS: &[ParamSpec] = &[
    ParamSpec {
        name: "fusion_range_m",
        unit: "m",
        get: |p, _| p.fusion_range_m,
        set: |p, v| p.fusion_range_m = v,
        step: Step::Times(1.1, 1.5),
    },
    ParamSpec {
        name: "bandwidth_m",
        unit: "m",
        get: |p, _| p.bandwidth_m,
        set: |p, v| p.bandwidth_m = v,
        step: Step::Times(1.1, 1.5),
    },
    ParamSpec {
        name: "bandwidth_uci",
        unit: "uCi",
        get: |p, _| p.bandwidth_uci,
        set: |p, v| p.bandwidth_uci = v,
        step: Step::Times(1.1, 1.5),
    },
    ParamSpec {
        name: "source_thresh_uci",
        unit: "uCi",
        get: |p, _| p.source_thresh_uci,
        set: |p, v| p.source_thresh_uci = v,
        step: Step::Times(1.1, 1.5),
    },
    ParamSpec {
        name: "confidence_thresh",
        unit: "",
        get: |p, _| p.confidence_thresh,
        set: |p, v| p.confidence_thresh = v,
        step: Step::Plus(0.05, 0.2),
    },
    ParamSpec {
        name: "bg_thresh",
        unit: "counts",
        get: |p, auto| p.bg_thresh.unwrap_or(auto),
        set: |p, v| p.bg_thresh = Some(v),
        step: Step::Times(1.1, 1.5),
    },
    ParamSpec {
        name: "k",
        unit: "",
        get: |p, _| p.k as f64,
        set: |p, v| p.k = v.round().max(0.0) as usize,
        step: Step::Count(1.0, 5.0),
    },
    ParamSpec {
        name: "steps_per_estimate",
        unit: "",
        get: |p, _| p.steps_per_estimate as f64,
        set: |p, v| p.steps_per_estimate = v.round().max(0.0) as usize,
        step: Step::Count(1.0, 5.0),
    },
];

/// The console state that is not the engine's.
#[derive(Debug, Clone, PartialEq)]
pub struct UiState {
    pub help: bool,
    pub show_truth: bool,
    pub color_readings: bool,
    /// Draw the map from the side (x-z) instead of from above; 3-D runs only.
    pub side_view: bool,
    pub selected_param: usize,
    /// Text typed for the selected parameter, while editing.
    pub editing: Option<String>,
    /// Index into the shown (non-rejected) candidates.
    pub selected_candidate: Option<usize>,
    /// Feedback for the operator (refused values), shown in the parameter panel.
    pub message: Option<String>,
    /// The parameters last sent, until the engine's view shows them: key presses faster
    /// than the engine publishes build on these, so three quick Rights are three steps.
    pub sent: Option<(Params, std::time::Instant)>,
    /// `q` was pressed on a live mission: the next key confirms (q or y) or cancels.
    pub confirm_quit: bool,
    /// The table lists the rejected candidates too (`x`).
    pub show_rejected: bool,
    /// The selected candidate's details are open (`i`).
    pub detail: bool,
    /// The full event log is open (`e`).
    pub event_log: Option<EventLogState>,
    /// The map draws the contamination map (`m`); `None`: whenever one has been fitted.
    pub contamination: Option<bool>,
    pub quit: bool,
}

/// The full-screen event log: how far it is scrolled back and what it is filtered by.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EventLogState {
    /// Lines scrolled back from the newest.
    pub back: usize,
    pub filter: String,
    /// Keys go to the filter (after `/`, until Enter or Esc).
    pub typing: bool,
}

impl EventLogState {
    /// The events that pass the filter (case-insensitive), oldest first.
    pub fn matching<'a>(&self, view: &'a EngineView) -> Vec<&'a crate::app::view::Event> {
        let needle = self.filter.to_lowercase();
        view.events
            .iter()
            .filter(|e| needle.is_empty() || e.text.to_lowercase().contains(&needle))
            .collect()
    }
}

/// A sent change the view has not shown after this long was lost (refused): stop building on it.
const SENT_PATIENCE: std::time::Duration = std::time::Duration::from_secs(2);

impl Default for UiState {
    fn default() -> Self {
        UiState {
            help: false,
            show_truth: true,
            color_readings: true,
            side_view: false,
            selected_param: 0,
            editing: None,
            selected_candidate: None,
            message: None,
            sent: None,
            confirm_quit: false,
            show_rejected: false,
            detail: false,
            event_log: None,
            contamination: None,
            quit: false,
        }
    }
}

fn speed_index(speed: f64) -> usize {
    SPEEDS
        .iter()
        .position(|&s| s >= speed)
        .unwrap_or(SPEEDS.len() - 1)
}

impl UiState {
    /// Handle one key press. Returns the commands for the engine.
    pub fn handle_key(&mut self, key: KeyEvent, view: &EngineView) -> Vec<Command> {
        if self.editing.is_some() {
            return self.edit_key(key, view);
        }
        if self.event_log.is_some() {
            return self.event_log_key(key, view);
        }
        if std::mem::take(&mut self.confirm_quit) {
            if matches!(key.code, KeyCode::Char('q' | 'y' | 'Y')) {
                self.quit = true;
                return vec![Command::Quit];
            }
            self.message = Some("the live mission goes on".into());
            return Vec::new();
        }
        if key.code == KeyCode::Esc {
            self.help = false;
            self.detail = false;
            self.message = None;
            return Vec::new();
        }
        let Some(action) = lookup(&key) else {
            return Vec::new();
        };
        self.message = None;
        match action {
            Action::Help => self.help = !self.help,
            Action::Quit => {
                // A live survey cannot be run again: one stray `q` must not end it. Ctrl-C
                // is an explicit interrupt and quits at once.
                let ctrl_c = key.modifiers.contains(KeyModifiers::CONTROL);
                if matches!(view.feed, Feed::Live { .. }) && !view.finished && !ctrl_c {
                    self.confirm_quit = true;
                    self.message = Some(
                        "stop the live mission? q or y stops it, any other key goes on".into(),
                    );
                    return Vec::new();
                }
                self.quit = true;
                return vec![Command::Quit];
            }
            Action::Pause => return vec![Command::SetPaused(!view.paused)],
            Action::Slower | Action::Faster => {
                if let Feed::Replay { speed } = view.feed {
                    let i = speed_index(speed);
                    let j = if action == Action::Faster {
                        (i + 1).min(SPEEDS.len() - 1)
                    } else {
                        i.saturating_sub(1)
                    };
                    return vec![Command::SetSpeed(SPEEDS[j])];
                }
            }
            Action::PrevParam => {
                self.selected_param = (self.selected_param + PARAMS.len() - 1) % PARAMS.len()
            }
            Action::NextParam => self.selected_param = (self.selected_param + 1) % PARAMS.len(),
            Action::Decrease
            | Action::Increase
            | Action::DecreaseCoarse
            | Action::IncreaseCoarse => {
                let up = matches!(action, Action::Increase | Action::IncreaseCoarse);
                let coarse = matches!(action, Action::DecreaseCoarse | Action::IncreaseCoarse);
                return self.nudge(view, up, coarse);
            }
            Action::Edit => self.editing = Some(String::new()),
            Action::Relabel => return vec![Command::Relabel],
            Action::Refilter => return vec![Command::Refilter],
            Action::EndStep => return vec![Command::EndTimeStep],
            Action::ToggleTruth => {
                self.show_truth = !self.show_truth;
                self.message = Some(match (self.show_truth, view.truth.is_some()) {
                    (_, false) => "no ground truth for this mission".into(),
                    (true, true) => "ground truth shown (x on the map)".into(),
                    (false, true) => "ground truth hidden".into(),
                });
            }
            Action::ToggleReadings => {
                self.color_readings = !self.color_readings;
                self.message = Some(if self.color_readings {
                    "readings coloured by count rate".into()
                } else {
                    "path drawn plain".into()
                });
            }
            Action::ToggleRejected => {
                self.show_rejected = !self.show_rejected;
                self.selected_candidate = None;
                let n = view
                    .candidates
                    .iter()
                    .filter(|c| c.status == Status::Rejected)
                    .count();
                self.message = Some(if self.show_rejected {
                    format!("{n} rejected candidates listed")
                } else {
                    "rejected candidates hidden".into()
                });
            }
            Action::Detail => {
                if self.selected_candidate.is_none() && !self.shown(view).is_empty() {
                    self.selected_candidate = Some(0);
                }
                self.detail = !self.detail && self.selected_candidate.is_some();
                if self.selected_candidate.is_none() {
                    self.message = Some("no candidate to show yet".into());
                }
            }
            Action::EventLog => self.event_log = Some(EventLogState::default()),
            Action::Snapshot => {
                self.message = Some("saving a snapshot (see the event log)".into());
                return vec![Command::Snapshot];
            }
            Action::ToggleSideView => self.side_view = !self.side_view,
            Action::ToggleContamination => {
                let show = !self.shows_contamination(view);
                self.contamination = Some(show);
                // A finished survey's map is kept fitted to it; a running one's is refitted.
                if show && !(view.finished && view.contamination.is_some()) {
                    self.message = Some("fitting the contamination map (see the event log)".into());
                    return vec![Command::FitMap];
                }
            }
            Action::NextCandidate | Action::PrevCandidate => {
                let n = self.shown(view).len();
                self.selected_candidate = match (n, self.selected_candidate) {
                    (0, _) => None,
                    (_, None) => Some(if action == Action::NextCandidate {
                        0
                    } else {
                        n - 1
                    }),
                    (_, Some(i)) if action == Action::NextCandidate => Some((i + 1) % n),
                    (_, Some(i)) => Some((i + n - 1) % n),
                };
            }
        }
        Vec::new()
    }

    /// The map draws the contamination map rather than the particle density.
    pub fn shows_contamination(&self, view: &EngineView) -> bool {
        view.contamination.is_some() && self.contamination.unwrap_or(true)
    }

    /// The parameters to change: the ones last sent while the view has not caught up.
    fn base_params(&mut self, view: &EngineView) -> Params {
        match &self.sent {
            Some((p, at)) if *p != view.params && at.elapsed() < SENT_PATIENCE => p.clone(),
            _ => {
                self.sent = None;
                view.params.clone()
            }
        }
    }

    fn send_params(&mut self, params: Params) -> Vec<Command> {
        self.sent = Some((params.clone(), std::time::Instant::now()));
        vec![Command::SetParams(Box::new(params))]
    }

    fn nudge(&mut self, view: &EngineView, up: bool, coarse: bool) -> Vec<Command> {
        let spec = &PARAMS[self.selected_param];
        let base = self.base_params(view);
        let current = spec.value(&base, view.stats.bg_thresh);
        let next = match spec.step {
            Step::Times(f, c) => {
                let k = if coarse { c } else { f };
                if up { current * k } else { current / k }
            }
            Step::Plus(f, c) | Step::Count(f, c) => {
                let k = if coarse { c } else { f };
                if up { current + k } else { current - k }
            }
        };
        self.propose(view, spec, next)
    }

    /// Check a new value against the engine's rules; refused values are never sent.
    fn propose(&mut self, view: &EngineView, spec: &ParamSpec, value: f64) -> Vec<Command> {
        let mut params = self.base_params(view);
        (spec.set)(&mut params, value);
        let span = crate::engine::params::span_of(&view.area_min, &view.area_max);
        match params.validate_for_span(span) {
            Ok(()) => self.send_params(params),
            Err(why) => {
                self.message = Some(format!("refused: {why}"));
                Vec::new()
            }
        }
    }

    /// The candidates the table lists, in its order (with the rejected ones after `x`).
    pub fn shown<'a>(&self, view: &'a EngineView) -> Vec<&'a crate::estimate::labeling::Candidate> {
        let mut list = shown(view);
        if self.show_rejected {
            list.extend(
                view.candidates
                    .iter()
                    .filter(|c| c.status == Status::Rejected),
            );
        }
        list
    }

    /// A left click at terminal cell `(col, row)`: a row of the candidate table, or the
    /// candidate nearest the click on the map (within two cells), becomes the selection.
    pub fn click(&mut self, col: u16, row: u16, view: &EngineView, areas: &super::app::Areas) {
        let list = self.shown(view);
        let inside = |r: &ratatui::layout::Rect| {
            col >= r.x && col < r.x + r.width && row >= r.y && row < r.y + r.height
        };
        if inside(&areas.candidates) {
            // Border and header rows come first.
            let i = row.saturating_sub(areas.candidates.y + 2) as usize;
            if row >= areas.candidates.y + 2 && i < list.len() {
                self.selected_candidate = Some(i);
            }
            return;
        }
        if !inside(&areas.map) {
            return;
        }
        let Some(plot) = super::map::plot_rect(areas.map) else {
            return;
        };
        let (px, py, pw, ph) = (plot.x, plot.y, plot.width, plot.height);
        if col < px || row < py {
            return;
        }
        let side = view.side.is_some() && self.side_view;
        let (min, max) = super::map::bounds(view, self.side_view);
        let (xlo, xhi, vlo, vhi) = (min[0], max[0], min[1], max[1]);
        let cell_x = (xhi - xlo) / f64::from(pw);
        let cell_v = (vhi - vlo) / f64::from(ph);
        let x = xlo + (f64::from(col - px) + 0.5) * cell_x;
        let v = vhi - (f64::from(row - py) + 0.5) * cell_v;
        let best = list
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let cv = if side { c.source.z() } else { c.source.y() };
                let (dx, dv) = ((c.source.x() - x) / cell_x, (cv - v) / cell_v);
                (i, dx.hypot(dv))
            })
            .filter(|(_, d)| *d <= 2.0)
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((i, _)) = best {
            self.selected_candidate = Some(i);
        }
    }

    fn event_log_key(&mut self, key: KeyEvent, view: &EngineView) -> Vec<Command> {
        let Some(log) = self.event_log.as_mut() else {
            return Vec::new();
        };
        let page = 10;
        if log.typing {
            match key.code {
                KeyCode::Esc | KeyCode::Enter => log.typing = false,
                KeyCode::Backspace => {
                    log.filter.pop();
                }
                KeyCode::Char(c) if log.filter.len() < 40 => log.filter.push(c),
                _ => {}
            }
            log.back = 0;
            return Vec::new();
        }
        let total = log.matching(view).len();
        match key.code {
            KeyCode::Esc | KeyCode::Char('e' | 'q') => self.event_log = None,
            KeyCode::Char('/') => log.typing = true,
            KeyCode::Up => log.back = (log.back + 1).min(total.saturating_sub(1)),
            KeyCode::Down => log.back = log.back.saturating_sub(1),
            KeyCode::PageUp => log.back = (log.back + page).min(total.saturating_sub(1)),
            KeyCode::PageDown => log.back = log.back.saturating_sub(page),
            KeyCode::Home => log.back = total.saturating_sub(1),
            KeyCode::End => log.back = 0,
            _ => {}
        }
        Vec::new()
    }

    fn edit_key(&mut self, key: KeyEvent, view: &EngineView) -> Vec<Command> {
        let Some(buf) = self.editing.as_mut() else {
            return Vec::new();
        };
        match key.code {
            KeyCode::Esc => self.editing = None,
            KeyCode::Backspace => {
                buf.pop();
            }
            KeyCode::Char(c)
                if (c.is_ascii_alphanumeric() || "+-.".contains(c)) && buf.len() < 24 =>
            {
                buf.push(c)
            }
            KeyCode::Enter => {
                let text = buf.trim().to_string();
                self.editing = None;
                let spec = &PARAMS[self.selected_param];
                if spec.name == "bg_thresh" && text.eq_ignore_ascii_case("auto") {
                    let mut params = self.base_params(view);
                    params.bg_thresh = None;
                    return self.send_params(params);
                }
                return match text.parse::<f64>() {
                    Ok(v) if v.is_finite() => self.propose(view, spec, v),
                    _ => {
                        self.message = Some(format!("refused: `{text}` is not a number"));
                        Vec::new()
                    }
                };
            }
            _ => {}
        }
        Vec::new()
    }
}

/// Candidates the table shows (not rejected), in the order shown.
pub fn shown(view: &EngineView) -> Vec<&crate::estimate::labeling::Candidate> {
    let mut list: Vec<_> = view
        .candidates
        .iter()
        .filter(|c| c.status != Status::Rejected)
        .collect();
    list.sort_by(|a, b| {
        (a.status != Status::Resolved)
            .cmp(&(b.status != Status::Resolved))
            .then(b.confidence.total_cmp(&a.confidence))
    });
    list
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tui::testing::sample_view;

    fn key(c: KeyCode) -> KeyEvent {
        KeyEvent::new(c, KeyModifiers::NONE)
    }

    #[test]
    fn right_raises_the_selected_parameter_and_shift_raises_it_more() {
        let view = sample_view();
        let fine = UiState::default().handle_key(key(KeyCode::Right), &view);
        let coarse = UiState::default()
            .handle_key(KeyEvent::new(KeyCode::Right, KeyModifiers::SHIFT), &view);
        let (Command::SetParams(a), Command::SetParams(b)) = (&fine[0], &coarse[0]) else {
            panic!("{fine:?} {coarse:?}")
        };
        assert!((a.fusion_range_m - view.params.fusion_range_m * 1.1).abs() < 1e-9);
        assert!((b.fusion_range_m - view.params.fusion_range_m * 1.5).abs() < 1e-9);
    }

    #[test]
    fn quick_presses_before_the_view_catches_up_each_count() {
        let view = sample_view();
        let mut ui = UiState::default();
        let mut last = None;
        for _ in 0..3 {
            last = ui.handle_key(key(KeyCode::Right), &view).pop();
        }
        let Some(Command::SetParams(p)) = last else {
            panic!("{last:?}")
        };
        let want = view.params.fusion_range_m * 1.1f64.powi(3);
        assert!(
            (p.fusion_range_m - want).abs() < 1e-9,
            "{}",
            p.fusion_range_m
        );
        // Once the view shows the change, it is the base again.
        let caught_up = EngineView {
            params: (*p).clone(),
            ..view.clone()
        };
        ui.handle_key(key(KeyCode::Left), &caught_up);
        assert_eq!(
            ui.sent.as_ref().map(|s| s.0.fusion_range_m),
            Some(want / 1.1)
        );
    }

    #[test]
    fn typed_values_apply_and_invalid_ones_are_refused_with_a_message() {
        let view = sample_view();
        let mut ui = UiState {
            selected_param: 4,
            ..UiState::default()
        };
        ui.handle_key(key(KeyCode::Enter), &view);
        for c in "0.6".chars() {
            ui.handle_key(key(KeyCode::Char(c)), &view);
        }
        let cmds = ui.handle_key(key(KeyCode::Enter), &view);
        assert!(matches!(&cmds[..], [Command::SetParams(p)] if p.confidence_thresh == 0.6));
        ui.handle_key(key(KeyCode::Enter), &view);
        for c in "1.7".chars() {
            ui.handle_key(key(KeyCode::Char(c)), &view);
        }
        assert!(ui.handle_key(key(KeyCode::Enter), &view).is_empty());
        assert!(
            ui.message
                .as_deref()
                .unwrap_or("")
                .contains("confidence_thresh"),
            "{:?}",
            ui.message
        );
        ui.handle_key(key(KeyCode::Enter), &view);
        ui.handle_key(key(KeyCode::Char('x')), &view);
        assert!(ui.handle_key(key(KeyCode::Enter), &view).is_empty());
        assert!(ui.message.as_deref().unwrap_or("").contains("not a number"));
    }

    #[test]
    fn lowering_a_threshold_below_zero_is_refused() {
        let view = sample_view();
        let mut ui = UiState {
            selected_param: 4,
            ..UiState::default()
        };
        let mut p = view.params.clone();
        p.confidence_thresh = 0.0;
        let v2 = EngineView {
            params: p,
            ..view.clone()
        };
        assert!(
            ui.handle_key(KeyEvent::new(KeyCode::Left, KeyModifiers::SHIFT), &v2)
                .is_empty()
        );
        assert!(ui.message.is_some());
    }

    #[test]
    fn relabel_pause_speed_and_quit_send_commands() {
        let view = sample_view();
        let mut ui = UiState::default();
        assert_eq!(
            ui.handle_key(key(KeyCode::Char('r')), &view),
            vec![Command::Relabel]
        );
        assert_eq!(
            ui.handle_key(key(KeyCode::Char(' ')), &view),
            vec![Command::SetPaused(true)]
        );
        assert_eq!(
            ui.handle_key(key(KeyCode::Char(']')), &view),
            vec![Command::SetSpeed(50.0)]
        );
        assert_eq!(
            ui.handle_key(key(KeyCode::Char('[')), &view),
            vec![Command::SetSpeed(10.0)]
        );
        assert_eq!(
            ui.handle_key(key(KeyCode::Char('n')), &view),
            vec![Command::EndTimeStep]
        );
        assert!(!ui.quit);
        assert_eq!(
            ui.handle_key(key(KeyCode::Char('q')), &view),
            vec![Command::Quit]
        );
        assert!(ui.quit);
    }

    #[test]
    fn quitting_a_live_mission_asks_first() {
        let view = EngineView {
            feed: Feed::Live {
                waiting: false,
                held: 0,
                held_for: crate::app::view::HeldFor::CatchUp,
            },
            finished: false,
            ..sample_view()
        };
        let mut ui = UiState::default();
        assert!(ui.handle_key(key(KeyCode::Char('q')), &view).is_empty());
        assert!(
            ui.message
                .as_deref()
                .unwrap_or("")
                .contains("stop the live")
        );
        assert!(ui.handle_key(key(KeyCode::Char('n')), &view).is_empty());
        assert!(!ui.quit);
        ui.handle_key(key(KeyCode::Char('q')), &view);
        assert_eq!(
            ui.handle_key(key(KeyCode::Char('y')), &view),
            vec![Command::Quit]
        );
        let mut ui = UiState::default();
        let ctrl_c = KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL);
        assert_eq!(ui.handle_key(ctrl_c, &view), vec![Command::Quit]);
    }

    #[test]
    fn toggles_and_selection_change_only_the_view() {
        let view = sample_view();
        let mut ui = UiState::default();
        assert!(ui.handle_key(key(KeyCode::Char('t')), &view).is_empty());
        assert!(!ui.show_truth);
        ui.handle_key(key(KeyCode::Char('?')), &view);
        assert!(ui.help);
        ui.handle_key(key(KeyCode::Esc), &view);
        assert!(!ui.help);
        ui.handle_key(key(KeyCode::Tab), &view);
        assert_eq!(ui.selected_candidate, Some(0));
        ui.handle_key(KeyEvent::new(KeyCode::BackTab, KeyModifiers::SHIFT), &view);
        assert_eq!(ui.selected_candidate, Some(shown(&view).len() - 1));
        ui.handle_key(key(KeyCode::Up), &view);
        assert_eq!(ui.selected_param, PARAMS.len() - 1);
    }
}
