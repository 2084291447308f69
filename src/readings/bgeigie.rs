//! Safecast bGeigie sentences (`$BNRDD`, `$BMRDD`, `$BGRDD`, ...), see
//! `shared/data/README.md`: `$HDR,device,UTC time,CPM,CPB,total,rad validity,lat,N|S,lon,E|W,
//! altitude,GPS validity,...*XX`.
//!
//! A reading is a sentence with a valid checksum, a known header, numeric fields and GPS
//! validity `A`. Its counts are the CPB (the independent 5 s bin; CPM overlaps its
//! neighbours), its dwell 5 s. Radiation validity `V` only means the CPM window is not full,
//! so it does not reject the reading.

/// Headers seen in the wild.
pub const HEADERS: &[&str] = &["BNRDD", "BMRDD", "BGRDD", "BNXRDD", "CZRA1"];
/// Dwell of one CPB bin (seconds).
pub const BIN_S: f64 = 5.0;

/// One bGeigie reading before projection to local metres.
#[derive(Debug, Clone, PartialEq)]
pub struct Sentence {
    /// Seconds since 1970-01-01 UTC.
    pub t: f64,
    pub lat: f64,
    pub lon: f64,
    pub altitude_m: f64,
    pub cpb: u64,
    pub device: String,
}

/// `ddmm.mmmm` (or `dddmm.mmmm`) and a hemisphere -> signed degrees. Some firmware (the
/// TinyGPS bug) writes western longitudes already negative *and* with `W`: the magnitude is
/// taken, the hemisphere gives the sign.
fn degrees(field: &str, hemisphere: &str, positive: &str, negative: &str) -> Result<f64, String> {
    let v: f64 = field
        .parse()
        .map_err(|_| format!("bad coordinate `{field}`"))?;
    if !v.is_finite() {
        return Err(format!("bad coordinate `{field}`"));
    }
    let v = v.abs();
    let deg = (v / 100.0).floor() + (v % 100.0) / 60.0;
    match hemisphere {
        h if h == positive => Ok(deg),
        h if h == negative => Ok(-deg),
        other => Err(format!("bad hemisphere `{other}`")),
    }
}

