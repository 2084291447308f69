//! The map: weighted particle density as a colour ramp per cell, particles as braille dots
//! over it, the robot's path and readings, candidates, resolved sources and the truth.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::Style;
use ratatui::text::{Line, Span};
use ratatui::widgets::canvas::{Canvas, Points};
use ratatui::widgets::{Block, Widget};

use super::state::UiState;
use super::theme::{DENSITY_STEPS, Theme};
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

/// Columns of the y-axis labels left of the plot.
const Y_LABELS: u16 = 5;

/// Where the map panel of `area` draws its plot: inside the border, right of the y labels,
/// above the x labels. `None` when too small to draw. Drawing and mouse hits both use it.
pub fn plot_rect(area: Rect) -> Option<Rect> {
    let inner = Block::bordered().inner(area);
    (inner.width >= 8 && inner.height >= 3).then(|| Rect {
        x: inner.x + Y_LABELS,
        y: inner.y,
        width: inner.width - Y_LABELS,
        height: inner.height - 1,
    })
}

/// The map's extent: x-y from above, or x-z from the side for a 3-D run when `side_view`.
pub fn bounds(view: &EngineView, side_view: bool) -> ([f64; 2], [f64; 2]) {
    match view.side.as_ref().filter(|_| side_view) {
        Some(s) => ([view.area_min[0], s.z_min], [view.area_max[0], s.z_max]),
        None => (view.area_min, view.area_max),
    }
}

impl Widget for MapWidget<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let v = self.view;
        // From above (x-y), or for a 3-D run from the side (x-z) when the operator asks.
        let side = v.side.as_ref().filter(|_| self.ui.side_view);
        let (min, max) = bounds(v, self.ui.side_view);
        let (particles, path, density) = match side {
            Some(s) => (&s.particles, &s.path, &s.density),
            None => (&v.particles, &v.path, &v.density),
        };
        let vertical = |s: &crate::model::Source| if side.is_some() { s.z() } else { s.y() };
        // The contamination map is of the ground: drawn from above only.
        let contamination = v
            .contamination
            .as_deref()
            .filter(|_| side.is_none() && self.ui.shows_contamination(v));
        let title = format!(
            " {}map {}{}x{} m ",
            if contamination.is_some() {
                "contamination "
            } else {
                ""
            },
            match (v.side.is_some(), side.is_some()) {
                (false, _) => "",
                (true, false) => "x-y (v: side) ",
                (true, true) => "x-z (v: top) ",
            },
            label(max[0] - min[0]),
            label(max[1] - min[1])
        );
        let plot_cols = plot_rect(area).map_or(0, |p| p.width);
        let mut block = Block::bordered().title(Span::styled(title, self.theme.title));
        if let Some(scale) = scale_bar(max[0] - min[0], plot_cols) {
            block = block.title_bottom(Line::styled(scale, self.theme.dim).right_aligned());
        }
        if self.theme.color {
            let legend = match contamination {
                Some(r) => self.contamination_legend(r.peak, area.width < 60),
                None => self.legend(area.width < 60),
            };
            block = block.title(legend.right_aligned());
        }
        let inner = block.inner(area);
        block.render(area, buf);
        let Some(plot) = plot_rect(area) else {
            return;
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
        let shown = self.ui.shown(v);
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
                // Braille shows 8 dots a cell; a block or dot marker fills the whole cell per
                // particle and would hide the map under a wall of marks, so with colour those
                // draw the density alone, and without colour a thinned sample.
                let braille = self.theme.marker == ratatui::symbols::Marker::Braille;
                if contamination.is_none() && (braille || !self.theme.color) {
                    let cells = (plot.width as usize * plot.height as usize).max(1);
                    let keep = if braille { particles.len() } else { cells / 6 };
                    let step = particles.len().div_ceil(keep.max(1)).max(1);
                    let thinned: Vec<(f64, f64)> =
                        particles.iter().step_by(step).copied().collect();
                    ctx.draw(&Points {
                        coords: &thinned,
                        color: self.theme.particles,
                    });
                }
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
        // Density (or the contamination map) under everything, pooled per drawn cell (the
        // canvas reset the background).
        let (cols, rows) = (plot.width as usize, plot.height as usize);
        let pooled = match contamination {
            Some(r) => contamination_steps(r, min, max, cols, rows),
            None => density.times_uniform(cols, rows, density.points),
        };
        for row in 0..rows {
            for col in 0..cols {
                if let Some(color) = self.theme.density_color(pooled[row * cols + col])
                    && let Some(cell) = buf.cell_mut((plot.x + col as u16, plot.y + row as u16))
                    && cell.bg == ratatui::style::Color::Reset
                {
                    cell.set_style(Style::default().bg(color));
                }
            }
        }
    }
}

