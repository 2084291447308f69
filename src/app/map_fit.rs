//! When a run fits the contamination map, and the one place the fit is called on an
//! engine's state: a replay or stream at its end (headless or in the console), an operator's
//! `m` at any time, and `radloc predict`.

use std::time::Instant;

use crate::engine::Localizer;
use crate::estimate::contamination::{ContaminationMap, fit};
use crate::mission::{MapMode, Mission};
use crate::model::Geometry;
use crate::model::physics::sources_rate;

/// What the fit needs of the mission.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapPlan {
    pub mode: MapMode,
    /// The detector's height above the ground (a floor on the cell size).
    pub height_m: f64,
    /// The map is of ground deposition: a volume run has none.
    pub ground: bool,
}

impl MapPlan {
    pub fn of(mission: &Mission) -> MapPlan {
        MapPlan {
            mode: mission.map,
            height_m: mission.detector.height_m,
            ground: mission.geometry == Geometry::Ground,
        }
    }

    /// A ground survey's plan without a `method`: the map when counts are left unexplained.
    pub fn automatic(height_m: f64) -> MapPlan {
        MapPlan {
            mode: MapMode::Auto,
            height_m,
            ground: true,
        }
    }

    /// The map is due: always with `estimate.method = "map"`, and on its own when the point
    /// sources leave counts unexplained (ground surveys only).
    pub fn due(&self, engine: &Localizer) -> bool {
        let stats = engine.stats();
        let unexplained = stats.estimates > 0 && stats.checksum > stats.bg_thresh;
        self.ground && (self.mode == MapMode::Always || unexplained)
    }

    /// The map was asked for by the mission (not fitted because counts were left over).
    pub fn asked(&self) -> bool {
        self.mode == MapMode::Always
    }

    /// Fit the map to the engine's evidence, with the resolved sources' counts as a known
    /// part of the mean; `None` for a volume run, too few readings or too large a grid.
    pub fn fit(&self, engine: &Localizer) -> Option<ContaminationMap> {
        if !self.ground {
            return None;
        }
        let evidence: Vec<_> = engine.evidence_readings().collect();
        let refs: Vec<&crate::readings::Reading> = evidence.iter().map(|r| r.as_ref()).collect();
        let det = engine.config().detector;
        fit(&refs, det, self.height_m, |r| {
            let e = r.efficiency.unwrap_or(det.efficiency);
            r.dwell_s * sources_rate(e, engine.resolved(), r.position())
        })
    }

    /// `fit` when `due`.
    pub fn fit_if_due(&self, engine: &Localizer) -> Option<ContaminationMap> {
        if self.due(engine) {
            self.fit(engine)
        } else {
            None
        }
    }
}

/// The event-log line for a fitted map, or why there is none.
pub fn describe(map: Option<&ContaminationMap>, plan: &MapPlan, started: Instant) -> String {
    let took = started.elapsed().as_secs_f64();
    match map {
        Some(m) => format!(
            "contamination map: {} cells of {:.1} m, peak {:.3e} uCi/m^2, background {:.3} cps, {} hotspot{} ({took:.2} s); m toggles it on the map",
            m.cells.len(),
            m.cell_m,
            m.peak(),
            m.background_cps,
            m.hotspots().count(),
            if m.hotspots().count() == 1 { "" } else { "s" },
        ),
        None if !plan.ground => {
            "no contamination map: it is of ground deposition, and this is a volume run".into()
        }
        None => format!(
            "no contamination map: too few readings, or more than {} cells would be needed",
            crate::estimate::contamination::MAX_CELLS
        ),
    }
}
