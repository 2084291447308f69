//! The map: weighted particle density as a colour ramp per cell, particles as braille dots
//! over it, the robot's path and readings, candidates, resolved sources and the truth.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::Style;
use ratatui::text::{Line, Span};
use ratatui::widgets::canvas::{Canvas, Points};
use ratatui::widgets::{Block, Widget};

use super::state::{UiState, shown};
use super::theme::Theme;
use crate::app::view::EngineView;
use crate::estimate::labeling::Status;

pub struct MapWidget<'a> {
    pub view: &'a EngineView,
    pub ui: &'a UiState,
    pub theme: &'a Theme,
}

/// Tick labels for an axis from `lo` to `hi` metres.
fn ticks(lo: f64, hi: f64) -> [f64; 3] {
    [lo, (lo + hi) / 2.0, hi]
}

fn label(v: f64) -> String {
    if (v - v.round()).abs() < 0.05 {
        format!("{v:.0}")
    } else {
        format!("{v:.1}")
    }
}

impl Widget for MapWidget<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let v = self.view;
        // From above (x-y), or for a 3-D run from the side (x-z) when the operator asks.
        let side = v.side.as_ref().filter(|_| self.ui.side_view);
        let (min, max) = match side {
            Some(s) => ([v.area_min[0], s.z_min], [v.area_max[0], s.z_max]),
            None => (v.area_min, v.area_max),
        };
        let (particles, path, density) = match side {
            Some(s) => (&s.particles, &s.path, &s.density),
            None => (&v.particles, &v.path, &v.density),
        };
        let vertical = |s: &crate::model::Source| if side.is_some() { s.z() } else { s.y() };
        let title = format!(
            " map {}{}x{} m ",
            match (v.side.is_some(), side.is_some()) {
                (false, _) => "",
                (true, false) => "x-y (v: side) ",
                (true, true) => "x-z (v: top) ",
            },
            label(max[0] - min[0]),
            label(max[1] - min[1])
        );
        let block = Block::bordered().title(Span::styled(title, self.theme.title));
        let inner = block.inner(area);
        block.render(area, buf);
        if inner.width < 8 || inner.height < 3 {
            return;
        }
        // Left strip for y labels, bottom row for x labels.
        let ylab = 5u16;
        let plot = Rect {
            x: inner.x + ylab,
            y: inner.y,
            width: inner.width - ylab,
            height: inner.height - 1,
        };
        for (k, t) in ticks(min[1], max[1]).iter().enumerate() {
            let row = match k {
                0 => plot.y + plot.height - 1,
                1 => plot.y + plot.height / 2,
                _ => plot.y,
            };
            buf.set_string(inner.x, row, format!("{:>4}", label(*t)), self.theme.dim);
        }
        let xrow = inner.y + inner.height - 1;
        for (k, t) in ticks(min[0], max[0]).iter().enumerate() {
            let text = label(*t);
            let col = match k {
                0 => plot.x,
                1 => plot.x + plot.width / 2 - text.len() as u16 / 2,
                _ => plot.x + plot.width - text.len() as u16,
            };
            buf.set_string(col, xrow, &text, self.theme.dim);
        }
        let shown = shown(v);
        let selected = self
            .ui
            .selected_candidate
            .and_then(|i| shown.get(i))
            .map(|c| c.id);
        let max_cps = path.iter().map(|p| p.2).fold(1.0, f64::max);
        let canvas = Canvas::default()
            .marker(self.theme.marker)
            .x_bounds([min[0], max[0]])
            .y_bounds([min[1], max[1]])
            .paint(|ctx| {
                ctx.draw(&Points {
                    coords: particles,
                    color: self.theme.particles,
                });
                ctx.layer();
                if self.ui.color_readings && self.theme.color {
                    for bucket in 0..self.theme.counts.len() {
                        let color = self.theme.counts[bucket];
                        let pts: Vec<(f64, f64)> = path
                            .iter()
                            .filter(|p| self.theme.count_color(p.2, max_cps) == color)
                            .map(|p| (p.0, p.1))
                            .collect();
                        ctx.draw(&Points {
                            coords: &pts,
                            color,
                        });
                    }
                } else {
                    let pts: Vec<(f64, f64)> = path.iter().map(|p| (p.0, p.1)).collect();
                    ctx.draw(&Points {
                        coords: &pts,
                        color: self.theme.path,
                    });
                }
                ctx.layer();
                if self.ui.show_truth
                    && let Some(truth) = &v.truth
                {
                    for s in truth {
                        ctx.print(s.x(), vertical(s), Line::styled("x", self.theme.truth));
                    }
                }
                for c in &shown {
                    let mut style = if c.status == Status::Resolved {
                        self.theme.resolved
                    } else {
                        self.theme.candidate
                    };
                    if Some(c.id) == selected {
                        style = style.patch(self.theme.selected);
                    }
                    let text = if c.status == Status::Resolved {
                        format!("*{}", c.id)
                    } else {
                        format!("{}", c.id)
                    };
                    ctx.print(c.source.x(), vertical(&c.source), Line::styled(text, style));
                }
                if let Some(&(x, y, _)) = path.last() {
                    ctx.print(x, y, Line::styled("@", self.theme.robot));
                }
            });
        canvas.render(plot, buf);
        // Density under everything, at cell resolution (the canvas reset the background).
        for row in 0..plot.height {
            for col in 0..plot.width {
                let u = (col as f64 + 0.5) / plot.width as f64;
                let vv = 1.0 - (row as f64 + 0.5) / plot.height as f64;
                if let Some(color) = self.theme.density_color(density.at(u, vv))
                    && let Some(cell) = buf.cell_mut((plot.x + col, plot.y + row))
                    && cell.bg == ratatui::style::Color::Reset
                {
                    cell.set_style(Style::default().bg(color));
                }
            }
        }
    }
}
