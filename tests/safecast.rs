//! The real Safecast logs and the importer's fixtures parse with exact counts. A reading is
//! a sentence with a valid checksum, a known header, numeric fields and GPS validity `A`;
//! every other non-blank line that is not a `#` comment is rejected.
//!
//! The expected counts come from an independent implementation of those rules (a few lines
//! of Python over the raw bytes), not from radloc.

use std::path::Path;

use radloc::readings::decode::LineDecoder;
use radloc::readings::file::parse_lines;
use radloc::readings::record::ReadingDefaults;

const EXPECTED: &[(&str, u64, u64)] = &[
    ("fixtures/bgeigie.log", 0, 23),
    ("fixtures/bgeigie0.log", 0, 24),
    ("fixtures/bgeigie1.log", 0, 24),
    ("fixtures/bgeigie2.log", 0, 24),
    ("fixtures/bgeigie3.log", 0, 25),
    ("fixtures/bgeigie4.log", 0, 24),
    ("fixtures/bgeigie5.log", 0, 24),
    ("fixtures/bgeigie_nyc.log", 21, 8),
    ("fixtures/bgeigie_with_corruption.log", 7, 2),
    ("fixtures/bgeigie_with_tinygps_bug.log", 0, 29),
    ("fixtures/malformed_bgeigie.log", 6, 4),
    ("logs/1_028-0521.LOG", 5728, 7),
    // The flight: 8,510 valid sentences, of which the 7,145 fixes more than 1,000 km from
    // the first are refused (no local frame spans 9,000 km; see MAX_LOCAL_EXTENT_M).
    ("logs/204-0920.LOG", 1365, 3 + 7145),
    ("logs/2_028-0523.LOG", 1700, 1),
    ("logs/3_007-0601.LOG", 2971, 2008),
    ("logs/4_007-0608.LOG", 1364, 947),
    ("logs/5_101-0530.LOG", 3295, 67),
    ("logs/6_202-0711.LOG", 3535, 0),
    ("logs/7_028-0718.LOG", 7808, 5),
    ("logs/8_safecast-20120701-094111.log", 1046, 0),
    ("logs/9_028-0717.LOG", 4474, 36),
];

fn data() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/safecast")
}

#[test]
fn every_safecast_file_parses_with_the_expected_counts() {
    let defaults = ReadingDefaults {
        height_m: 1.0,
        dwell_s: 5.0,
    };
    for &(file, readings, rejected) in EXPECTED {
        let bytes = std::fs::read(data().join(file)).unwrap_or_else(|e| panic!("{file}: {e}"));
        let got = parse_lines(&bytes[..], &mut LineDecoder::new(defaults, None)).unwrap();
        assert_eq!(
            (got.readings.len() as u64, got.rejected),
            (readings, rejected),
            "{file}: readings, rejected"
        );
        assert!(
            got.readings
                .iter()
                .all(|r| r.dwell_s == 5.0 && r.x.is_finite() && r.y.is_finite())
        );
    }
}

#[test]
fn the_flight_across_a_continent_is_refused_beyond_the_local_frame_and_says_how_to_split_it() {
    let bytes = std::fs::read(data().join("logs/204-0920.LOG")).unwrap();
    let defaults = ReadingDefaults {
        height_m: 1.0,
        dwell_s: 5.0,
    };
    let got = parse_lines(&bytes[..], &mut LineDecoder::new(defaults, None)).unwrap();
    let (kind, n) = got
        .by_reason
        .iter()
        .max_by_key(|(_, n)| **n)
        .map(|(k, n)| (k.clone(), *n))
        .unwrap();
    assert_eq!(n, 7145, "{:?}", got.by_reason);
    assert!(kind.contains("km from the survey's origin"), "{kind}");
    assert!(
        got.first_rejections
            .iter()
            .any(|r| r.reason.contains("split the log")),
        "{:?}",
        got.first_rejections
    );
}

#[test]
fn the_fukushima_drive_is_kilometres_long_in_local_metres() {
    let bytes = std::fs::read(data().join("logs/8_safecast-20120701-094111.log")).unwrap();
    let got = parse_lines(
        &bytes[..],
        &mut LineDecoder::new(
            ReadingDefaults {
                height_m: 1.0,
                dwell_s: 5.0,
            },
            None,
        ),
    )
    .unwrap();
    let span = |f: fn(&radloc::readings::Reading) -> f64| {
        let v: Vec<f64> = got.readings.iter().map(f).collect();
        v.iter().cloned().fold(f64::MIN, f64::max) - v.iter().cloned().fold(f64::MAX, f64::min)
    };
    // 11-42 km north of the plant along the coast: tens of km north-south.
    assert!(span(|r| r.y) > 10_000.0, "{}", span(|r| r.y));
    assert!(got.by_reason.is_empty());
    let max_cpb = got.readings.iter().map(|r| r.counts).max().unwrap();
    assert!(max_cpb > 20, "{max_cpb}");
}

#[test]
fn an_hour_without_a_fix_on_the_move_is_said_by_line_and_a_continuous_drive_is_not() {
    let parse = |file: &str| {
        let bytes = std::fs::read(data().join(file)).unwrap();
        let defaults = ReadingDefaults {
            height_m: 1.0,
            dwell_s: 5.0,
        };
        parse_lines(&bytes[..], &mut LineDecoder::new(defaults, None)).unwrap()
    };
    let drive = parse("logs/8_safecast-20120701-094111.log");
    assert_eq!(drive.track.warning(), None);
    // Before line 768 of this log the GPS had no valid fix for an hour while the drive went
    // on: the readings either side are 62 minutes and hundreds of metres apart.
    let gappy = parse("logs/4_007-0608.LOG");
    let w = gappy.track.warning().unwrap();
    assert!(w.contains("longest 3748 s, before line 768"), "{w}");
    assert!(w.contains("resurvey"), "{w}");
}
