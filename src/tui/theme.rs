//! Colours and markers. Only the 16 ANSI colours are used, so 16-colour terminals show the
//! same thing; `NO_COLOR` drops colour entirely and emphasis falls back to bold/reverse.

use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;

/// `--theme`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum ThemeKind {
    #[default]
    Default,
    /// Blue-to-yellow ramp and no red/green distinctions (safe for deuteranopia and protanopia).
    ColorBlind,
}

/// `--marker`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum MarkerKind {
    #[default]
    Braille,
    Block,
    Dot,
}

/// Where the map's colour steps start, in multiples of the uniform share of the posterior
/// mass per cell. Below 2x a cell holds no more than the prior gave it: it stays dark, so
/// an early or freshly re-filtered run shows no false hot spots.
pub const DENSITY_STEPS: [f32; 5] = [2.0, 4.0, 8.0, 16.0, 32.0];

#[derive(Debug, Clone, PartialEq)]
pub struct Theme {
    pub color: bool,
    /// Density ramp from sparse to dense.
    pub ramp: Vec<Color>,
    pub particles: Color,
    pub path: Color,
    /// Readings coloured by count rate, low to high.
    pub counts: Vec<Color>,
    pub resolved: Style,
    pub candidate: Style,
    pub truth: Style,
    pub robot: Style,
    pub selected: Style,
    pub title: Style,
    pub dim: Style,
    pub marker: Marker,
}

impl Theme {
    pub fn new(kind: ThemeKind, marker: MarkerKind, no_color: bool) -> Theme {
        let marker = match marker {
            MarkerKind::Braille => Marker::Braille,
            MarkerKind::Block => Marker::Block,
            MarkerKind::Dot => Marker::Dot,
        };
        let bold = Style::default().add_modifier(Modifier::BOLD);
        if no_color {
            return Theme {
                color: false,
                ramp: Vec::new(),
                particles: Color::Reset,
                path: Color::Reset,
                counts: vec![Color::Reset],
                resolved: bold.add_modifier(Modifier::REVERSED),
                candidate: bold,
                truth: Style::default(),
                robot: bold,
                selected: Style::default().add_modifier(Modifier::REVERSED),
                title: bold,
                dim: Style::default().add_modifier(Modifier::DIM),
                marker,
            };
        }
        let (ramp, counts, resolved, candidate) = match kind {
            ThemeKind::Default => (
                vec![
                    Color::Blue,
                    Color::Cyan,
                    Color::Green,
                    Color::Yellow,
                    Color::Red,
                ],
                vec![Color::DarkGray, Color::Gray, Color::Yellow, Color::LightRed],
                Color::LightGreen,
                Color::LightYellow,
            ),
            ThemeKind::ColorBlind => (
                vec![
                    Color::Blue,
                    Color::LightBlue,
                    Color::Gray,
                    Color::Yellow,
                    Color::LightYellow,
                ],
                vec![
                    Color::DarkGray,
                    Color::Blue,
                    Color::LightBlue,
                    Color::Yellow,
                ],
                Color::LightYellow,
                Color::LightCyan,
            ),
        };
        Theme {
            color: true,
            ramp,
            particles: Color::White,
            path: Color::DarkGray,
            counts,
            resolved: bold.fg(Color::Black).bg(resolved),
            candidate: bold.fg(candidate),
            truth: Style::default().fg(Color::LightMagenta),
            robot: bold.fg(Color::LightCyan),
            selected: Style::default().add_modifier(Modifier::REVERSED),
            title: bold.fg(Color::Cyan),
            dim: Style::default().fg(Color::DarkGray),
            marker,
        }
    }

    /// Background for a cell holding `x` times the uniform share of the posterior mass
    /// (`DensityGrid::times_uniform`); `None` below the scale's first step (and without
    /// colour). The steps double: `DENSITY_STEPS`.
    pub fn density_color(&self, x: f32) -> Option<Color> {
        if !self.color || self.ramp.is_empty() {
            return None;
        }
        let i = DENSITY_STEPS.iter().rposition(|&s| x >= s)?;
        Some(self.ramp[i.min(self.ramp.len() - 1)])
    }

    /// Colour of a reading with rate `cps` when the highest is `max_cps` (log scale).
    pub fn count_color(&self, cps: f64, max_cps: f64) -> Color {
        let f = if max_cps > 1.0 {
            (cps.max(1.0).ln() / max_cps.ln()).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let i = ((f * self.counts.len() as f64) as usize).min(self.counts.len() - 1);
        self.counts[i]
    }
}
