//! Message bodies (JSON) for each channel, valid against the schemas in `schemas.rs`.

use base64::Engine;
use serde_json::{Value, json};

use crate::app::view::DensityGrid;
use crate::engine::Stats;
use crate::estimate::contamination::Raster;
use crate::estimate::labeling::{Candidate, Status};
use crate::filter::ParticleStore;
use crate::readings::Reading;

/// The frame every position is in.
pub const FRAME: &str = "survey";

/// Seconds -> `{"sec", "nsec"}` (negative times clamp to 0).
pub fn time(t: f64) -> Value {
    let t = if t.is_finite() { t.max(0.0) } else { 0.0 };
    let sec = t.floor().min(u32::MAX as f64);
    json!({"sec": sec as u64, "nsec": (((t - sec) * 1e9) as u64).min(999_999_999)})
}

/// Seconds -> nanoseconds for MCAP log times.
pub fn nanos(t: f64) -> u64 {
    if t.is_finite() && t > 0.0 {
        (t * 1e9).min(u64::MAX as f64) as u64
    } else {
        0
    }
}

fn pose(x: f64, y: f64, z: f64) -> Value {
    json!({"position": {"x": x, "y": y, "z": z}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}})
}

pub fn reading(r: &Reading) -> Value {
    serde_json::to_value(r).unwrap_or(Value::Null)
}

pub fn rejected(source: &str, line: u64, reason: &str) -> Value {
    json!({"source": source, "line": line, "reason": reason})
}

pub fn robot_pose(r: &Reading) -> Value {
    json!({"timestamp": time(r.t), "frame_id": FRAME, "pose": pose(r.x, r.y, r.z)})
}

/// The detector's fix (`foxglove.LocationFix`): the reading's position back in WGS84, its
/// z as the altitude above the ground, no covariance known (type 0).
pub fn location_fix(r: &Reading, frame: &crate::readings::bgeigie::GeoFrame) -> Value {
    let [lat, lon] = frame.to_geo(r.x, r.y);
    let no_covariance = [0.0f64; 9];
    json!({
        "timestamp": time(r.t), "frame_id": "wgs84",
        "latitude": lat, "longitude": lon, "altitude": r.z,
        "position_covariance": no_covariance, "position_covariance_type": 0
    })
}

pub fn robot_path<'a>(t: f64, path: impl Iterator<Item = &'a Reading>) -> Value {
    let poses: Vec<Value> = path.map(|r| pose(r.x, r.y, r.z)).collect();
    json!({"timestamp": time(t), "frame_id": FRAME, "poses": poses})
}

/// Up to `max_points` particles, x y z weight as FLOAT32. Downsampled by weight: the
/// heaviest particles are kept (systematic selection over the cumulative weight).
pub fn particles(t: f64, store: &ParticleStore, max_points: usize) -> Value {
    let n = store.len();
    let (xs, ys, ws) = (store.column(0), store.column(1), store.weights());
    let zs = (store.dims() > 3).then(|| store.column(2));
    let keep: Vec<usize> = if n <= max_points {
        (0..n).collect()
    } else {
        let total: f64 = ws.iter().sum();
        let step = total / max_points as f64;
        let (mut acc, mut next, mut out) = (0.0, step / 2.0, Vec::with_capacity(max_points));
        for (i, &w) in ws.iter().enumerate() {
            acc += w;
            if acc >= next {
                out.push(i);
                while next <= acc {
                    next += step;
                }
            }
        }
        out
    };
    let mut data = Vec::with_capacity(keep.len() * 16);
    for &i in &keep {
        for v in [xs[i], ys[i], zs.map_or(0.0, |z| z[i]), ws[i] * n as f64] {
            data.extend_from_slice(&(v as f32).to_le_bytes());
        }
    }
    let field = |name: &str, offset: u32| json!({"name": name, "offset": offset, "type": 7});
    json!({
        "timestamp": time(t), "frame_id": FRAME, "pose": pose(0.0, 0.0, 0.0), "point_stride": 16,
        "fields": [field("x", 0), field("y", 4), field("z", 8), field("weight", 12)],
        "data": base64::engine::general_purpose::STANDARD.encode(&data),
    })
}

/// The particle density as a FLOAT32 grid over the area.
pub fn heatmap(t: f64, grid: &DensityGrid, min: [f64; 2], max: [f64; 2]) -> Value {
    let mut data = Vec::with_capacity(grid.values.len() * 4);
    for v in &grid.values {
        data.extend_from_slice(&v.to_le_bytes());
    }
    let cell = [
        (max[0] - min[0]) / grid.nx as f64,
        (max[1] - min[1]) / grid.ny as f64,
    ];
    json!({
        "timestamp": time(t), "frame_id": FRAME, "pose": pose(min[0], min[1], 0.0), "column_count": grid.nx,
        "cell_size": {"x": cell[0], "y": cell[1]}, "row_stride": grid.nx * 4, "cell_stride": 4,
        "fields": [{"name": "density", "offset": 0, "type": 7}],
        "data": base64::engine::general_purpose::STANDARD.encode(&data),
    })
}

