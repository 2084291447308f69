//! Named detectors (`[detector] preset = "..."`): eq. 2's efficiency E and a typical
//! background, with the dose-rate sensitivity they come from, so that counts can be shown
//! as uSv/h too. Explicit `[detector]` keys override a preset's values.
//!
//! E follows from a sensitivity S (cps per uSv/h of Cs-137, H*(10)) and the Cs-137 ambient
//! dose-rate constant: 1 uCi at 1 m gives GAMMA_CS137 uSv/h, which the detector counts as
//! S * GAMMA_CS137 cps, and eq. 2 gives 3.7e4 * E cps; so E = S * GAMMA_CS137 / 3.7e4. The
//! backgrounds are S times a typical natural background of 0.1 uSv/h. Both are starting
//! points for a detector that has not been calibrated: a calibration beats them.

use crate::model::physics::BQ_PER_UCI;

/// Cs-137 (with Ba-137m) ambient dose-rate constant: 0.0927 uSv m^2 / (MBq h) (a commonly
/// tabulated H*(10) value), times 0.037 MBq per uCi.
pub const GAMMA_CS137_USVH_PER_UCI: f64 = 0.0927 * 0.037;

/// Natural background dose rate assumed for a preset's background (uSv/h).
pub const TYPICAL_BACKGROUND_USVH: f64 = 0.1;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Preset {
    pub name: &'static str,
    /// Counts per second per uSv/h of Cs-137.
    pub cps_per_usv_h: f64,
    /// Usual dwell per reading (s), when the device logs at a fixed interval.
    pub dwell_s: Option<f64>,
    /// Where the sensitivity comes from.
    pub source: &'static str,
}

impl Preset {
    /// Eq. 2's E for this detector.
    pub fn efficiency(&self) -> f64 {
        self.cps_per_usv_h * GAMMA_CS137_USVH_PER_UCI / BQ_PER_UCI
    }

    pub fn background_cps(&self) -> f64 {
        self.cps_per_usv_h * TYPICAL_BACKGROUND_USVH
    }
}

pub const PRESETS: &[Preset] = &[
    Preset {
        name: "bgeigie-nano",
        // 334 CPM per uSv/h.
        cps_per_usv_h: 334.0 / 60.0,
        dwell_s: Some(5.0),
        source: "Safecast bGeigie Nano, LND 7317 pancake tube: Safecast's conversion of 334 CPM per uSv/h for Cs-137; the Nano logs the counts of each 5 s",
    },
    Preset {
        name: "nai-2x2",
        // 900 cpm per uR/h, and 100 uR/h per uSv/h.
        cps_per_usv_h: 900.0 * 100.0 / 60.0,
        dwell_s: None,
        source: "2x2 inch NaI(Tl) scintillator (e.g. Ludlum 44-10): about 900 cpm per uR/h of Cs-137 as its data sheet gives, with 1 uSv/h taken as 100 uR/h",
    },
    Preset {
        name: "czt-1cm3",
        // 89.6 photons / (cm^2 s) per uSv/h, 1 cm^2, 30 % counted.
        cps_per_usv_h: 89.6 * 0.30,
        dwell_s: None,
        source: "1 cm3 CZT (e.g. Kromek GR1 size): 662 keV fluence per uSv/h from the ICRP 74 coefficient (3.1 pSv cm^2), a 1 cm^2 face, and 30 % of photons counted (photopeak and Compton); calibrate for better",
    },
];

/// The preset of this name.
pub fn find(name: &str) -> Option<&'static Preset> {
    PRESETS.iter().find(|p| p.name == name)
}

/// The known names, for error messages.
pub fn names() -> String {
    PRESETS
        .iter()
        .map(|p| format!("\"{}\"", p.name))
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bgeigie_preset_reproduces_the_efficiency_derived_for_safecast_logs() {
        let p = find("bgeigie-nano").unwrap();
        // 5e-7 and 0.6 cps: the figures a survey scientist derives by hand (issue 13).
        assert!(
            (p.efficiency() - 5.16e-7).abs() < 0.05e-7,
            "{}",
            p.efficiency()
        );
        assert!((p.background_cps() - 0.557).abs() < 0.01);
        assert_eq!(p.dwell_s, Some(5.0));
    }

    #[test]
    fn every_preset_is_more_sensitive_in_the_expected_order_and_named_once() {
        let e = |n: &str| find(n).unwrap().efficiency();
        // A NaI crystal counts far more than a pancake tube; a 1 cm3 CZT sits between.
        assert!(e("nai-2x2") > e("czt-1cm3") && e("czt-1cm3") > e("bgeigie-nano"));
        let mut names: Vec<&str> = PRESETS.iter().map(|p| p.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), PRESETS.len());
        assert!(find("geiger").is_none());
    }
}