impl MapWidget<'_> {
    /// ` mass x uniform 2 4 8 16 32+ ` (` x unif ...` when `narrow`), each number on its
    /// colour: the posterior mass a cell holds against the uniform prior's.
    fn legend(&self, narrow: bool) -> Line<'static> {
        let name = if narrow { " x unif" } else { " mass x uniform" };
        let last = DENSITY_STEPS.len() - 1;
        self.ramp_legend(name, 0, |i, step| {
            format!("{step:.0}{}", if i == last { "+" } else { "" })
        })
    }

    /// ` uCi/m^2 1.2e-4 2.4e-4 ... 1.9e-3 `: the intensity at which each colour starts.
    fn contamination_legend(&self, peak: f64, narrow: bool) -> Line<'static> {
        self.ramp_legend(" uCi/m^2", usize::from(narrow), |_, step| {
            format!("{:.1e}", peak * f64::from(step / TOP_STEP))
        })
    }

    /// `name` then each density step from `skip` on, labelled by `label(index, step)` on
    /// its colour.
    fn ramp_legend(
        &self,
        name: &'static str,
        skip: usize,
        label: impl Fn(usize, f32) -> String,
    ) -> Line<'static> {
        let mut spans = vec![Span::styled(name, self.theme.dim)];
        for (i, step) in DENSITY_STEPS.iter().enumerate().skip(skip) {
            let Some(color) = self.theme.density_color(*step) else {
                continue;
            };
            spans.push(Span::raw(" "));
            spans.push(Span::styled(
                label(i, *step),
                Style::default().bg(color).fg(ratatui::style::Color::Black),
            ));
        }
        spans.push(Span::raw(" "));
        Line::from(spans)
    }
}

/// The density ramp's top step: the contamination map's peak is drawn there.
const TOP_STEP: f32 = DENSITY_STEPS[DENSITY_STEPS.len() - 1];

/// The contamination map pooled into `cols x rows` drawn cells (row 0 at the top): each
/// the strongest map cell in it (a hotspot is never averaged away), as a multiple of
/// 1/`TOP_STEP` of the map's peak, so the density ramp's doubling steps read as halvings from the
/// peak. Cells without an estimate are 0 (not painted).
pub fn contamination_steps(
    raster: &crate::estimate::contamination::Raster,
    min: [f64; 2],
    max: [f64; 2],
    cols: usize,
    rows: usize,
) -> Vec<f32> {
    let (cols, rows) = (cols.max(1), rows.max(1));
    let (w, h) = ((max[0] - min[0]).max(1e-9), (max[1] - min[1]).max(1e-9));
    let mut top = vec![f32::NAN; cols * rows];
    // Each drawn cell's centre (map cells wider than a drawn cell), then every map cell into
    // the drawn cell it falls in (map cells narrower).
    for row in 0..rows {
        for col in 0..cols {
            let x = min[0] + (col as f64 + 0.5) * w / cols as f64;
            let y = max[1] - (row as f64 + 0.5) * h / rows as f64;
            if let Some(q) = raster.at(x, y) {
                top[row * cols + col] = q;
            }
        }
    }
    for cy in 0..raster.ny {
        for cx in 0..raster.nx {
            let q = raster.intensity[cy * raster.nx + cx];
            let x = raster.min[0] + (cx as f64 + 0.5) * raster.cell_m;
            let y = raster.min[1] + (cy as f64 + 0.5) * raster.cell_m;
            let (u, t) = ((x - min[0]) / w, (max[1] - y) / h);
            if q.is_nan() || !(0.0..1.0).contains(&u) || !(0.0..1.0).contains(&t) {
                continue;
            }
            let at = (t * rows as f64) as usize * cols + (u * cols as f64) as usize;
            if top[at].is_nan() || q > top[at] {
                top[at] = q;
            }
        }
    }
    let scale = if raster.peak > 0.0 {
        TOP_STEP / raster.peak as f32
    } else {
        0.0
    };
    top.iter()
        .map(|q| if q.is_nan() { 0.0 } else { q * scale })
        .collect()
}

