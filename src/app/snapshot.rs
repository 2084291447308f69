//! `s` in the console: the state as it stands, saved next to the log as a report JSON (the
//! contract's shape) and a map SVG (particles, path, candidates, truth), for a field note
//! or a bug report without stopping the run.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::engine::Localizer;
use crate::estimate::labeling::Status;
use crate::model::Source;
use crate::readings::Reading;
use crate::report::{InputCounts, Report, RunFacts};

/// Particles drawn in the SVG at most (by a fixed stride).
const SVG_PARTICLES: usize = 3000;
/// The SVG's width in pixels; the height follows the area's aspect.
const SVG_WIDTH: f64 = 800.0;

/// What a snapshot shows besides the engine.
pub struct SnapshotContext<'a> {
    pub mission: &'a str,
    pub truth: Option<&'a [Source]>,
    pub path: &'a [Reading],
}

/// `<stem>-snapshot-<n>.json` and `.svg` beside `log` (or in `logs/` without a log), with
/// the first `n` from 1 not taken. Returns the two paths.
pub fn save(
    engine: &Localizer,
    ctx: &SnapshotContext<'_>,
    log: Option<&Path>,
) -> anyhow::Result<(PathBuf, PathBuf)> {
    let (dir, stem) = match log {
        Some(p) => (
            p.parent()
                .map_or_else(|| PathBuf::from("."), Path::to_path_buf),
            p.file_stem()
                .map_or_else(|| "run".into(), |s| s.to_string_lossy().into_owned()),
        ),
        None => (PathBuf::from("logs"), ctx.mission.to_string()),
    };
    std::fs::create_dir_all(&dir)
        .map_err(|e| anyhow::anyhow!("{}: cannot create: {e}", dir.display()))?;
    let (json, svg) = (1..10_000)
        .map(|n| {
            (
                dir.join(format!("{stem}-snapshot-{n}.json")),
                dir.join(format!("{stem}-snapshot-{n}.svg")),
            )
        })
        .find(|(j, s)| !j.exists() && !s.exists())
        .ok_or_else(|| anyhow::anyhow!("{}: 9,999 snapshots already", dir.display()))?;
    crate::app::replay::write_json(&json, &report(engine, ctx))?;
    std::fs::write(&svg, map_svg(engine, ctx))
        .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", svg.display()))?;
    Ok((json, svg))
}

fn report(engine: &Localizer, ctx: &SnapshotContext<'_>) -> Report {
    let outcome = engine.outcome();
    let stats = engine.stats();
    Report::new(RunFacts {
        mission: ctx.mission,
        seed: engine.config().seed,
        params: engine.params(),
        outcome: &outcome,
        passes: stats.time_steps,
        runtime_s: 0.0,
        input: InputCounts {
            readings: stats.readings as u64,
            lines: stats.readings as u64,
            ..InputCounts::default()
        },
        score: None,
        truth: ctx.truth.map(<[Source]>::to_vec),
        warnings: engine.warnings(),
    })
}

/// The map from above as SVG: the area, the particles, the path, the truth (crosses) and
/// the candidates (rings; resolved ones filled), numbered as on the console.
pub fn map_svg(engine: &Localizer, ctx: &SnapshotContext<'_>) -> String {
    let c = engine.config();
    let (x0, y0) = (c.area_min[0], c.area_min[1]);
    let (w, h) = (
        (c.area_max[0] - x0).max(1e-9),
        (c.area_max[1] - y0).max(1e-9),
    );
    let scale = SVG_WIDTH / w;
    let height = h * scale;
    let px = |x: f64| (x - x0) * scale;
    let py = |y: f64| height - (y - y0) * scale;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{SVG_WIDTH:.0}" height="{height:.0}" viewBox="0 0 {SVG_WIDTH:.0} {height:.0}" font-family="monospace" font-size="14">"#
    );
    let _ = writeln!(
        s,
        r##"<rect width="100%" height="100%" fill="#10141c"/><title>{} at t {:.0} s: {} readings, {} resolved</title>"##,
        escape(ctx.mission),
        ctx.path.last().map_or(0.0, |r| r.t),
        engine.stats().readings,
        engine.resolved().len()
    );
    let store = engine.particles();
    let (xs, ys) = (store.column(0), store.column(1));
    let stride = (store.len() / SVG_PARTICLES).max(1);
    s.push_str(r##"<g fill="#8fa3bf" fill-opacity="0.5">"##);
    for i in (0..store.len()).step_by(stride) {
        let _ = write!(
            s,
            r#"<circle cx="{:.1}" cy="{:.1}" r="1.2"/>"#,
            px(xs[i]),
            py(ys[i])
        );
    }
    s.push_str("</g>\n");
    if !ctx.path.is_empty() {
        let points: Vec<String> = ctx
            .path
            .iter()
            .map(|r| format!("{:.1},{:.1}", px(r.x), py(r.y)))
            .collect();
        let _ = writeln!(
            s,
            r##"<polyline points="{}" fill="none" stroke="#556070" stroke-width="1"/>"##,
            points.join(" ")
        );
    }
    for t in ctx.truth.unwrap_or(&[]) {
        let (x, y) = (px(t.x()), py(t.y()));
        let _ = writeln!(
            s,
            r##"<path d="M{:.1} {:.1}l10 10m0 -10l-10 10" stroke="#e070e0" stroke-width="2"/>"##,
            x - 5.0,
            y - 5.0
        );
    }
    for cand in engine
        .candidates()
        .iter()
        .filter(|c| c.status != Status::Rejected)
    {
        let (x, y) = (px(cand.source.x()), py(cand.source.y()));
        let resolved = cand.status == Status::Resolved;
        let _ = writeln!(
            s,
            r##"<circle cx="{x:.1}" cy="{y:.1}" r="8" stroke="#f0e060" stroke-width="2" fill="{}"/><text x="{:.1}" y="{:.1}" fill="#ffffff">{}{} {:.1} uCi c_k {:.2}</text>"##,
            if resolved { "#60d060" } else { "none" },
            x + 11.0,
            y + 5.0,
            if resolved { "*" } else { "" },
            cand.id,
            cand.source.strength_uci,
            cand.confidence
        );
    }
    s.push_str("</svg>\n");
    s
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_snapshot_writes_a_report_and_a_map_beside_the_log_without_overwriting() {
        let engine = crate::tui::testing::solved_fig5();
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("run.mcap");
        let truth = crate::tui::testing::fig5_truth();
        let ctx = SnapshotContext {
            mission: "fig5 <test>",
            truth: Some(&truth),
            path: &[],
        };
        let (json, svg) = save(&engine, &ctx, Some(&log)).unwrap();
        assert_eq!(json, dir.path().join("run-snapshot-1.json"));
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        assert_eq!(report["sources"].as_array().unwrap().len(), 3);
        let map = std::fs::read_to_string(&svg).unwrap();
        assert!(map.starts_with("<svg") && map.trim_end().ends_with("</svg>"));
        assert!(map.contains("fig5 &lt;test&gt;"));
        assert_eq!(
            map.matches("c_k").count(),
            3 + engine
                .candidates()
                .iter()
                .filter(|c| c.status == Status::Candidate)
                .count()
        );
        let (second, _) = save(&engine, &ctx, Some(&log)).unwrap();
        assert_eq!(second, dir.path().join("run-snapshot-2.json"));
    }
}