/// The contamination map as a FLOAT32 grid of intensity and its standard deviation
/// (uCi/m^2; NaN where the map has no cell).
pub fn contamination(t: f64, raster: &Raster) -> Value {
    let mut data = Vec::with_capacity(raster.intensity.len() * 8);
    for (q, sd) in raster.intensity.iter().zip(&raster.sd) {
        data.extend_from_slice(&q.to_le_bytes());
        data.extend_from_slice(&sd.to_le_bytes());
    }
    json!({
        "timestamp": time(t), "frame_id": FRAME, "pose": pose(raster.min[0], raster.min[1], 0.0),
        "column_count": raster.nx, "cell_size": {"x": raster.cell_m, "y": raster.cell_m},
        "row_stride": raster.nx * 8, "cell_stride": 8,
        "fields": [
            {"name": "intensity_uci_m2", "offset": 0, "type": 7},
            {"name": "sd_uci_m2", "offset": 4, "type": 7},
        ],
        "data": base64::engine::general_purpose::STANDARD.encode(&data),
    })
}

fn status_color(s: Status) -> Value {
    match s {
        Status::Resolved => json!({"r": 0.1, "g": 0.9, "b": 0.2, "a": 0.6}),
        Status::Candidate => json!({"r": 1.0, "g": 0.8, "b": 0.1, "a": 0.4}),
        Status::Rejected => json!({"r": 0.5, "g": 0.5, "b": 0.5, "a": 0.2}),
    }
}

/// Candidates as spheres (diameter: the mean-shift position bandwidth, the uncertainty of
/// a mode) with text labels giving `c_k`.
pub fn scene(t: f64, candidates: &[Candidate], size_m: f64) -> Value {
    let entities: Vec<Value> = candidates
        .iter()
        .map(|c| {
            let (x, y, z) = (c.source.x(), c.source.y(), c.source.z());
            json!({
                "timestamp": time(t), "frame_id": FRAME, "id": format!("candidate-{}", c.id),
                "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false, "metadata": [
                    {"key": "status", "value": c.status.name()}, {"key": "strength_uci", "value": format!("{:.2}", c.source.strength_uci)}],
                "arrows": [], "cubes": [], "cylinders": [], "lines": [], "triangles": [], "models": [],
                "spheres": [{"pose": pose(x, y, z), "size": {"x": size_m, "y": size_m, "z": size_m}, "color": status_color(c.status)}],
                "texts": [{"pose": pose(x, y, z + size_m), "billboard": true, "font_size": 14.0, "scale_invariant": true,
                    "color": {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0},
                    "text": format!("#{} {} {:.1} uCi c_k {:.2}", c.id, c.status.name(), c.source.strength_uci, c.confidence)}],
            })
        })
        .collect();
    json!({"deletions": [{"timestamp": time(t), "type": 1, "id": ""}], "entities": entities})
}

pub fn candidates_raw(stats: &Stats, candidates: &[Candidate]) -> Value {
    let list: Vec<Value> = candidates
        .iter()
        .map(|c| {
            json!({"id": c.id, "position": c.source.position, "strength_uci": c.source.strength_uci,
            "support": c.support, "confidence": c.confidence, "status": c.status.name(), "at_boundary": c.at_boundary})
        })
        .collect();
    json!({"time_step": stats.time_steps, "iteration": stats.iteration, "candidates": list})
}

pub fn resolved(records: &[Candidate]) -> Value {
    let list: Vec<Value> =
        records.iter().map(|c| json!({"id": c.id, "position": c.source.position, "strength_uci": c.source.strength_uci, "confidence": c.confidence})).collect();
    json!({"sources": list})
}

pub fn stats(s: &Stats) -> Value {
    json!({"time_step": s.time_steps, "iteration": s.iteration, "readings": s.readings, "assimilated": s.assimilated,
        "checksum": s.checksum, "bg_thresh": s.bg_thresh, "estimates": s.estimates,
        "background_cps": s.background_cps, "outliers": s.outliers})
}

pub fn param_change(name: &str, old: &Value, new: &Value, at: usize) -> Value {
    json!({"name": name, "old": old, "new": new, "at": at})
}

pub fn log_line(t: f64, level: u8, text: &str) -> Value {
    json!({"timestamp": time(t), "level": level, "message": text, "name": "radloc", "file": "", "line": 0})
}
