//! What the operator (or a replayed log) asks of the engine, and how commands and
//! parameter changes are named in the event log and the MCAP log.

use crate::engine::Params;

/// What the operator (or a replayed log) asks of the engine.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    SetPaused(bool),
    /// Replay speed factor (`f64::INFINITY`: as fast as the engine goes).
    SetSpeed(f64),
    SetParams(Box<Params>),
    /// Cluster and label again now, on the current particles.
    Relabel,
    /// Rebuild the particles from every reading so far, then relabel.
    Refilter,
    /// End the current time step now.
    EndTimeStep,
    /// Save the state as it stands (report JSON and map SVG) next to the log.
    Snapshot,
    /// Fit the contamination map to the evidence now (the operator's `m`).
    FitMap,
    Quit,
}

impl Command {
    /// The command's name in the log's `/console/commands` (`rad.Command.command`): the
    /// one place it is spelled, for writing and for reading back.
    pub fn name(&self) -> &'static str {
        match self {
            Command::SetPaused(true) => "pause",
            Command::SetPaused(false) => "resume",
            Command::SetSpeed(_) => "speed",
            Command::SetParams(_) => "set_params",
            Command::Relabel => "relabel",
            Command::Refilter => "refilter",
            Command::EndTimeStep => "end_time_step",
            Command::Snapshot => "snapshot",
            Command::FitMap => "fit_map",
            Command::Quit => "quit",
        }
    }

    /// A recorded command that changes the engine, as `--with-commands` re-applies it
    /// (`params`: the recorded parameters of a `set_params`). Console-only ones (pause,
    /// speed, snapshot, fit_map, quit) give `None`: they change nothing a replay reproduces.
    pub fn replayable(name: &str, params: Option<Params>) -> Option<Command> {
        if let Some(p) = params {
            let set = Command::SetParams(Box::new(p));
            if set.name() == name {
                return Some(set);
            }
        }
        [Command::Relabel, Command::Refilter, Command::EndTimeStep]
            .into_iter()
            .find(|c| c.name() == name)
    }
}

/// A replay speed as the status line and the log show it: `x20`, `max`.
pub fn speed_label(speed: f64) -> String {
    if speed.is_infinite() {
        "max".into()
    } else {
        format!("x{speed}")
    }
}

/// One line per parameter that differs: `name old -> new`, numbers without float noise.
pub fn param_changes(old: &Params, new: &Params) -> Vec<String> {
    let (Ok(a), Ok(b)) = (serde_json::to_value(old), serde_json::to_value(new)) else {
        return Vec::new();
    };
    let (Some(a), Some(b)) = (a.as_object(), b.as_object()) else {
        return Vec::new();
    };
    let show = |v: &serde_json::Value| match v.as_f64() {
        Some(x) if v.is_f64() => crate::engine::params::round_for_message(x),
        _ => v.to_string(),
    };
    a.iter()
        .filter(|(k, v)| b.get(*k) != Some(v))
        .map(|(k, v)| {
            let n = b.get(k).cloned().unwrap_or_default();
            format!("{k} {} -> {}", show(v), show(&n))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn param_changes_name_each_changed_key() {
        let p = Params::derive(crate::engine::SurveyShape::unit_room());
        let mut q = p.clone();
        q.k = 5;
        assert_eq!(param_changes(&p, &q), vec!["k 3 -> 5".to_string()]);
        let mut r = p.clone();
        r.fusion_range_m = 1.5 * 1.1;
        assert_eq!(
            param_changes(&p, &r),
            vec![format!("fusion_range_m {} -> 1.65", p.fusion_range_m)]
        );
    }

    #[test]
    fn engine_commands_read_back_from_their_names_and_console_ones_do_not() {
        let p = Params::derive(crate::engine::SurveyShape::unit_room());
        for cmd in [
            Command::SetParams(Box::new(p.clone())),
            Command::Relabel,
            Command::Refilter,
            Command::EndTimeStep,
        ] {
            assert_eq!(
                Command::replayable(cmd.name(), Some(p.clone())),
                Some(cmd.clone()),
                "{}",
                cmd.name()
            );
        }
        for cmd in [
            Command::SetPaused(true),
            Command::SetSpeed(2.0),
            Command::Snapshot,
            Command::Quit,
        ] {
            assert_eq!(Command::replayable(cmd.name(), Some(p.clone())), None);
        }
        assert_eq!(Command::replayable("set_params", None), None);
    }
}
