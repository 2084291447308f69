//! The mission parser, with and without `--set` overrides: an error or a mission whose
//! parameters validate, never a panic.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use radloc::engine::SurveyShape;
use radloc::mission::Mission;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let path = Path::new("/nonexistent/fuzz.toml");
    let overrides = [("filter.particles".to_string(), "2000".to_string())];
    for sets in [&[][..], &overrides[..]] {
        if let Ok(m) = Mission::from_text(path, text, sets) {
            let shape = SurveyShape {
                area_m2: 400.0,
                spacing_m: 2.0,
                height_m: 1.0,
                peak_excess_cps: Some(1000.0),
                efficiency: 1e-3,
                background_cps: 2.0,
                dwell_s: 1.0,
                passes: 2,
            };
            if let Ok(p) = m.params(shape) {
                assert!(p.validate().is_ok());
            }
            let _ = m.truth(1);
        }
    }
});