/// `YYYY-MM-DDTHH:MM:SSZ` -> seconds since the epoch.
pub fn parse_time(s: &str) -> Option<f64> {
    let b = s.as_bytes();
    if b.len() != 20
        || b[4] != b'-'
        || b[7] != b'-'
        || b[10] != b'T'
        || b[13] != b':'
        || b[16] != b':'
        || b[19] != b'Z'
    {
        return None;
    }
    let num = |r: std::ops::Range<usize>| {
        s.get(r)
            .filter(|t| t.bytes().all(|c| c.is_ascii_digit()))
            .and_then(|t| t.parse::<i64>().ok())
    };
    let (y, mo, d, h, mi, se) = (
        num(0..4)?,
        num(5..7)?,
        num(8..10)?,
        num(11..13)?,
        num(14..16)?,
        num(17..19)?,
    );
    let leap = (y % 4 == 0 && y % 100 != 0) || y % 400 == 0;
    let month_days = [
        31,
        if leap { 29 } else { 28 },
        31,
        30,
        31,
        30,
        31,
        31,
        30,
        31,
        30,
        31,
    ];
    if !(1..=12).contains(&mo) || h > 23 || mi > 59 || se > 60 {
        return None;
    }
    if !(1..=month_days[(mo - 1) as usize]).contains(&d) {
        return None;
    }
    // Days from civil (Howard Hinnant).
    let y = if mo <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (mo + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    Some((days * 86_400 + h * 3600 + mi * 60 + se) as f64)
}

/// Parse one sentence (trimmed, starting with `$`).
pub fn parse(line: &str) -> Result<Sentence, String> {
    let body = line.strip_prefix('$').ok_or("not a sentence")?;
    let (body, checksum) = body.rsplit_once('*').ok_or("no checksum")?;
    if checksum.len() != 2 || !checksum.bytes().all(|c| c.is_ascii_hexdigit()) {
        return Err(format!("bad checksum field `{checksum}`"));
    }
    let want = u8::from_str_radix(checksum, 16).map_err(|_| "bad checksum field")?;
    let got = body.bytes().fold(0u8, |a, b| a ^ b);
    if got != want {
        return Err(format!(
            "checksum mismatch (computed {got:02X}, sentence says {want:02X})"
        ));
    }
    let f: Vec<&str> = body.split(',').collect();
    if !HEADERS.contains(&f[0]) {
        return Err(format!("unknown sentence `${}`", f[0]));
    }
    if f.len() < 13 {
        return Err(format!("sentence has {} fields, 13 needed", f.len()));
    }
    let int = |i: usize, name: &str| -> Result<u64, String> {
        if f[i].is_empty() || !f[i].bytes().all(|c| c.is_ascii_digit()) {
            return Err(format!("bad {name} `{}`", f[i]));
        }
        f[i].parse().map_err(|_| format!("bad {name} `{}`", f[i]))
    };
    let (_cpm, cpb, _total) = (int(3, "CPM")?, int(4, "CPB")?, int(5, "total")?);
    let lat = degrees(f[7], f[8], "N", "S")?;
    let lon = degrees(f[9], f[10], "E", "W")?;
    if !(-90.0..=90.0).contains(&lat) {
        return Err(format!("implausible latitude ({lat})"));
    }
    if !(-180.0..=180.0).contains(&lon) {
        return Err(format!("implausible longitude ({lon})"));
    }
    let altitude_m: f64 = f[11]
        .parse()
        .map_err(|_| format!("bad altitude `{}`", f[11]))?;
    if !altitude_m.is_finite() || altitude_m.abs() > super::record::MAX_ABS_Z_M {
        return Err(format!("bad altitude `{}`", f[11]));
    }
    let t = parse_time(f[2]).ok_or_else(|| format!("bad time `{}`", f[2]))?;
    if f[12] != "A" {
        return Err("no GPS fix (validity not A)".into());
    }
    Ok(Sentence {
        t,
        lat,
        lon,
        altitude_m,
        cpb,
        device: f[1].to_string(),
    })
}

/// Local east-north metres about an origin: a transverse Mercator projection of the WGS84
/// ellipsoid centred on the origin (proj4rs, PROJ's exact Poder/Engsager algorithm). Its
/// scale error grows as (d / 6,371 km)^2 / 2 with the distance d east or west of the
/// origin: 0.3 % at 500 km, so a drive across a prefecture keeps distances over a fusion
/// range right to well under 1 %. (A plain equirectangular frame drifts to 6 % there.)
#[derive(Debug, Clone)]
pub struct GeoFrame {
    pub origin: [f64; 2],
    projection: std::sync::Arc<(proj4rs::Proj, proj4rs::Proj)>,
}

impl PartialEq for GeoFrame {
    fn eq(&self, other: &Self) -> bool {
        self.origin == other.origin
    }
}

/// Farthest a geographic reading may be from the frame's origin (metres): past 1,000 km the
/// projection's scale is off by more than 1.2 %, and a survey that long (a flight across a
/// continent) is many surveys; split it.
pub const MAX_LOCAL_EXTENT_M: f64 = 1_000_000.0;

impl GeoFrame {
    /// The frame about `origin` ([lat, lon] degrees); `Err` when proj4rs refuses it.
    pub fn new(origin: [f64; 2]) -> Result<GeoFrame, String> {
        let tm = format!(
            "+proj=tmerc +lat_0={} +lon_0={} +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m",
            origin[0], origin[1]
        );
        let parse = |s: &str| {
            proj4rs::Proj::from_proj_string(s)
                .map_err(|e| format!("no local frame about {origin:?}: {e}"))
        };
        let projection = (parse(&tm)?, parse("+proj=longlat +ellps=WGS84")?);
        Ok(GeoFrame {
            origin,
            projection: std::sync::Arc::new(projection),
        })
    }

    /// Metres east and north of the origin (NaN where the projection has no answer, which
    /// callers reject as out of range).
    pub fn to_local(&self, lat: f64, lon: f64) -> (f64, f64) {
        let (tm, geographic) = &*self.projection;
        let mut p = (lon.to_radians(), lat.to_radians());
        match proj4rs::transform::transform(geographic, tm, &mut p) {
            Ok(()) => p,
            Err(_) => (f64::NAN, f64::NAN),
        }
    }

    /// The inverse of `to_local`: [latitude, longitude] in degrees.
    pub fn to_geo(&self, x: f64, y: f64) -> [f64; 2] {
        let (tm, geographic) = &*self.projection;
        let mut p = (x, y);
        match proj4rs::transform::transform(tm, geographic, &mut p) {
            Ok(()) => [p.1.to_degrees(), p.0.to_degrees()],
            Err(_) => [f64::NAN, f64::NAN],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_local_frame_round_trips_and_has_the_ellipsoid_scale() {
        let f = GeoFrame::new([37.42, 141.03]).unwrap();
        let (x, y) = f.to_local(37.43, 141.04);
        let back = f.to_geo(x, y);
        assert!((back[0] - 37.43).abs() < 1e-12 && (back[1] - 141.04).abs() < 1e-12);
        // 0.01 degree of latitude at 37.4 N is 1,110 m on WGS84 (1,112 m on a sphere).
        assert!((y - 1_109.9).abs() < 1.0, "{y}");
        assert!((x - 884.8).abs() < 1.0, "{x}");
        // Across the antimeridian.
        let g = GeoFrame::new([0.0, 179.999]).unwrap();
        let (x, _) = g.to_local(0.0, -179.999);
        assert!((x - 222.6).abs() < 1.0, "{x}");
        assert!((g.to_geo(x, 0.0)[1] + 179.999).abs() < 1e-9);
    }

    #[test]
    fn a_valid_sentence_parses_to_cpb_over_five_seconds() {
        let s = parse(
            "$BNRDD,202,2012-07-23T01:49:07Z,33,4,34,A,4232.4106,N,-8312.4727,W,224.70,A,300,5*7A",
        )
        .unwrap();
        assert_eq!(s.cpb, 4);
        assert!((s.lat - (42.0 + 32.4106 / 60.0)).abs() < 1e-9);
        // The TinyGPS bug: negative and W is still west.
        assert!((s.lon + (83.0 + 12.4727 / 60.0)).abs() < 1e-9);
        assert_eq!(s.t, 1_343_008_147.0);
    }

    fn with_checksum(body: &str) -> String {
        format!("${body}*{:02X}", body.bytes().fold(0u8, |a, b| a ^ b))
    }

    #[test]
    fn bad_sentences_say_why() {
        let unknown = with_checksum(
            "BXRDD,2709,2016-09-20T04:09:22Z,45,5,3428,A,5148.0005,N,00010.5344,E,87.20,A,10,83",
        );
        let short = with_checksum("BNRDD,2709,2016-09-20T04:09:22Z,45,5");
        let letters = with_checksum(
            "BNRDD,2709,2016-09-20T04:09:22Z,4x5,5,3428,A,5148.0005,N,00010.5344,E,87.20,A,10,83",
        );
        assert!(parse(&unknown).unwrap_err().contains("unknown sentence"));
        assert!(parse(&short).unwrap_err().contains("fields"));
        assert!(parse(&letters).unwrap_err().contains("bad CPM"));
        let cases = [
            (
                "$BNRDD,202,2012-07-23T01:49:07Z,33,4,34,A,4232.4106,N,-8312.4727,W,224.70,A,300,5*7B",
                "checksum mismatch",
            ),
            (
                "$BNRdD,2709,2016-09-20T04:09:22Z,45,5,3428,A,5148.0005,N,00010.5344,E,87.20,A,10,83*7E",
                "checksum mismatch",
            ),
            (
                "$BGRDD,002,2011-07-05T13:51:48Z,7,3,7,V,3538.5284,N,13943.1506,E,93.0,V,16.0,0*5c",
                "no GPS fix",
            ),
            (
                "$BNRDD,2709,2016-09-20T04:09:27Z,47,5,3433,A,5148.0669,N,00010.5485,E,90.30,A,9,89*40-",
                "bad checksum field",
            ),
            ("$BNRDD,1,2", "no checksum"),
        ];
        for (line, why) in cases {
            let err = parse(line).unwrap_err();
            assert!(err.contains(why), "{line}: {err}");
        }
    }

    #[test]
    fn times_are_utc_seconds() {
        assert_eq!(parse_time("1970-01-01T00:00:00Z"), Some(0.0));
        assert_eq!(parse_time("2000-03-01T00:00:01Z"), Some(951_868_801.0));
        assert_eq!(parse_time("2011-13-05T13:51:48Z"), None);
        assert_eq!(parse_time("2011-02-31T13:51:48Z"), None);
        assert_eq!(parse_time("2011-02-29T13:51:48Z"), None);
        assert!(parse_time("2012-02-29T13:51:48Z").is_some());
    }

    #[test]
    fn implausible_fields_are_refused_like_ndjson_refuses_them() {
        let cases = [
            (
                "BNRDD,2709,2016-09-20T04:09:22Z,45,5,3428,A,9959.9400,N,00010.5344,E,87.20,A,10,83",
                "implausible latitude",
            ),
            (
                "BNRDD,2709,2016-09-20T04:09:22Z,45,5,3428,A,5148.0005,N,99900.0000,E,87.20,A,10,83",
                "implausible longitude",
            ),
            (
                "BNRDD,2709,2016-09-20T04:09:22Z,45,5,3428,A,5148.0005,N,00010.5344,E,1e308,A,10,83",
                "bad altitude",
            ),
            (
                "BNRDD,2709,2016-09-20T04:09:22Z,45,18446744073709551615,3428,A,5148.0005,N,00010.5344,E,87.20,A,10,83",
                "implausible `counts`",
            ),
        ];
        for (body, why) in cases {
            let line = with_checksum(body);
            let mut decoder = crate::readings::decode::LineDecoder::new(
                crate::readings::record::ReadingDefaults {
                    height_m: 1.0,
                    dwell_s: 1.0,
                },
                None,
            );
            match decoder.decode(line.as_bytes()) {
                crate::readings::decode::Decoded::Rejected(reason) => {
                    assert!(reason.contains(why), "{body}: {reason}")
                }
                other => panic!("{body}: accepted as {other:?}"),
            }
        }
    }
}
