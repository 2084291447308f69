//! `--geojson FILE`: the survey and its result as a GeoJSON FeatureCollection that opens in
//! QGIS or geojson.io: the path (a LineString), every reading (Points with counts, CPM and
//! cps), the sources and the candidates (Points, or LineStrings for line sources), and the
//! contamination map's strongest cells (Polygons with intensity and uncertainty).
//!
//! Coordinates are WGS84 `[lon, lat]` when the readings were geographic (RFC 7946). Local
//! metres otherwise, said in the collection's `radloc_frame` member, since GeoJSON has no
//! other way to name a frame.

use std::path::Path;

use serde_json::{Value, json};

use crate::engine::Localizer;
use crate::readings::bgeigie::GeoFrame;
use crate::report::Report;

/// Readings written as Points at most: beyond it a map shows nothing more but the file grows
/// past what a browser opens. The path keeps every reading.
pub const MAX_READING_POINTS: usize = 100_000;

/// Contamination-map cells written at most (the strongest): a map panel draws no more.
pub const MAX_MAP_CELLS: usize = 20_000;

/// Write the collection to `path` when one was asked for (`--geojson`; a FIFO or device in
/// place, as the report is).
pub fn write(
    path: Option<&Path>,
    report: &Report,
    engine: &Localizer,
    geo: Option<&GeoFrame>,
) -> anyhow::Result<()> {
    match path {
        Some(path) => crate::app::replay::write_json(path, &collection(report, engine, geo)),
        None => Ok(()),
    }
}

/// Position `[x, y(, z)]` in the file's coordinates.
fn coordinates(p: &[f64], geo: Option<&GeoFrame>) -> Value {
    let (x, y) = (p[0], p.get(1).copied().unwrap_or(0.0));
    match geo {
        Some(f) => {
            let [lat, lon] = f.to_geo(x, y);
            json!([round(lon, 7), round(lat, 7)])
        }
        None => json!(p.iter().map(|&v| round(v, 3)).collect::<Vec<_>>()),
    }
}

fn round(v: f64, digits: i32) -> f64 {
    let f = 10f64.powi(digits);
    (v * f).round() / f
}

fn feature(geometry: Value, properties: Value) -> Value {
    json!({"type": "Feature", "geometry": geometry, "properties": properties})
}

/// The FeatureCollection.
pub fn collection(report: &Report, engine: &Localizer, geo: Option<&GeoFrame>) -> Value {
    let per_usv_h = report.detector.as_ref().map(|d| d.cps_per_usv_h);
    let mut features = Vec::new();
    let readings: Vec<_> = engine.evidence_readings().collect();
    // The path is the readings as read, in order (older ones are folded into sites).
    let path: Vec<Value> = engine
        .recent_readings()
        .iter()
        .map(|r| coordinates(&r.position(), geo))
        .collect();
    if path.len() >= 2 {
        features.push(feature(
            json!({"type": "LineString", "coordinates": path}),
            json!({"kind": "path", "readings": path.len()}),
        ));
    }
    for r in readings.iter().take(MAX_READING_POINTS) {
        let cps = r.counts as f64 / r.dwell_s;
        let mut props = json!({
            "kind": "reading",
            "t": r.t,
            "counts": r.counts,
            "dwell_s": r.dwell_s,
            "cps": round(cps, 4),
            "cpm": round(cps * 60.0, 2),
        });
        if let Some(s) = per_usv_h {
            props["usv_h"] = json!(round(cps / s, 5));
        }
        features.push(feature(
            json!({"type": "Point", "coordinates": coordinates(&r.position(), geo)}),
            props,
        ));
    }
    for s in &report.sources {
        features.push(feature(
            shape(&s.position, s.ends.as_ref(), geo),
            json!({"kind": "source", "id": s.id, "strength_uci": s.strength_uci,
                   "confidence": s.confidence, "source_kind": s.kind}),
        ));
    }
    for c in &report.candidates {
        features.push(feature(
            shape(&c.position, c.ends.as_ref(), geo),
            json!({"kind": "candidate", "id": c.id, "strength_uci": c.strength_uci,
                   "confidence": c.confidence, "status": c.status, "support": c.support,
                   "source_kind": c.kind}),
        ));
    }
    if let Some(map) = &report.map {
        // The strongest cells, as squares, at most MAX_MAP_CELLS of them.
        let mut cells: Vec<&crate::report::MapCellEntry> = map.cells.iter().collect();
        cells.sort_by(|a, b| b.intensity_uci_m2.total_cmp(&a.intensity_uci_m2));
        let half = 0.5 * map.cell_m;
        for c in cells.into_iter().take(MAX_MAP_CELLS) {
            let corner = |dx: f64, dy: f64| coordinates(&[c.x + dx, c.y + dy], geo);
            let ring = vec![
                corner(-half, -half),
                corner(half, -half),
                corner(half, half),
                corner(-half, half),
                corner(-half, -half),
            ];
            features.push(feature(
                json!({"type": "Polygon", "coordinates": [ring]}),
                json!({"kind": "map_cell", "intensity_uci_m2": c.intensity_uci_m2,
                       "sd_uci_m2": c.sd_uci_m2, "hotspot": c.hotspot}),
            ));
        }
    }
    let mut out = json!({"type": "FeatureCollection", "features": features});
    match geo {
        Some(f) => out["radloc_origin"] = json!(f.origin),
        None => out["radloc_frame"] = json!("local metres (the readings were not geographic)"),
    }
    out
}

/// A Point, or a LineString between a line source's ends.
fn shape(position: &[f64], ends: Option<&[Vec<f64>; 2]>, geo: Option<&GeoFrame>) -> Value {
    match ends {
        Some([a, b]) => json!({"type": "LineString",
                               "coordinates": [coordinates(a, geo), coordinates(b, geo)]}),
        None => json!({"type": "Point", "coordinates": coordinates(position, geo)}),
    }
}