/// `|--| 2 m`: a bar of a round length (1, 2 or 5 times a power of ten) near a quarter of
/// the plot's `cols` columns spanning `width_m`; `None` when the plot is too narrow.
pub fn scale_bar(width_m: f64, cols: u16) -> Option<String> {
    if !(width_m.is_finite() && width_m > 0.0) || cols < 16 {
        return None;
    }
    let per_col = width_m / f64::from(cols);
    let target = width_m / 4.0;
    let base = 10f64.powf(target.log10().floor());
    let length = [5.0, 2.0, 1.0]
        .iter()
        .map(|k| k * base)
        .find(|&l| l <= target)
        .unwrap_or(base);
    let n = ((length / per_col).round() as usize).max(2);
    Some(format!(" |{}| {} m ", "-".repeat(n - 2), label(length)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tui::testing::{initial_view, sample_view};
    use crate::tui::theme::{MarkerKind, ThemeKind};

    fn coloured_cells(view: &EngineView, marker: MarkerKind) -> (usize, Buffer) {
        let theme = Theme::new(ThemeKind::Default, marker, false);
        let area = Rect::new(0, 0, 60, 24);
        let mut buf = Buffer::empty(area);
        MapWidget {
            view,
            ui: &UiState::default(),
            theme: &theme,
        }
        .render(area, &mut buf);
        // Inside the border and the label strip, above the label row.
        let mut n = 0;
        for y in 1..22 {
            for x in 6..59 {
                if buf[(x, y)].bg != ratatui::style::Color::Reset {
                    n += 1;
                }
            }
        }
        (n, buf)
    }

    #[test]
    fn the_uniform_prior_paints_no_hot_spots_and_a_converged_run_does() {
        let (before, _) = coloured_cells(&initial_view(), MarkerKind::Braille);
        assert_eq!(before, 0, "an unconverged filter shows no density");
        let (after, buf) = coloured_cells(&sample_view(), MarkerKind::Braille);
        assert!(after > 5, "{after}");
        // The colour scale is in the top border, a scale bar in the bottom one.
        let row = |y| {
            (0..60)
                .map(|x| buf[(x, y)].symbol().to_string())
                .collect::<String>()
        };
        assert!(row(0).contains("mass x uniform 2 4 8 16 32+"), "{}", row(0));
        assert!(row(23).contains("| 2 m "), "{}", row(23));
    }

    #[test]
    fn with_a_block_marker_the_map_is_not_a_wall_and_candidates_stay_findable() {
        let view = sample_view();
        let (_, buf) = coloured_cells(&view, MarkerKind::Block);
        // The robot's path (300 readings) is drawn; 2,000 particles would fill most cells.
        let blocks = buf.content().iter().filter(|c| c.symbol() == "█").count();
        assert!(blocks < 53 * 21 / 8, "{blocks} block cells");
        let screen: String = buf.content().iter().map(|c| c.symbol()).collect();
        for c in crate::tui::state::shown(&view) {
            assert!(screen.contains(&format!("{}", c.id)), "#{} not drawn", c.id);
        }
    }

    #[test]
    fn the_contamination_map_is_drawn_where_it_lies_as_halvings_from_its_peak() {
        use crate::estimate::contamination::Raster;
        // A 100 x 100 raster of 0.1 m over 0..10 m: 1e-3 everywhere but a peak of 4e-3
        // in one fine cell near (7.5, 2.5), and no estimate left of x = 1 m.
        let mut intensity = vec![1e-3f32; 100 * 100];
        for row in 0..100 {
            for col in 0..10 {
                intensity[row * 100 + col] = f32::NAN;
            }
        }
        intensity[25 * 100 + 75] = 4e-3;
        let raster = Raster {
            min: [0.0, 0.0],
            cell_m: 0.1,
            nx: 100,
            ny: 100,
            sd: intensity.clone(),
            intensity,
            peak: 4e-3,
        };
        // Drawn at 10 x 5 cells of 1 x 2 m, row 0 at the top (y 8..10).
        let steps = contamination_steps(&raster, [0.0, 0.0], [10.0, 10.0], 10, 5);
        // The peak's drawn cell (column 7, row 3 from the top: y 2..4) holds it whole.
        assert_eq!(steps[3 * 10 + 7], 32.0);
        // Elsewhere a quarter of the peak: the density ramp's step 8.
        assert_eq!(steps[4], 8.0);
        // Nothing where the map has no cell.
        assert!((0..5).all(|row| steps[row * 10] == 0.0), "{steps:?}");
        // Zoomed in past the raster's cells: each drawn cell reads the cell under it.
        let close = contamination_steps(&raster, [7.4, 2.4], [7.7, 2.7], 6, 6);
        assert_eq!(close.iter().filter(|&&v| v == 32.0).count(), 4, "{close:?}");
    }

    #[test]
    fn the_scale_bar_is_a_round_length_near_a_quarter_of_the_plot() {
        assert_eq!(scale_bar(10.0, 40).as_deref(), Some(" |------| 2 m "));
        assert_eq!(scale_bar(100.0, 50).as_deref(), Some(" |--------| 20 m "));
        assert_eq!(scale_bar(10.0, 8), None);
    }
}
