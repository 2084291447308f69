//! Mission files (TOML): parsing, `--set` overrides, validation, and what follows from them.
//!
//! Every table denies unknown keys, so a typo is an error naming the key rather than a
//! silent fallback to a default. Engine parameters left out are derived from the survey
//! (`Params::derive`).

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::engine::{Params, SurveyShape};
use crate::error::bad_input;
use crate::estimate::labeling::Method;
use crate::model::presets::{self, Preset};
use crate::model::{Detector, Geometry, Source};
use crate::readings::Reading;
use crate::readings::record::ReadingDefaults;
use crate::sim::{Pattern, Survey, derive_seed, random_scene, simulate};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct MissionFile {
    name: Option<String>,
    #[serde(default)]
    seed: u64,
    #[serde(default)]
    geometry: Geometry,
    area: Option<AreaSection>,
    detector: DetectorKeys,
    #[serde(default)]
    filter: FilterSection,
    #[serde(default)]
    estimate: EstimateSection,
    readings: Option<ReadingsSection>,
    simulate: Option<SimulateSection>,
    #[serde(default)]
    score: ScoreSection,
    geo: Option<GeoSection>,
}

/// Geographic readings (bGeigie) are converted to metres east and north of `origin`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct GeoSection {
    /// `[latitude, longitude]` in degrees.
    origin: [f64; 2],
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct AreaSection {
    min: Vec<f64>,
    max: Vec<f64>,
}

/// `[detector]` as written: a preset, or the values, or a preset with values overriding it.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct DetectorKeys {
    preset: Option<String>,
    height_m: Option<f64>,
    efficiency: Option<f64>,
    background_cps: Option<f64>,
    dwell_s: Option<f64>,
}

/// The detector: eq. 2's E and B, and defaults for readings that omit z or dwell.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectorSection {
    pub height_m: f64,
    pub efficiency: f64,
    pub background_cps: f64,
    pub dwell_s: f64,
    /// The named detector the values came from, if any (`model::presets`).
    pub preset: Option<&'static Preset>,
}

impl DetectorKeys {
    /// The values in force: explicit keys, else the preset's, else the defaults.
    fn resolve(&self) -> Result<DetectorSection, String> {
        let preset = match &self.preset {
            None => None,
            Some(name) => Some(presets::find(name).ok_or_else(|| {
                format!(
                    "`detector.preset` = \"{name}\" is not a known detector (known: {})",
                    presets::names()
                )
            })?),
        };
        let efficiency = self
            .efficiency
            .or(preset.map(Preset::efficiency))
            .ok_or_else(|| {
                format!(
                    "`detector.efficiency` is missing: give it, or a `detector.preset` ({})",
                    presets::names()
                )
            })?;
        Ok(DetectorSection {
            height_m: self.height_m.unwrap_or_else(default_height),
            efficiency,
            background_cps: self
                .background_cps
                .or(preset.map(Preset::background_cps))
                .unwrap_or(0.0),
            dwell_s: self
                .dwell_s
                .or(preset.and_then(|p| p.dwell_s))
                .unwrap_or_else(default_dwell),
            preset,
        })
    }
}

fn default_height() -> f64 {
    1.0
}

fn default_dwell() -> f64 {
    1.0
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct FilterSection {
    particles: Option<usize>,
    fusion_range_m: Option<f64>,
    jitter_m: Option<f64>,
    jitter_strength_rel: Option<f64>,
    reinject_fraction: Option<f64>,
    resample_below_ess: Option<f64>,
    model_error: Option<f64>,
    strength_min_uci: Option<f64>,
    strength_max_uci: Option<f64>,
    init: Option<InitKind>,
    /// Guided initialization's point cloud (PLY or PCD), relative to the mission file.
    point_cloud: Option<PathBuf>,
    /// Voxel side for under-sampling the cloud (metres).
    voxel_m: Option<f64>,
}

/// How the first particles are drawn (`filter.init`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
enum InitKind {
    Uniform,
    PointCloud,
}

/// A track whose corridor covers less than this share of its bounding box draws particles
/// along the corridor: a lawnmower over a site covers its box (the paper's scenes keep the
/// uniform prior), a road across a district does not.
const CORRIDOR_SHARE: f64 = 0.5;

/// Default voxel for under-sampling a point cloud: surfaces every 10 cm, a few thousand
/// prior points for a room (the office scan: 16,729 points at 5 cm -> 5,600 at 10 cm).
const DEFAULT_VOXEL_M: f64 = 0.1;

/// `estimate.method`: one of the engine's methods, or "map": the refit's point sources
/// with a contamination map always fitted to what they leave (`estimate::contamination`).
#[derive(Debug, Clone, Copy, PartialEq)]
enum MethodKey {
    Engine(Method),
    Map,
}

/// The names `estimate.method` takes, in the order an error lists them.
const METHOD_NAMES: [&str; 4] = ["refit", "paper", "naive", "map"];

/// By name, so that a wrong one is told the right ones, as every other named value is (as
/// an untagged enum it got "data did not match any variant of untagged enum MethodKey").
impl<'de> Deserialize<'de> for MethodKey {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::{Error, IntoDeserializer, value::StrDeserializer};
        let name = String::deserialize(d)?;
        if name == "map" {
            return Ok(MethodKey::Map);
        }
        // The engine's methods by their own names (`Method`'s serde names).
        let engine: StrDeserializer<'_, serde::de::value::Error> =
            name.as_str().into_deserializer();
        Method::deserialize(engine)
            .map(MethodKey::Engine)
            .map_err(|_| D::Error::unknown_variant(&name, &METHOD_NAMES))
    }
}

