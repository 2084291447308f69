//! Every input line format: NDJSON and bGeigie, detected per line, and CSV. Nothing may
//! panic, and every line is either a record, skipped, or rejected with a reason.
#![no_main]

use libfuzzer_sys::fuzz_target;
use radloc::readings::decode::{Decoded, LineDecoder};
use radloc::readings::file::{parse_csv, parse_lines};
use radloc::readings::record::ReadingDefaults;

const DEFAULTS: ReadingDefaults = ReadingDefaults {
    height_m: 1.0,
    dwell_s: 1.0,
};

fuzz_target!(|data: &[u8]| {
    let mut decoder = LineDecoder::new(DEFAULTS, None);
    for line in data.split(|&b| b == b'\n') {
        if let Decoded::Rejected(reason) = decoder.decode(line) {
            assert!(!reason.is_empty());
        }
    }
    let mut decoder = LineDecoder::new(DEFAULTS, Some([37.0, 140.0]));
    if let Ok(loaded) = parse_lines(data, &mut decoder) {
        assert!(loaded.rejected <= loaded.lines);
        assert!(loaded.by_reason.len() <= radloc::readings::file::MAX_REASON_KINDS + 1);
    }
    let _ = parse_csv(data, DEFAULTS);
});
