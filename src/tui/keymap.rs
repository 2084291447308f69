//! The one keymap: key handling and the help overlay both read it.

use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

/// What a key does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    Help,
    Quit,
    Pause,
    Slower,
    Faster,
    PrevParam,
    NextParam,
    Decrease,
    Increase,
    DecreaseCoarse,
    IncreaseCoarse,
    Edit,
    Relabel,
    Refilter,
    EndStep,
    ToggleTruth,
    ToggleReadings,
    ToggleSideView,
    ToggleContamination,
    NextCandidate,
    PrevCandidate,
    EventLog,
    ToggleRejected,
    Detail,
    Snapshot,
}

/// One key binding: the key, how the help overlay names it, and what it does.
#[derive(Debug, Clone, Copy)]
pub struct Binding {
    pub code: KeyCode,
    /// Only CONTROL and SHIFT are compared (SHIFT only for non-character keys: `R` is
    /// already a different character from `r`).
    pub modifiers: KeyModifiers,
    pub label: &'static str,
    pub action: Action,
    pub help: &'static str,
}

const fn bind(
    code: KeyCode,
    modifiers: KeyModifiers,
    label: &'static str,
    action: Action,
    help: &'static str,
) -> Binding {
    Binding {
        code,
        modifiers,
        label,
        action,
        help,
    }
}

const NONE: KeyModifiers = KeyModifiers::NONE;
const SHIFT: KeyModifiers = KeyModifiers::SHIFT;
const CTRL: KeyModifiers = KeyModifiers::CONTROL;

pub const KEYMAP: &[Binding] = &[
    bind(
        KeyCode::Char('?'),
        NONE,
        "?",
        Action::Help,
        "show / hide this help",
    ),
    bind(KeyCode::Char('q'), NONE, "q", Action::Quit, "quit"),
    bind(KeyCode::Char('c'), CTRL, "Ctrl-C", Action::Quit, "quit"),
    bind(
        KeyCode::Char(' '),
        NONE,
        "space",
        Action::Pause,
        "pause / resume",
    ),
    bind(
        KeyCode::Char('['),
        NONE,
        "[",
        Action::Slower,
        "replay slower",
    ),
    bind(
        KeyCode::Char(']'),
        NONE,
        "]",
        Action::Faster,
        "replay faster",
    ),
    bind(
        KeyCode::Up,
        NONE,
        "Up",
        Action::PrevParam,
        "select the parameter above",
    ),
    bind(
        KeyCode::Down,
        NONE,
        "Down",
        Action::NextParam,
        "select the parameter below",
    ),
    bind(
        KeyCode::Left,
        NONE,
        "Left",
        Action::Decrease,
        "decrease the parameter",
    ),
    bind(
        KeyCode::Right,
        NONE,
        "Right",
        Action::Increase,
        "increase the parameter",
    ),
    bind(
        KeyCode::Left,
        SHIFT,
        "Shift-Left",
        Action::DecreaseCoarse,
        "decrease, coarse step",
    ),
    bind(
        KeyCode::Right,
        SHIFT,
        "Shift-Right",
        Action::IncreaseCoarse,
        "increase, coarse step",
    ),
    bind(
        KeyCode::Enter,
        NONE,
        "Enter",
        Action::Edit,
        "type a value (Enter applies, Esc cancels)",
    ),
    bind(
        KeyCode::Char('r'),
        NONE,
        "r",
        Action::Relabel,
        "relabel now: cluster and label the current particles",
    ),
    bind(
        KeyCode::Char('R'),
        NONE,
        "R",
        Action::Refilter,
        "re-filter every reading so far, then relabel",
    ),
    bind(
        KeyCode::Char('n'),
        NONE,
        "n",
        Action::EndStep,
        "end the time step now",
    ),
    bind(
        KeyCode::Char('t'),
        NONE,
        "t",
        Action::ToggleTruth,
        "show / hide the ground truth",
    ),
    bind(
        KeyCode::Char('c'),
        NONE,
        "c",
        Action::ToggleReadings,
        "colour readings by counts / plain path",
    ),
    bind(
        KeyCode::Char('v'),
        NONE,
        "v",
        Action::ToggleSideView,
        "3-D runs: map from above (x-y) / from the side (x-z)",
    ),
    bind(
        KeyCode::Char('m'),
        NONE,
        "m",
        Action::ToggleContamination,
        "contamination map (fitted now) / particle density",
    ),
    bind(
        KeyCode::Tab,
        NONE,
        "Tab",
        Action::NextCandidate,
        "select the next candidate",
    ),
    bind(
        KeyCode::BackTab,
        SHIFT,
        "Shift-Tab",
        Action::PrevCandidate,
        "select the previous candidate",
    ),
    bind(
        KeyCode::Char('i'),
        NONE,
        "i",
        Action::Detail,
        "candidate details: c_k, support, neighbours, residuals",
    ),
    bind(
        KeyCode::Char('x'),
        NONE,
        "x",
        Action::ToggleRejected,
        "list / hide the rejected candidates",
    ),
    bind(
        KeyCode::Char('e'),
        NONE,
        "e",
        Action::EventLog,
        "the whole event log: scroll, / filters",
    ),
    bind(
        KeyCode::Char('s'),
        NONE,
        "s",
        Action::Snapshot,
        "snapshot: report JSON and map SVG beside the log",
    ),
];

fn relevant(code: KeyCode, modifiers: KeyModifiers) -> KeyModifiers {
    let mask = if matches!(code, KeyCode::Char(_)) {
        CTRL
    } else {
        CTRL | SHIFT
    };
    modifiers & mask
}

/// The action bound to a key press, if any.
pub fn lookup(key: &KeyEvent) -> Option<Action> {
    let mods = relevant(key.code, key.modifiers);
    KEYMAP
        .iter()
        .find(|b| b.code == key.code && relevant(b.code, b.modifiers) == mods)
        .map(|b| b.action)
}

/// Keys bound twice (should be none).
pub fn duplicates() -> Vec<&'static str> {
    let mut out = Vec::new();
    for (i, a) in KEYMAP.iter().enumerate() {
        if KEYMAP[..i].iter().any(|b| {
            b.code == a.code && relevant(b.code, b.modifiers) == relevant(a.code, a.modifiers)
        }) {
            out.push(a.label);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_key_is_bound_twice() {
        assert_eq!(duplicates(), Vec::<&str>::new());
    }

    #[test]
    fn shift_selects_the_coarse_step_and_case_selects_refilter() {
        assert_eq!(
            lookup(&KeyEvent::new(KeyCode::Right, NONE)),
            Some(Action::Increase)
        );
        assert_eq!(
            lookup(&KeyEvent::new(KeyCode::Right, SHIFT)),
            Some(Action::IncreaseCoarse)
        );
        assert_eq!(
            lookup(&KeyEvent::new(KeyCode::Char('R'), SHIFT)),
            Some(Action::Refilter)
        );
        assert_eq!(
            lookup(&KeyEvent::new(KeyCode::Char('r'), NONE)),
            Some(Action::Relabel)
        );
        assert_eq!(
            lookup(&KeyEvent::new(KeyCode::Char('c'), CTRL)),
            Some(Action::Quit)
        );
        assert_eq!(
            lookup(&KeyEvent::new(KeyCode::Char('c'), NONE)),
            Some(Action::ToggleReadings)
        );
        assert_eq!(lookup(&KeyEvent::new(KeyCode::Char('z'), NONE)), None);
    }
}