/// When the replay fits a contamination map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MapMode {
    /// When the point sources leave counts unexplained (checksum over `bg_thresh`).
    #[default]
    Auto,
    /// Always (`method = "map"`).
    Always,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct EstimateSection {
    method: Option<MethodKey>,
    clustering: Option<crate::estimate::clustering::Clustering>,
    source_models: Option<Vec<crate::engine::params::SourceModel>>,
    bandwidth_m: Option<f64>,
    bandwidth_uci: Option<f64>,
    min_support_fraction: Option<f64>,
    source_thresh_uci: Option<f64>,
    confidence_thresh: Option<f64>,
    k: Option<usize>,
    confidence_weights: Option<Vec<f64>>,
    model_error: Option<f64>,
    bg_thresh: Option<f64>,
    max_iterations: Option<usize>,
    steps_per_estimate: Option<usize>,
    min_gain: Option<f64>,
    fit_background: Option<bool>,
    outlier_screen: Option<bool>,
    second_opinion: Option<bool>,
    position_error_m: Option<f64>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ReadingsSection {
    file: PathBuf,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct SimulateSection {
    #[serde(default)]
    pattern: Pattern,
    spacing_m: f64,
    #[serde(default = "default_passes")]
    passes: usize,
    #[serde(default)]
    source: Vec<SourceSpec>,
    random: Option<RandomSources>,
    /// Detector heights of a 3-D survey (each pass flies the pattern at every one).
    #[serde(default)]
    heights_m: Vec<f64>,
}

fn default_passes() -> usize {
    1
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct SourceSpec {
    /// A point source's position...
    #[serde(default)]
    position: Vec<f64>,
    /// ...or a uniform line source's two ends (a wall, a pipe).
    ends: Option<[Vec<f64>; 2]>,
    strength_uci: f64,
}

impl SourceSpec {
    fn source(&self) -> Source {
        match &self.ends {
            Some([a, b]) => Source::line(a, b, self.strength_uci),
            None => Source {
                position: self.position.clone(),
                strength_uci: self.strength_uci,
                extent: None,
                dipole: None,
            },
        }
    }
}

/// Random ground truth drawn from the seed (the Table I protocol).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RandomSources {
    count: usize,
    strength_uci: [f64; 2],
    #[serde(default = "default_separation")]
    min_separation_m: f64,
    #[serde(default = "default_margin")]
    margin_m: f64,
}

fn default_separation() -> f64 {
    3.0
}

fn default_margin() -> f64 {
    1.0
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ScoreSection {
    #[serde(default = "default_match_radius")]
    match_radius_m: f64,
}

impl Default for ScoreSection {
    fn default() -> Self {
        ScoreSection {
            match_radius_m: default_match_radius(),
        }
    }
}

fn default_match_radius() -> f64 {
    1.0
}

/// Where the readings of a mission come from.
#[derive(Debug, Clone, PartialEq)]
pub enum ReadingsSource {
    File(PathBuf),
    Simulated,
}

/// A validated mission.
#[derive(Debug, Clone)]
pub struct Mission {
    pub path: PathBuf,
    pub name: String,
    pub seed: u64,
    pub geometry: Geometry,
    /// `None` when the mission leaves the area to the readings' bounding box.
    pub area: Option<(Vec<f64>, Vec<f64>)>,
    pub detector: DetectorSection,
    pub readings: Option<ReadingsSource>,
    pub match_radius_m: f64,
    /// `[geo] origin`, `[lat, lon]` degrees.
    pub geo_origin: Option<[f64; 2]>,
    /// When a contamination map is fitted (`estimate.method = "map"`: always).
    pub map: MapMode,
    simulate: Option<SimulateSection>,
    /// Guided initialization: the point cloud's file and its voxel-sampled points.
    cloud: Option<PriorCloud>,
    filter: FilterSection,
    estimate: EstimateSection,
}

/// A point cloud named by `filter.point_cloud`, under-sampled for the prior.
#[derive(Debug, Clone)]
pub struct PriorCloud {
    pub path: PathBuf,
    pub points: std::sync::Arc<Vec<[f64; 3]>>,
    pub voxel_m: f64,
    pub bounds: ([f64; 3], [f64; 3]),
}

/// Load `filter.point_cloud` when `filter.init` asks for it. Errors name the key and file.
fn load_prior_cloud(base: &Path, f: &FilterSection) -> Result<Option<PriorCloud>, String> {
    let file = match (f.init, &f.point_cloud) {
        (None | Some(InitKind::Uniform), None) => return Ok(None),
        (Some(InitKind::Uniform), Some(_)) => {
            return Err(
                "`filter.point_cloud` is set but `filter.init` is \"uniform\": set init = \"point-cloud\" or drop the cloud"
                    .into(),
            );
        }
        (Some(InitKind::PointCloud), None) => {
            return Err("`filter.init` = \"point-cloud\" needs `filter.point_cloud` = FILE".into());
        }
        (_, Some(file)) => base.join(file),
    };
    let voxel_m = f.voxel_m.unwrap_or(DEFAULT_VOXEL_M);
    if !(voxel_m.is_finite() && voxel_m > 0.0) {
        return Err(format!("`filter.voxel_m` must be positive (got {voxel_m})"));
    }
    let cloud = crate::pointcloud::load(&file)
        .map_err(|e| format!("`filter.point_cloud` {}: {e}", file.display()))?;
    let bounds = cloud.bounds();
    let points = crate::pointcloud::voxel_downsample(&cloud.points, voxel_m);
    Ok(Some(PriorCloud {
        path: file,
        points: std::sync::Arc::new(points),
        voxel_m,
        bounds,
    }))
}

/// A mission file is a page of TOML; anything over this is not one (`/dev/zero`).
pub const MAX_MISSION_BYTES: u64 = 1024 * 1024;

/// Most readings a `[simulate]` table may ask for (all passes and heights): 10 M readings
/// are ~1 GB in memory; a typo in `spacing_m` must be an error, not an abort.
pub const MAX_SIMULATED_READINGS: f64 = 1e7;

/// Most random sources a scene may draw.
pub const MAX_RANDOM_SOURCES: usize = 1000;

/// Read a mission file, at most `MAX_MISSION_BYTES`.
pub fn read_mission_text(path: &Path) -> anyhow::Result<String> {
    use std::io::Read as _;
    let name = path.display();
    let file = std::fs::File::open(path)
        .map_err(|e| bad_input(format!("{name}: cannot read mission: {e}")))?;
    let mut bytes = Vec::new();
    file.take(MAX_MISSION_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| bad_input(format!("{name}: cannot read mission: {e}")))?;
    if bytes.len() as u64 > MAX_MISSION_BYTES {
        return Err(bad_input(format!(
            "{name}: more than {} KB: not a mission file",
            MAX_MISSION_BYTES >> 10
        )));
    }
    String::from_utf8(bytes)
        .map_err(|_| bad_input(format!("{name}: not UTF-8 text: not a mission file")))
}

/// Set `key` (dotted) in a TOML table to `value` (TOML syntax; a bare word is a string).
fn apply_override(table: &mut toml::Table, key: &str, value: &str) -> Result<(), String> {
    let parsed: toml::Value = toml::from_str::<toml::Table>(&format!("v = {value}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(value.to_string()));
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(format!("--set {key}: not a key"));
    }
    let mut node = table;
    for part in &parts[..parts.len() - 1] {
        let entry = node
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node = entry
            .as_table_mut()
            .ok_or_else(|| format!("--set {key}: `{part}` is not a table"))?;
    }
    node.insert(parts[parts.len() - 1].to_string(), parsed);
    Ok(())
}

/// Split `KEY=VALUE`.
pub fn parse_set(arg: &str) -> Result<(String, String), String> {
    match arg.split_once('=') {
        Some((k, v)) if !k.trim().is_empty() => Ok((k.trim().to_string(), v.trim().to_string())),
        _ => Err(format!("--set takes KEY=VALUE (got `{arg}`)")),
    }
}

fn finite_vec(key: &str, v: &[f64]) -> Result<(), String> {
    match v.iter().find(|x| !x.is_finite()) {
        Some(x) => Err(format!("`{key}` must hold finite numbers (got {x})")),
        None => Ok(()),
    }
}

impl Mission {
    /// Read, override and validate a mission file.
    pub fn load(path: &Path, overrides: &[(String, String)]) -> anyhow::Result<Mission> {
        let text = read_mission_text(path)?;
        Mission::from_text(path, &text, overrides)
    }

    /// Parse a mission's text; `path` names it in errors and anchors relative file names.
    pub fn from_text(
        path: &Path,
        text: &str,
        overrides: &[(String, String)],
    ) -> anyhow::Result<Mission> {
        let name = path.display();
        let file: MissionFile = if overrides.is_empty() {
            toml::from_str(text)
                .map_err(|e| bad_input(format!("{name}: {}", e.to_string().trim_end())))?
        } else {
            let mut table: toml::Table = toml::from_str(text)
                .map_err(|e| bad_input(format!("{name}: {}", e.to_string().trim_end())))?;
            for (k, v) in overrides {
                apply_override(&mut table, k, v).map_err(|e| bad_input(format!("{name}: {e}")))?;
            }
            toml::Value::Table(table)
                .try_into()
                .map_err(|e: toml::de::Error| {
                    bad_input(format!("{name} (with --set): {}", e.to_string().trim_end()))
                })?
        };
        Mission::from_file(path, file).map_err(|e| bad_input(format!("{name}: {e}")))
    }

    fn from_file(path: &Path, f: MissionFile) -> Result<Mission, String> {
        let dims = f.geometry.position_dims();
        let area = match &f.area {
            Some(a) => {
                if a.min.len() != dims || a.max.len() != dims {
                    return Err(format!(
                        "`area.min` and `area.max` need {dims} coordinates for geometry {:?}",
                        f.geometry
                    ));
                }
                finite_vec("area.min", &a.min)?;
                finite_vec("area.max", &a.max)?;
                if let Some(d) = (0..dims).find(|&d| a.max[d] <= a.min[d]) {
                    return Err(format!(
                        "`area` is empty or inverted in coordinate {d}: min {} >= max {}",
                        a.min[d], a.max[d]
                    ));
                }
                Some((a.min.clone(), a.max.clone()))
            }
            None => None,
        };
        let detector = f.detector.resolve()?;
        let d = &detector;
        if !(d.efficiency.is_finite() && d.efficiency > 0.0) {
            return Err(format!(
                "`detector.efficiency` must be positive (got {})",
                d.efficiency
            ));
        }
        if !(d.background_cps.is_finite() && d.background_cps >= 0.0) {
            return Err(format!(
                "`detector.background_cps` must be non-negative (got {})",
                d.background_cps
            ));
        }
        if !(d.dwell_s.is_finite() && d.dwell_s > 0.0) {
            return Err(format!(
                "`detector.dwell_s` must be positive (got {})",
                d.dwell_s
            ));
        }
        if !d.height_m.is_finite() {
            return Err(format!(
                "`detector.height_m` must be finite (got {})",
                d.height_m
            ));
        }
        if let Some(s) = &f.simulate {
            if !(s.spacing_m.is_finite() && s.spacing_m > 0.0) {
                return Err(format!(
                    "`simulate.spacing_m` must be positive (got {})",
                    s.spacing_m
                ));
            }
            if s.passes == 0 {
                return Err("`simulate.passes` must be at least 1".into());
            }
            if let Some(a) = &area {
                let per_axis = |d: usize| ((a.1[d] - a.0[d]) / s.spacing_m).floor().max(1.0);
                let total =
                    per_axis(0) * per_axis(1) * s.heights_m.len().max(1) as f64 * s.passes as f64;
                if total > MAX_SIMULATED_READINGS {
                    return Err(format!(
                        "`simulate.spacing_m` = {} with `passes` = {} asks for {total:.0} readings, more than {MAX_SIMULATED_READINGS:e}",
                        s.spacing_m, s.passes
                    ));
                }
            }
            if area.is_none() {
                return Err("a mission with [simulate] needs an [area]".into());
            }
            if f.geometry == Geometry::Volume && s.random.is_some() {
                return Err(
                    "`simulate.random` draws ground scenes only: list the 3-D sources as [[simulate.source]]"
                        .into(),
                );
            }
            finite_vec("simulate.heights_m", &s.heights_m)?;
            if s.heights_m.len() > 1000 {
                return Err("`simulate.heights_m` holds more than 1000 heights".into());
            }
            for (i, src) in s.source.iter().enumerate() {
                match &src.ends {
                    Some(ends) => {
                        if !src.position.is_empty() {
                            return Err(format!(
                                "`simulate.source[{i}]`: give `position` (a point) or `ends` (a line), not both"
                            ));
                        }
                        for (k, end) in ends.iter().enumerate() {
                            if end.len() != dims {
                                return Err(format!(
                                    "`simulate.source[{i}].ends[{k}]` needs {dims} coordinates"
                                ));
                            }
                            finite_vec(&format!("simulate.source[{i}].ends[{k}]"), end)?;
                        }
                    }
                    None => {
                        if src.position.len() != dims {
                            return Err(format!(
                                "`simulate.source[{i}].position` needs {dims} coordinates"
                            ));
                        }
                        finite_vec(&format!("simulate.source[{i}].position"), &src.position)?;
                    }
                }
                if !(src.strength_uci.is_finite() && src.strength_uci >= 0.0) {
                    return Err(format!(
                        "`simulate.source[{i}].strength_uci` must be non-negative"
                    ));
                }
            }
            if let Some(r) = &s.random {
                if r.count > MAX_RANDOM_SOURCES {
                    return Err(format!(
                        "`simulate.random.count` = {} is more than {MAX_RANDOM_SOURCES}",
                        r.count
                    ));
                }
                if !(r.strength_uci[0] > 0.0
                    && r.strength_uci[1] >= r.strength_uci[0]
                    && r.strength_uci[1].is_finite())
                {
                    return Err(
                        "`simulate.random.strength_uci` must be [low, high] with 0 < low <= high"
                            .into(),
                    );
                }
                if !s.source.is_empty() {
                    return Err(
                        "use either [[simulate.source]] or [simulate.random], not both".into(),
                    );
                }
            }
        }
        if let Some(g) = &f.geo
            && !((-90.0..=90.0).contains(&g.origin[0]) && (-180.0..=180.0).contains(&g.origin[1]))
        {
            return Err(format!(
                "`geo.origin` must be [latitude, longitude] in degrees (got {:?})",
                g.origin
            ));
        }
        if !(f.score.match_radius_m.is_finite() && f.score.match_radius_m > 0.0) {
            return Err(format!(
                "`score.match_radius_m` must be positive (got {})",
                f.score.match_radius_m
            ));
        }
        let base = path.parent().unwrap_or(Path::new("."));
        let cloud = load_prior_cloud(base, &f.filter)?;
        let readings = match (&f.readings, &f.simulate) {
            (Some(r), _) => Some(ReadingsSource::File(base.join(&r.file))),
            (None, Some(_)) => Some(ReadingsSource::Simulated),
            (None, None) => None,
        };
        let name = f.name.clone().unwrap_or_else(|| {
            path.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "mission".into())
        });
        Ok(Mission {
            path: path.to_path_buf(),
            name,
            seed: f.seed,
            geometry: f.geometry,
            area,
            detector,
            readings,
            match_radius_m: f.score.match_radius_m,
            geo_origin: f.geo.map(|g| g.origin),
            map: match f.estimate.method {
                Some(MethodKey::Map) => MapMode::Always,
                _ => MapMode::Auto,
            },
            simulate: f.simulate,
            cloud,
            filter: f.filter,
            estimate: f.estimate,
        })
    }

    pub fn detector(&self) -> Detector {
        Detector {
            efficiency: self.detector.efficiency,
            background_cps: self.detector.background_cps,
        }
    }

    pub fn reading_defaults(&self) -> ReadingDefaults {
        ReadingDefaults {
            height_m: self.detector.height_m,
            dwell_s: self.detector.dwell_s,
        }
    }

    /// The ground truth, when the mission knows it: listed sources, or the random scene of
    /// this seed.
    pub fn truth(&self, seed: u64) -> Option<Vec<Source>> {
        let s = self.simulate.as_ref()?;
        if let Some(r) = &s.random {
            let (min, max) = self.area.as_ref()?;
            let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(seed, 1));
            return random_scene(
                r.count,
                [min[0], min[1]],
                [max[0], max[1]],
                r.margin_m,
                r.min_separation_m,
                r.strength_uci,
                &mut rng,
            );
        }
        if s.source.is_empty() {
            return None;
        }
        Some(s.source.iter().map(SourceSpec::source).collect())
    }

    /// Simulate the mission's survey for this seed (None without a [simulate] table).
    pub fn simulate(&self, seed: u64) -> Option<Result<Vec<Reading>, String>> {
        let s = self.simulate.as_ref()?;
        let (min, max) = self.area.as_ref()?;
        let Some(truth) = self
            .truth(seed)
            .or_else(|| s.random.is_none().then(Vec::new))
        else {
            return Some(Err("`simulate.random`: cannot place that many sources with that separation in the area".into()));
        };
        let survey = Survey {
            pattern: s.pattern,
            area_min: [min[0], min[1]],
            area_max: [max[0], max[1]],
            spacing_m: s.spacing_m,
            passes: s.passes,
            height_m: self.detector.height_m,
            heights_m: s.heights_m.clone(),
            dwell_s: self.detector.dwell_s,
            detector: self.detector(),
        };
        let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(seed, 3));
        Some(Ok(simulate(&survey, &truth, &mut rng)))
    }

    /// The area to localize in: the mission's, or the readings' bounding box plus a margin
    /// of one fusion range (or 10 % of the extent, whichever is larger).
    pub fn area_for(&self, readings: &[Reading]) -> (Vec<f64>, Vec<f64>) {
        if let Some(a) = &self.area {
            return a.clone();
        }
        let dims = self.geometry.position_dims();
        let coord = |r: &Reading, d: usize| [r.x, r.y, r.z][d];
        let mut min = vec![f64::INFINITY; dims];
        let mut max = vec![f64::NEG_INFINITY; dims];
        for r in readings {
            for d in 0..dims {
                min[d] = min[d].min(coord(r, d));
                max[d] = max[d].max(coord(r, d));
            }
        }
        // The sources may sit anywhere on the cloud's surfaces, beyond the readings.
        if let Some(c) = &self.cloud {
            for d in 0..dims {
                min[d] = min[d].min(c.bounds.0[d]);
                max[d] = max[d].max(c.bounds.1[d]);
            }
        }
        // A margin of one fusion range (the default one if unset): sources beyond the last
        // reading, or beyond the last detector plane of a 3-D survey, are still inside.
        let reach = self
            .filter
            .fusion_range_m
            .unwrap_or_else(|| 1.5 * typical_spacing(readings));
        for d in 0..dims {
            let extent = (max[d] - min[d]).max(1.0);
            let margin = (0.1 * extent).max(reach);
            min[d] -= margin;
            max[d] += margin;
        }
        (min, max)
    }

    /// The guided-initialization cloud, if the mission names one.
    pub fn cloud(&self) -> Option<&PriorCloud> {
        self.cloud.as_ref()
    }

    /// The particle prior for guided initialization: the cloud's voxel points, equally
    /// weighted, spread by half a voxel.
    pub fn prior(&self) -> Option<std::sync::Arc<crate::filter::init::PositionPrior>> {
        let c = self.cloud.as_ref()?;
        let dims = self.geometry.position_dims();
        Some(std::sync::Arc::new(crate::filter::init::PositionPrior {
            points: c.points.iter().map(|p| p[..dims].to_vec()).collect(),
            weights: vec![1.0; c.points.len()],
            spread_m: 0.5 * c.voxel_m,
            area_m2: None,
        }))
    }

    /// Where particles are drawn from: the point cloud when the mission names one, else for
    /// a ground survey without an `[area]` whose track is long and thin the corridor within
    /// a fusion range of its readings (`filter::corridor`), else `None` (uniform over the
    /// area). `filter.init = "uniform"` keeps the whole box.
    pub fn particle_prior(
        &self,
        readings: &[Reading],
    ) -> Option<std::sync::Arc<crate::filter::init::PositionPrior>> {
        if let Some(p) = self.prior() {
            return Some(p);
        }
        if self.area.is_some()
            || self.filter.init == Some(InitKind::Uniform)
            || self.geometry != Geometry::Ground
        {
            return None;
        }
        let reach = self
            .filter
            .fusion_range_m
            .unwrap_or_else(|| 1.5 * typical_spacing(readings));
        let c = crate::filter::corridor::corridor(readings, reach)?;
        let (min, max) = self.area_for(readings);
        let bbox = (max[0] - min[0]) * (max[1] - min[1]);
        (c.area_m2 < CORRIDOR_SHARE * bbox).then(|| std::sync::Arc::new(c.prior))
    }

    /// A cloud in another frame than the readings is a configuration error: no reading lies
    /// within a metre of its bounding box.
    pub fn check_cloud_frame(&self, readings: &[Reading]) -> Result<(), String> {
        let Some(c) = &self.cloud else {
            return Ok(());
        };
        let (lo, hi) = c.bounds;
        let near = |r: &Reading| {
            let p = r.position();
            (0..3).all(|d| p[d] >= lo[d] - 1.0 && p[d] <= hi[d] + 1.0)
        };
        if readings.iter().any(near) {
            return Ok(());
        }
        Err(format!(
            "`filter.point_cloud` {}: no reading lies within its bounds ({:.2}..{:.2}, {:.2}..{:.2}, {:.2}..{:.2} m): is it in another frame than the readings?",
            c.path.display(),
            lo[0],
            hi[0],
            lo[1],
            hi[1],
            lo[2],
            hi[2]
        ))
    }

    /// The survey's shape as the defaults see it.
    /// `prior`: the particles' prior (`particle_prior`); a corridor's area stands for the box's.
    pub fn survey_shape(
        &self,
        readings: &[Reading],
        passes: usize,
        prior: Option<&crate::filter::init::PositionPrior>,
    ) -> SurveyShape {
        let (min, max) = self.area_for(readings);
        let area_m2 = prior
            .and_then(|p| p.area_m2)
            .unwrap_or((max[0] - min[0]) * (max[1] - min[1]));
        let spacing = self
            .simulate
            .as_ref()
            .map(|s| s.spacing_m)
            .unwrap_or_else(|| typical_spacing(readings));
        let bg = self.detector.background_cps;
        // The peak sets the strength prior and the strength bandwidth: a glitch must not.
        // Readings the outlier screen would flag (at the default fusion range) are left out.
        let radius = self.filter.fusion_range_m.unwrap_or(1.5 * spacing);
        let outlier =
            crate::estimate::outliers::screen(readings, self.detector(), self.geometry, radius);
        let peak = readings
            .iter()
            .zip(&outlier)
            .filter(|(_, o)| !**o)
            .map(|(r, _)| r.counts as f64 / r.dwell_s - bg)
            .fold(f64::NEG_INFINITY, f64::max);
        SurveyShape {
            area_m2,
            spacing_m: spacing,
            height_m: self.detector.height_m,
            peak_excess_cps: peak.is_finite().then_some(peak),
            efficiency: self.detector.efficiency,
            background_cps: bg,
            dwell_s: self.detector.dwell_s,
            passes,
        }
    }

    /// Engine parameters: derived defaults, then what the mission sets. Errors name the key.
    pub fn params(&self, shape: SurveyShape) -> Result<Params, String> {
        let area_m2 = shape.area_m2;
        let mut p = Params::derive(shape);
        let (f, e) = (&self.filter, &self.estimate);
        macro_rules! set {
            ($src:expr => $dst:expr) => {
                if let Some(v) = $src.clone() {
                    $dst = v;
                }
            };
        }
        set!(f.particles => p.particles);
        set!(f.fusion_range_m => p.fusion_range_m);
        // The default support follows the fusion range the mission sets.
        p.min_support_fraction =
            crate::engine::params::default_min_support_fraction(p.fusion_range_m, area_m2);
        set!(f.jitter_m => p.jitter_m);
        set!(f.jitter_strength_rel => p.jitter_strength_rel);
        set!(f.reinject_fraction => p.reinject_fraction);
        set!(f.resample_below_ess => p.resample_below_ess);
        set!(f.model_error => p.filter_model_error);
        set!(f.strength_min_uci => p.strength_min_uci);
        set!(f.strength_max_uci => p.strength_max_uci);
        match e.method {
            Some(MethodKey::Engine(m)) => p.method = m,
            Some(MethodKey::Map) => p.method = Method::Refit,
            None => {}
        }
        set!(e.clustering => p.clustering);
        set!(e.source_models => p.source_models);
        set!(e.bandwidth_m => p.bandwidth_m);
        set!(e.bandwidth_uci => p.bandwidth_uci);
        set!(e.min_support_fraction => p.min_support_fraction);
        set!(e.source_thresh_uci => p.source_thresh_uci);
        set!(e.confidence_thresh => p.confidence_thresh);
        set!(e.k => p.k);
        set!(e.confidence_weights => p.confidence_weights);
        set!(e.model_error => p.model_error);
        set!(e.max_iterations => p.max_iterations);
        set!(e.steps_per_estimate => p.steps_per_estimate);
        set!(e.min_gain => p.min_gain);
        set!(e.fit_background => p.fit_background);
        set!(e.outlier_screen => p.outlier_screen);
        set!(e.second_opinion => p.second_opinion);
        set!(e.position_error_m => p.position_error_m);
        if e.bg_thresh.is_some() {
            p.bg_thresh = e.bg_thresh;
        }
        // The diagonal of a square of the survey's area: bounds are generous factors of it.
        p.validate_for_span((2.0 * shape.area_m2).sqrt())?;
        Ok(p)
    }
}

/// Median distance from each distinct reading position to its nearest neighbour.
pub fn typical_spacing(readings: &[Reading]) -> f64 {
    let mut pts: Vec<(f64, f64)> = readings.iter().map(|r| (r.x, r.y)).collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    pts.dedup_by(|a, b| (a.0 - b.0).abs() < 1e-3 && (a.1 - b.1).abs() < 1e-3);
    if pts.len() < 2 {
        return 1.0;
    }
    // A sample keeps this O(n * 512) on long logs.
    let step = (pts.len() / 512).max(1);
    let mut nearest: Vec<f64> = pts
        .iter()
        .step_by(step)
        .map(|a| {
            pts.iter()
                .filter(|b| *b != a)
                .map(|b| (a.0 - b.0).hypot(a.1 - b.1))
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    nearest.sort_by(f64::total_cmp);
    nearest[nearest.len() / 2]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(text: &str) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.toml");
        std::fs::write(&path, text).unwrap();
        (dir, path)
    }

    const MINIMAL: &str = "[area]\nmin = [0.0, 0.0]\nmax = [10.0, 10.0]\n[detector]\nefficiency = 1e-3\n[readings]\nfile = \"r.ndjson\"\n";

    fn err(text: &str) -> String {
        let (_d, p) = write(text);
        Mission::load(&p, &[]).unwrap_err().to_string()
    }

    #[test]
    fn a_minimal_mission_gets_derived_defaults() {
        let (_d, p) = write(MINIMAL);
        let m = Mission::load(&p, &[]).unwrap();
        assert_eq!(m.name, "m");
        assert_eq!(
            m.readings,
            Some(ReadingsSource::File(p.parent().unwrap().join("r.ndjson")))
        );
        let shape = SurveyShape {
            peak_excess_cps: Some(500.0),
            ..SurveyShape::unit_room()
        };
        let params = m.params(shape).unwrap();
        assert_eq!(params.fusion_range_m, 1.5);
    }

    #[test]
    fn unknown_keys_are_errors_naming_the_key() {
        let e = err(&MINIMAL.replace("efficiency = 1e-3", "efficiency = 1e-3\nefficency = 2"));
        assert!(e.contains("efficency"), "{e}");
        let e = err(&format!("{MINIMAL}[filter]\nfusion_rang_m = 3.0\n"));
        assert!(e.contains("fusion_rang_m"), "{e}");
    }

    #[test]
    fn wrong_types_and_bad_values_name_the_key() {
        let e = err(&format!("{MINIMAL}[filter]\nparticles = \"many\"\n"));
        assert!(e.contains("particles"), "{e}");
        let e = err(&MINIMAL.replace("max = [10.0, 10.0]", "max = [10.0, -1.0]"));
        assert!(e.contains("area") && e.contains("inverted"), "{e}");
        let e = err(&MINIMAL.replace("efficiency = 1e-3", "efficiency = 0.0"));
        assert!(e.contains("detector.efficiency"), "{e}");
        let e = err("[area\nmin = 1");
        assert!(e.contains("m.toml"), "{e}");
    }

    #[test]
    fn a_detector_preset_gives_its_values_and_explicit_keys_override_them() {
        let with = |keys: &str| MINIMAL.replace("efficiency = 1e-3", keys);
        let (_d, p) = write(&with("preset = \"bgeigie-nano\""));
        let m = Mission::load(&p, &[]).unwrap();
        let nano = presets::find("bgeigie-nano").unwrap();
        assert_eq!(m.detector.efficiency, nano.efficiency());
        assert_eq!(m.detector.dwell_s, 5.0);
        assert_eq!(m.detector.preset, Some(nano));
        let (_d, p) = write(&with(
            "preset = \"nai-2x2\"\nefficiency = 2e-4\nbackground_cps = 90",
        ));
        let m = Mission::load(&p, &[]).unwrap();
        assert_eq!(
            (m.detector.efficiency, m.detector.background_cps),
            (2e-4, 90.0)
        );
        let e = err(&with("preset = \"geiger-9000\""));
        assert!(
            e.contains("detector.preset") && e.contains("geiger-9000"),
            "{e}"
        );
        assert!(e.contains("bgeigie-nano"), "{e}");
        let e = err(&with("height_m = 1.0"));
        assert!(
            e.contains("detector.efficiency") && e.contains("preset"),
            "{e}"
        );
    }

    #[test]
    fn the_three_clusterings_are_accepted_and_others_refused_naming_the_key() {
        use crate::estimate::clustering::Clustering;
        for (name, want) in [
            ("mean-shift", Clustering::MeanShift),
            ("hierarchical", Clustering::Hierarchical),
            ("particle-id", Clustering::ParticleId),
        ] {
            let (_d, p) = write(&format!("{MINIMAL}[estimate]\nclustering = \"{name}\"\n"));
            let m = Mission::load(&p, &[]).unwrap();
            let shape = SurveyShape::unit_room();
            assert_eq!(m.params(shape).unwrap().clustering, want);
        }
        let e = err(&format!("{MINIMAL}[estimate]\nclustering = \"kmeans\"\n"));
        assert!(e.contains("clustering") && e.contains("kmeans"), "{e}");
    }

    #[test]
    fn zero_particles_is_refused_by_params() {
        let (_d, p) = write(&format!("{MINIMAL}[filter]\nparticles = 0\n"));
        let m = Mission::load(&p, &[]).unwrap();
        let shape = SurveyShape::unit_room();
        assert!(m.params(shape).unwrap_err().contains("particles"));
    }

    #[test]
    fn set_overrides_a_key_and_rejects_unknown_ones() {
        let (_d, p) = write(MINIMAL);
        let m = Mission::load(
            &p,
            &[
                ("filter.fusion_range_m".into(), "4".into()),
                ("seed".into(), "9".into()),
            ],
        )
        .unwrap();
        assert_eq!(m.seed, 9);
        let shape = SurveyShape::unit_room();
        assert_eq!(m.params(shape).unwrap().fusion_range_m, 4.0);
        let e = Mission::load(&p, &[("filter.fusion".into(), "4".into())])
            .unwrap_err()
            .to_string();
        assert!(e.contains("fusion"), "{e}");
        assert!(parse_set("novalue").is_err());
    }

    #[test]
    fn random_truth_depends_on_the_seed_only() {
        let text = "[area]\nmin = [0.0, 0.0]\nmax = [20.0, 20.0]\n[detector]\nefficiency = 1e-3\n[simulate]\nspacing_m = 2.0\n[simulate.random]\ncount = 3\nstrength_uci = [20.0, 100.0]\n";
        let (_d, p) = write(text);
        let m = Mission::load(&p, &[]).unwrap();
        assert_eq!(m.truth(1), m.truth(1));
        assert_ne!(m.truth(1), m.truth(2));
        assert_eq!(m.truth(1).unwrap().len(), 3);
        assert_eq!(m.simulate(1).unwrap().unwrap().len(), 100);
    }

    #[test]
    fn typical_spacing_of_a_grid_is_its_step() {
        let rs: Vec<Reading> = (0..25)
            .map(|i| Reading {
                t: 0.0,
                x: (i % 5) as f64 * 2.0,
                y: (i / 5) as f64 * 2.0,
                z: 1.0,
                counts: 0,
                dwell_s: 1.0,
                pass: None,
                sensor: None,
                efficiency: None,
                line: 0,
            })
            .collect();
        assert_eq!(typical_spacing(&rs), 2.0);
    }
}
