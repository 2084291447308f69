//! The `Localizer`: the paper's inner loop (filter over time steps) and outer loop (estimate,
//! label, feed resolved sources back, repeat while the checksum is high).
//!
//! Pure and deterministic: no I/O, no threads of its own (rayon inside), one seeded RNG.
//! Drive it reading by reading (`observe`, `end_time_step`, `estimate`) for live input, or
//! with `solve` for a recorded survey. A live caller may estimate on a copy instead
//! (`snapshot_for_estimate`, then `adopt_estimate` or `show_provisional`: `deferred`).

mod deferred;
mod dropouts;
mod evidence;
mod fits;
pub mod params;
pub mod replay;
mod second_opinion;
mod warnings;

pub use deferred::{AdoptionChecked, AdoptionWork};
pub use evidence::Evidence;
pub use fits::CandidateFit;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

pub use params::{Params, SurveyShape};

use crate::estimate::clustering::{
    Clustering, HIERARCHICAL_CUT, MAX_HIERARCHICAL, hierarchical, particle_id,
};
use crate::estimate::confidence::ConfidenceParams;
use crate::estimate::labeling::{Candidate, Cluster, LabelParams, Labeling, Method, Status, label};
use crate::estimate::mean_shift::{MeanShiftParams, Seeding, mean_shift};
use crate::estimate::outliers;
use crate::estimate::position_error;
use crate::estimate::refit::RefitParams;
use crate::estimate::sites::{Site, pool_onto};
use crate::filter::init::{PositionPrior, guided, uniform};
use crate::filter::update::{Jitter, Observation, ParticleFilter, UpdateSettings};
use crate::filter::{ParamBounds, ParticleStore};
use crate::model::physics::sources_rate;
use crate::model::{Detector, Geometry, Source};
use crate::readings::Reading;

/// Counts reading `r` is expected to have from `det`'s background and `sources` (what the
/// checksum and the zero tally measure readings against).
fn expected_under(det: Detector, sources: &[Source], r: &Reading) -> f64 {
    let e = r.efficiency.unwrap_or(det.efficiency);
    r.dwell_s * (det.background_cps + sources_rate(e, sources, r.position()))
}

/// What the checksum reads of an engine besides its evidence (`Localizer::update_checksum`),
/// so that it can be worked out beside a live ingest (`deferred`).
#[derive(Debug, Clone, PartialEq)]
struct ChecksumInputs {
    detector: Detector,
    resolved: Vec<Source>,
    position_variance: f64,
    geometry: Geometry,
    /// Paper mode keeps the paper's checksum.
    paper: bool,
    model_error: f64,
    bg_thresh: Option<f64>,
    passes: usize,
}

/// The checksum, the `bg_thresh` it is compared with, and the zeros against the model.
#[derive(Debug, Clone, PartialEq)]
struct ChecksumStats {
    checksum: f64,
    bg_thresh: f64,
    zeros: ZeroCounts,
}

/// The checksum: counts per time step that background and resolved sources do not
/// explain, beyond counting noise, and the `bg_thresh` it is compared with.
///
/// Choice: the excess absolute residual `sum(|m - I| - sqrt(2 I / pi))` (E|m - I| of a
/// Poisson count is ~sqrt(2 I / pi)). A plain sum of residuals cancels over- against
/// under-prediction, and a joint maximum-likelihood fit drives it to ~0 even when it
/// has merged two sources into one; this one is ~0 only when the model fits. Default
/// `bg_thresh`: 4 standard deviations of it under a correct model, 4 * 0.6 sqrt(sum I).
///
/// Paper mode keeps the paper's checksum: the plain sum of residual counts `sum(m - I)`,
/// "negative or very small" when all sources are found. Its default `bg_thresh` is 2
/// standard deviations of that sum under a correct model with the model error of `c_k`:
/// `2 sqrt(sum I + (model_error * sum I_sources)^2)`. (Counting noise alone, 2 sqrt(sum I),
/// reran Alg. 1 on a single well-resolved source: 0.1 m of position error leaves a residual
/// sum of 100-250 counts a pass; measured 1.8 iterations for 1 source, the paper's 1.0.)
/// Outliers are left out of both.
fn checksum_of(evidence: &Evidence, c: &ChecksumInputs) -> ChecksumStats {
    let det = c.detector;
    // `variance`: each reading's counting noise, and what its position error adds
    // (`position_error`): a scatter the fit weighs for is no unexplained count.
    let (mut excess, mut signed, mut variance, mut from_sources) = (0.0, 0.0, 0.0, 0.0);
    for r in evidence.kept() {
        let i = expected_under(det, &c.resolved, &r);
        let v = if c.position_variance > 0.0 {
            let e = r.efficiency.unwrap_or(det.efficiency);
            let slope2 = position_error::squared_slope(e, c.geometry, &c.resolved, r.position());
            i + c.position_variance * slope2 * r.dwell_s * r.dwell_s
        } else {
            i
        };
        excess += (r.counts as f64 - i).abs() - (2.0 * v / std::f64::consts::PI).sqrt();
        signed += r.counts as f64 - i;
        variance += v;
        from_sources += i - r.dwell_s * det.background_cps;
    }
    let passes = c.passes.max(1) as f64;
    let (checksum, default_thresh) = if c.paper {
        let model = c.model_error * from_sources;
        (
            signed / passes,
            2.0 * (variance + model * model).sqrt() / passes,
        )
    } else {
        let noise_sd = (1.0 - 2.0 / std::f64::consts::PI).sqrt() * variance.sqrt() / passes;
        (excess / passes, 4.0 * noise_sd)
    };
    ChecksumStats {
        checksum,
        bg_thresh: c.bg_thresh.unwrap_or(default_thresh),
        zeros: dropouts::zero_counts(evidence, det, &c.resolved),
    }
}

/// Particles clustered at most (see `Localizer::clusters`).
pub const MAX_CLUSTERED: usize = 20_000;

/// `k` particles drawn systematically by weight (offset 1/2: no randomness, so the engine's
/// random stream is the same with or without it), each with weight total/k.
fn systematic_sample(store: &ParticleStore, k: usize) -> ParticleStore {
    let total = store.total_weight();
    let mut out = ParticleStore::new(store.dims());
    if total <= 0.0 || k == 0 {
        return out;
    }
    let step = total / k as f64;
    let (mut next, mut acc) = (step / 2.0, 0.0);
    let mut p = vec![0.0; store.dims()];
    for (i, &w) in store.weights().iter().enumerate() {
        acc += w;
        while acc > next && out.len() < k {
            store.params_into(i, &mut p);
            out.push(&p, step, store.ids()[i]);
            next += step;
        }
    }
    out
}

/// What the engine is set up with, once.
#[derive(Debug, Clone, PartialEq)]
pub struct EngineConfig {
    pub geometry: Geometry,
    /// Survey area (metres), one bound per position dimension.
    pub area_min: Vec<f64>,
    pub area_max: Vec<f64>,
    pub detector: Detector,
    pub params: Params,
    pub seed: u64,
    /// Guided initialization: particles (initial, re-injected, and fresh each iteration)
    /// are drawn from these positions; `None`: uniform over the area.
    pub prior: Option<std::sync::Arc<PositionPrior>>,
}

/// Counters and the checksum, for the console and reports.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct Stats {
    /// Time steps run, over all iterations.
    pub time_steps: usize,
    /// Outer-loop iteration, from 1.
    pub iteration: usize,
    /// Time steps completed in this iteration.
    pub steps_in_iteration: usize,
    /// Readings assimilated (re-filtered ones included) and distinct readings held.
    pub assimilated: usize,
    pub readings: usize,
    /// Residual counts per time step not explained by background and resolved sources.
    pub checksum: f64,
    /// The `bg_thresh` in force for that checksum.
    pub bg_thresh: f64,
    /// Estimates run.
    pub estimates: usize,
    /// Whether the last estimate resolved a source that was not resolved before.
    pub progressed: bool,
    /// Background rate in force (cps): the mission's until a refit has fitted one, and the
    /// fitted value's standard error.
    pub background_cps: f64,
    pub background_sd_cps: Option<f64>,
    /// Readings screened out as outliers at the last estimate.
    pub outliers: usize,
    /// Supported clusters the last refit left out (beyond its candidate limit).
    pub candidates_left_out: usize,
    /// The share of readings the last estimate's fit took as a channel dropping out, when
    /// it weighed their zeros (`dropouts`).
    pub dropout_share: Option<f64>,
    /// The position error (standard deviation per axis, metres) that the scatter of the
    /// readings about the last estimate's fit shows, when it stands clear of counting noise
    /// (`estimate::position_error`); the fit weighs the sites for it.
    pub position_error_m: Option<f64>,
    /// Readings of 0 counts in the evidence at the last checksum, against what the model
    /// and their neighbours expect (`zero_counts`; `warnings`: a channel that drops out).
    pub zeros: ZeroCounts,
}

/// Readings each side of one in time whose mean rate bounds its expected counts in
/// `ZeroCounts` (half a minute of a 5 s drive).
const ZERO_WINDOW: usize = 6;

/// The recent readings (outliers left out) that read 0 counts, and the Poisson expectation
/// of that number and its variance: a reading of `I` expected counts reads 0 with
/// probability `exp(-I)` (`dropouts::zero_odds` says which `I`).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct ZeroCounts {
    pub seen: usize,
    pub expected: f64,
    pub variance: f64,
}

/// The result of `solve`.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    pub resolved: Vec<Candidate>,
    pub candidates: Vec<Candidate>,
    pub stats: Stats,
}

/// Clone is the snapshot an estimate beside the ingest runs on (`deferred`).
#[derive(Clone)]
pub struct Localizer {
    config: EngineConfig,
    params: Params,
    rng: ChaCha8Rng,
    filter: ParticleFilter,
    /// Every distinct reading so far, in bounded memory: the evidence for `c_k`, the refit
    /// and the checksum, with the outlier screen's flags.
    evidence: Evidence,
    /// Time steps that read new evidence (the checksum is per such pass).
    passes: usize,
    /// The sources that explain counts (eq. 11): resolved ones and accepted edge sources.
    resolved: Vec<Source>,
    /// The resolved sources with the evaluation they were resolved with.
    resolved_records: Vec<Candidate>,
    candidates: Vec<Candidate>,
    stats: Stats,
    /// Filter parameters changed since the particles were built from the readings
    /// (`params::FILTER_KEYS`): the readings already taken were fused with the old values
    /// until `refilter_history`.
    stale_filter: std::collections::BTreeSet<String>,
    /// The next unused source number (`estimate::identity`).
    next_id: usize,
    /// The evidence around each candidate at the last estimate (`fits`).
    fits: Vec<CandidateFit>,
    /// Candidates of an estimate run beside a live ingest, shown until the next committed
    /// one (`deferred`).
    provisional: Option<deferred::Provisional>,
    /// Set in an estimate snapshot only (`deferred`): the points clustering takes, already
    /// sampled, and how many particles each stands for; the snapshot's filter is empty.
    cluster_points: Option<(ParticleStore, f64)>,
    /// The evidence count and the screen that set the outlier flags: an estimate on the
    /// same evidence with the same screen (the next outer-loop iteration's) keeps them.
    screened: Option<(usize, outliers::Screen)>,
    /// The refit's opinion on a paper or naive run's last estimate, once its outer loop
    /// has stopped (`second_opinion`).
    second_opinion: Option<second_opinion::SecondOpinion>,
}

impl Localizer {
    /// A new engine with uniform particles. `params` must have passed `Params::validate`.
    pub fn new(config: EngineConfig) -> Localizer {
        let params = config.params.clone();
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let filter = Self::fresh_filter(&config, &params, &mut rng);
        Localizer {
            params,
            rng,
            filter,
            evidence: Evidence::default(),
            passes: 0,
            resolved: Vec::new(),
            resolved_records: Vec::new(),
            candidates: Vec::new(),
            stale_filter: Default::default(),
            next_id: 1,
            fits: Vec::new(),
            provisional: None,
            cluster_points: None,
            screened: None,
            second_opinion: None,
            stats: Stats {
                iteration: 1,
                background_cps: config.detector.background_cps,
                ..Stats::default()
            },
            config,
        }
    }

    fn bounds(config: &EngineConfig, params: &Params) -> ParamBounds {
        ParamBounds {
            min: config.area_min.clone(),
            max: config.area_max.clone(),
            strength_min: params.strength_min_uci,
            strength_max: params.strength_max_uci,
        }
    }

    fn fresh_filter(
        config: &EngineConfig,
        params: &Params,
        rng: &mut ChaCha8Rng,
    ) -> ParticleFilter {
        let bounds = Self::bounds(config, params);
        let guided_store = config
            .prior
            .as_ref()
            .and_then(|prior| guided(params.particles, config.geometry, &bounds, prior, rng));
        let store = guided_store
            .unwrap_or_else(|| uniform(params.particles, config.geometry, &bounds, rng));
        ParticleFilter::new(store, config.geometry, bounds, params.fusion_range_m)
            .with_prior(config.prior.clone())
    }

    /// Start from particles drawn from a prior instead (guided initialization).
    pub fn with_particles(mut self, store: ParticleStore) -> Localizer {
        if store.dims() == self.config.geometry.param_dims() && !store.is_empty() {
            let bounds = Self::bounds(&self.config, &self.params);
            self.filter = ParticleFilter::new(
                store,
                self.config.geometry,
                bounds,
                self.params.fusion_range_m,
            );
        }
        self
    }

    pub fn params(&self) -> &Params {
        &self.params
    }

    pub fn stats(&self) -> &Stats {
        &self.stats
    }

    pub fn resolved(&self) -> &[Source] {
        &self.resolved
    }

    /// Resolved sources with their confidence and support.
    pub fn resolved_records(&self) -> &[Candidate] {
        &self.resolved_records
    }

    /// The candidates shown: a provisional estimate's while there is one (`deferred`),
    /// else the last committed estimate's.
    pub fn candidates(&self) -> &[Candidate] {
        self.provisional
            .as_ref()
            .map_or(&self.candidates, |p| &p.candidates)
    }

    pub fn particles(&self) -> &ParticleStore {
        self.filter.store()
    }

    pub fn config(&self) -> &EngineConfig {
        &self.config
    }

    /// Change parameters. Returns the reason when they are invalid (nothing changes then).
    /// A new particle count or strength window takes effect at the next restart.
    pub fn set_params(&mut self, params: Params) -> Result<(), String> {
        params.validate_for_span(params::span_of(
            &self.config.area_min,
            &self.config.area_max,
        ))?;
        self.filter.fit_index_to(params.fusion_range_m);
        if !self.evidence.is_empty() {
            self.stale_filter.extend(
                params::changed_keys(&self.params, &params)
                    .into_iter()
                    .filter(|k| params::FILTER_KEYS.contains(&k.as_str())),
            );
        }
        self.params = params;
        Ok(())
    }

    /// The evidence around each candidate at the last estimate.
    pub fn fits(&self) -> &[CandidateFit] {
        self.provisional.as_ref().map_or(&self.fits, |p| &p.fits)
    }

    /// Filter parameters changed since the particles were built from the readings taken:
    /// they apply to the whole survey only after `refilter_history`.
    pub fn stale_filter_keys(&self) -> impl Iterator<Item = &str> {
        self.stale_filter.iter().map(String::as_str)
    }

    /// The detector with the background in force.
    pub fn detector(&self) -> Detector {
        self.detector_with(self.stats.background_cps)
    }

    /// The mission's detector with a background of `background_cps` (a fit's).
    fn detector_with(&self, background_cps: f64) -> Detector {
        Detector {
            background_cps,
            ..self.config.detector
        }
    }

    /// The position error's variance per axis the fit weighs sites for (m^2): the larger of
    /// what the readings showed (`Stats::position_error_m`) and the mission's
    /// `estimate.position_error_m`; 0 when neither.
    fn position_variance(&self) -> f64 {
        let read = self.stats.position_error_m.map(|sd| sd.powi(2));
        self.position_variance_with(read)
    }

    /// The position error's variance (m^2 per axis) to weigh for with `read` read: the
    /// larger of it and the mission's `estimate.position_error_m`; 0 when neither.
    fn position_variance_with(&self, read: Option<f64>) -> f64 {
        read.unwrap_or(0.0)
            .max(self.params.position_error_m.powi(2))
    }

    /// The position error's variance (m^2 per axis) the sites' scatter about a refit's
    /// `labeling` shows, when it stands out (`position_error::fitted_variance`).
    fn position_variance_read(&self, sites: &[Site], labeling: &Labeling) -> Option<f64> {
        position_error::fitted_variance(
            sites,
            self.detector_with(labeling.background_cps),
            self.config.geometry,
            &labeling.model,
        )
    }

    /// Readings screened out as outliers at the last estimate.
    pub fn outlier_readings(&self) -> impl Iterator<Item = &Reading> {
        self.evidence.outliers()
    }

    /// The evidence as readings: folded sites (one pooled reading each), then the recent
    /// readings, outliers left out.
    pub fn evidence_readings(&self) -> impl Iterator<Item = std::borrow::Cow<'_, Reading>> {
        self.evidence.kept()
    }

    /// The latest readings as read, in order (`evidence::RECENT_READINGS` at most).
    pub fn recent_readings(&self) -> &[Reading] {
        self.evidence.recent()
    }

    /// How the evidence is held, when it is not every reading as read.
    pub fn evidence_note(&self) -> Option<String> {
        self.evidence.note()
    }

    fn observation(&self, r: &Reading) -> Observation {
        let efficiency = r.efficiency.unwrap_or(self.config.detector.efficiency);
        let resolved = sources_rate(efficiency, &self.resolved, r.position());
        Observation {
            position: r.position(),
            counts: r.counts as f64,
            dwell_s: r.dwell_s,
            efficiency,
            known_rate_cps: self.stats.background_cps + resolved,
        }
    }

    fn assimilate(&mut self, r: &Reading) -> usize {
        let obs = self.observation(r);
        let p = &self.params;
        let settings = UpdateSettings {
            fusion_range_m: p.fusion_range_m,
            jitter: Jitter {
                position_m: p.jitter_m,
                strength_rel: p.jitter_strength_rel,
            },
            model_error: p.filter_model_error,
            resample_below_ess: p.resample_below_ess,
        };
        self.stats.assimilated += 1;
        self.filter.assimilate(&obs, &settings, &mut self.rng)
    }

    /// A new reading: keep it as evidence and assimilate it. Returns how many particles it
    /// reweighted (0: it was out of range of all of them).
    pub fn observe(&mut self, r: &Reading) -> usize {
        let screen = self.outlier_screen();
        self.evidence
            .push(r.clone(), self.config.detector, |rs| screen.flags(rs));
        self.stats.readings = self.evidence.len();
        self.assimilate(r)
    }

    /// Assimilate a reading that is already evidence (a one-pass file reused as another time
    /// step, or a re-filter from history).
    pub fn refilter(&mut self, r: &Reading) -> usize {
        self.assimilate(r)
    }

    /// The current time step is over. `new_pass`: its readings were new evidence. The next
    /// time step starts with random re-injection.
    pub fn end_time_step(&mut self, new_pass: bool) {
        self.stats.time_steps += 1;
        self.stats.steps_in_iteration += 1;
        if new_pass {
            self.passes += 1;
        }
        self.update_checksum();
        // Weights multiplied by likelihoods shrink every reading: renormalise once per step.
        self.filter.normalize();
        let fraction = self.params.reinject_fraction;
        self.filter.reinject(fraction, &mut self.rng);
    }

    /// Whether enough time steps ran in this iteration for an estimate.
    pub fn estimate_due(&self) -> bool {
        self.stats.steps_in_iteration >= self.params.steps_per_estimate
    }

    /// The evidence pooled by position, outliers left out.
    fn sites(&self) -> Vec<Site> {
        let refs: Vec<&Reading> = self.evidence.kept_recent().collect();
        self.sites_of(&refs)
    }

    /// The folded evidence and `recent` (the recent readings to take), pooled by position.
    fn sites_of(&self, recent: &[&Reading]) -> Vec<Site> {
        pool_onto(
            self.evidence.folded_sites().cloned().collect(),
            recent,
            self.config.detector,
        )
    }

    /// The outlier screen as the parameters set it.
    fn outlier_screen(&self) -> outliers::Screen {
        outliers::Screen {
            enabled: self.params.outlier_screen,
            detector: self.detector(),
            geometry: self.config.geometry,
            radius_m: self.params.fusion_range_m,
        }
    }

    /// Screen the evidence for readings that no source configuration explains.
    fn screen_outliers(&mut self) {
        let key = (self.evidence.len(), self.outlier_screen());
        if self.screened == Some(key) {
            return;
        }
        let flags = key.1.flags(self.evidence.recent());
        self.set_screened(key, flags);
    }

    /// The screen's `flags` on the recent readings, for the evidence and screen of `key`.
    fn set_screened(&mut self, key: (usize, outliers::Screen), flags: Vec<bool>) {
        self.evidence.set_outliers(flags);
        self.screened = Some(key);
        self.stats.outliers = self.evidence.outlier_count();
    }

    /// The checksum and what it is compared with, and the zeros, for the evidence and
    /// model as they are (`checksum_of` says which checksum).
    fn set_checksum(&mut self, stats: ChecksumStats) {
        self.stats.checksum = stats.checksum;
        self.stats.bg_thresh = stats.bg_thresh;
        self.stats.zeros = stats.zeros;
    }

    fn update_checksum(&mut self) {
        self.set_checksum(checksum_of(&self.evidence, &self.checksum_inputs()));
    }

    /// What `update_checksum` reads of the engine besides its evidence.
    fn checksum_inputs(&self) -> ChecksumInputs {
        self.checksum_inputs_after(self)
    }

    /// The same once `done`'s estimate is adopted (`deferred`): its sources, background and
    /// position error.
    fn checksum_inputs_after(&self, done: &Localizer) -> ChecksumInputs {
        let read = done.stats.position_error_m.map(|sd| sd.powi(2));
        ChecksumInputs {
            detector: self.detector_with(done.stats.background_cps),
            resolved: done.resolved.clone(),
            position_variance: self.position_variance_with(read),
            geometry: self.config.geometry,
            paper: self.params.method == Method::Paper,
            model_error: self.params.model_error,
            bg_thresh: self.params.bg_thresh,
            passes: self.passes,
        }
    }

    /// What clustering takes, and how many particles each point stands for. Above a
    /// method's size limit, a systematic sample by weight: the particles are already a
    /// sample of the posterior, and the cost grows with the points (mean shift: measured at
    /// 1e5 particles, estimates held a live stream to ~600 readings/s; hierarchical: O(n^2)
    /// memory). Particle IDs need every particle, and cost O(n).
    fn points_to_cluster(&self) -> (std::borrow::Cow<'_, ParticleStore>, f64) {
        use std::borrow::Cow;
        if let Some((points, scale)) = &self.cluster_points {
            return (Cow::Borrowed(points), *scale);
        }
        let store = self.filter.store();
        let limit = match self.params.clustering {
            Clustering::MeanShift => MAX_CLUSTERED,
            Clustering::Hierarchical => MAX_HIERARCHICAL,
            Clustering::ParticleId => usize::MAX,
        };
        if store.len() > limit {
            let scale = store.len() as f64 / limit as f64;
            (Cow::Owned(systematic_sample(store, limit)), scale)
        } else {
            (Cow::Borrowed(store), 1.0)
        }
    }

    /// Cluster the particles into candidates (mean shift over position and strength).
    /// Supports are scaled back to particle counts.
    pub fn clusters(&self) -> Vec<Cluster> {
        let geometry = self.config.geometry;
        let mut bandwidth = vec![self.params.bandwidth_m; geometry.position_dims()];
        bandwidth.push(self.params.bandwidth_uci);
        let (points, scale) = self.points_to_cluster();
        let source: &ParticleStore = &points;
        let columns: Vec<&[f64]> = (0..source.dims()).map(|d| source.column(d)).collect();
        let weights = source.weights();
        let (centers, support) = match self.params.clustering {
            Clustering::MeanShift => {
                let ms = MeanShiftParams {
                    bandwidth,
                    seeding: Seeding::Bins { min_bin_freq: 1 },
                    max_iter: 300,
                    cluster_all: false,
                };
                let Ok(result) = mean_shift(&columns, weights, &ms) else {
                    return Vec::new();
                };
                let support = result.support(weights);
                (result.centers, support)
            }
            Clustering::Hierarchical => {
                let g = hierarchical(&columns, weights, &bandwidth, HIERARCHICAL_CUT);
                let support = g.support(weights);
                (g.centers, support)
            }
            Clustering::ParticleId => {
                let g = particle_id(&columns, weights, source.ids());
                let support = g.support(weights);
                (g.centers, support)
            }
        };
        let strength = geometry.strength_index();
        centers
            .iter()
            .zip(support)
            .map(|(c, (n, w))| Cluster {
                source: Source {
                    position: c[..strength].to_vec(),
                    strength_uci: c[strength],
                    extent: None,
                    dipole: None,
                },
                support: (n as f64 * scale).round() as usize,
                weight: w,
            })
            .collect()
    }

    fn label_params(&self) -> LabelParams {
        let p = &self.params;
        // The refit may place a source up to one fusion range outside the area, so that a
        // source beyond the edge is fitted where it is (and flagged), rather than pinned to
        // the edge with ghosts beside it to make up the difference.
        let mut refit_bounds = Self::bounds(&self.config, p);
        for d in 0..refit_bounds.min.len() {
            refit_bounds.min[d] -= p.fusion_range_m;
            refit_bounds.max[d] += p.fusion_range_m;
        }
        LabelParams {
            method: p.method,
            source_thresh_uci: p.source_thresh_uci,
            confidence_thresh: p.confidence_thresh,
            min_support: p.min_support(),
            confidence: ConfidenceParams {
                k: p.k,
                weights: p.confidence_weights.clone(),
                model_error: p.model_error,
            },
            refit: RefitParams {
                geometry: self.config.geometry,
                bounds: refit_bounds,
                max_iter: 60,
                min_gain: p.min_gain,
                merge_radius_m: p.merge_radius_m(),
                interaction_radius_m: 2.0 * p.fusion_range_m,
                fit_background: p.fit_background,
                background_prior: Some((
                    self.config.detector.background_cps,
                    0.5 * self.config.detector.background_cps + 0.5,
                )),
            },
            area_min: self.config.area_min.clone(),
            area_max: self.config.area_max.clone(),
            edge_m: p.edge_margin_m(),
            lines: p.source_models.contains(&params::SourceModel::Line),
            dipoles: p.source_models.contains(&params::SourceModel::Dipole),
        }
    }

    /// Source estimation and labeling on the current particles (Alg. 1, lines 1-6): updates
    /// the candidates and the resolved sources, and the checksum. What it sets,
    /// `adopt_estimate` (`deferred`) must carry over from a snapshot too.
    pub fn estimate(&mut self) -> &[Candidate] {
        self.screen_outliers();
        let clusters = self.clusters();
        let mut sites = self.sites();
        let (detector, label_params) = (self.detector(), self.label_params());
        let label_sites =
            |sites: &[Site]| label(&clusters, &self.resolved, sites, detector, &label_params);
        let mut labeling = label_sites(&sites);
        // A channel that drops out: its zeros weighed by the model just fitted, and the fit
        // again (`dropouts`). One EM step: a second moved the fitted background and the
        // sources by 1e-9 (measured on 8 stuck channels), and later estimates step again.
        let fitted = self.detector_with(labeling.background_cps);
        let dropouts = self.weighing_dropouts(fitted, &labeling.model);
        if let Some((weighed, _)) = &dropouts {
            let refs: Vec<&Reading> = weighed.iter().map(|r| r.as_ref()).collect();
            sites = self.sites_of(&refs);
            labeling = label_sites(&sites);
        }
        self.stats.dropout_share = dropouts.map(|(_, share)| share);
        // Positions read with error (`position_error`): each site weighed by its share of
        // counting noise, and the fit again. The error is read only about the refit's joint
        // model: a paper or naive model that lacks a source or holds one off misfits, and
        // that reads as an error too (Table I, 3 sources, exact positions: the paper rows'
        // outer loop stopped at 1.37 iterations where it needed 1.94).
        let fitted = self.detector_with(labeling.background_cps);
        let geometry = self.config.geometry;
        self.stats.position_error_m = (self.params.method == Method::Refit)
            .then(|| self.position_variance_read(&sites, &labeling))
            .flatten()
            .map(f64::sqrt);
        let variance = self.position_variance();
        if variance > 0.0 {
            labeling = position_error::relabel_weighed(
                &sites,
                fitted,
                geometry,
                variance,
                labeling,
                label_sites,
            );
        }
        let (mut candidates, resolved) = (labeling.candidates, labeling.model);
        // Numbers carry over between estimates (`Params::same_source_radius_m`).
        // A source resolved earlier and kept as known (paper mode) keeps its number to itself.
        let kept: Vec<usize> = self
            .resolved_records
            .iter()
            .filter(|r| resolved.contains(&r.source))
            .filter(|r| {
                !candidates
                    .iter()
                    .any(|c| c.status == Status::Resolved && c.source == r.source)
            })
            .map(|r| r.id)
            .collect();
        let previous: Vec<Candidate> = self
            .candidates
            .iter()
            .filter(|c| !kept.contains(&c.id))
            .cloned()
            .collect();
        crate::estimate::identity::carry_ids(
            &mut candidates,
            &previous,
            self.params.same_source_radius_m(),
            &mut self.next_id,
        );
        self.stats.background_cps = labeling.background_cps;
        self.stats.background_sd_cps = labeling.background_sd_cps;
        self.stats.candidates_left_out = labeling.left_out;
        // A source resolved in an earlier round (paper mode) keeps the record it had then.
        self.resolved_records = resolved
            .iter()
            .filter_map(|s| {
                let same = |c: &&Candidate| c.status == Status::Resolved && &c.source == s;
                candidates
                    .iter()
                    .find(same)
                    .or_else(|| self.resolved_records.iter().find(same))
                    .cloned()
            })
            .collect();
        let radius = self.params.new_source_radius_m();
        self.stats.progressed = resolved
            .iter()
            .any(|s| self.resolved.iter().all(|o| o.distance(s) >= radius));
        self.candidates = candidates;
        self.resolved = resolved;
        self.stats.estimates += 1;
        self.update_checksum();
        self.second_opinion = self.second_opinion_on(&clusters, &sites);
        self.fits = self.candidate_fits();
        self.provisional = None;
        &self.candidates
    }

    /// Whether Alg. 1 reruns: the checksum is still over `bg_thresh` (and the method has an
    /// outer loop). Also rerunning when the last iteration resolved nothing new is
    /// deliberate: a rerun draws fresh particles, and for the paper's method those re-rolls
    /// find sources (measured: stopping without progress cut its recall on 3 sources from
    /// 0.89 to 0.70).
    ///
    /// The one place Alg. 1's outer-loop rule is written: replays and live feeds both ask
    /// it, and the naive method (no outer loop) answers no here, not in each caller.
    pub fn needs_another_iteration(&self) -> bool {
        self.params.method != Method::Naive
            && self.stats.checksum > self.stats.bg_thresh
            && self.stats.iteration < self.params.max_iterations
    }

    /// Begin the next outer-loop iteration: fresh particles, resolved sources kept.
    pub fn next_iteration(&mut self) {
        self.filter = Self::fresh_filter(&self.config, &self.params, &mut self.rng);
        self.second_opinion = None;
        self.stats.iteration += 1;
        self.stats.steps_in_iteration = 0;
    }

    /// Rebuild the particle set from every reading so far with the current parameters
    /// (the console's `R`): fresh particles, then each pass of the evidence once.
    pub fn refilter_history(&mut self) {
        self.stale_filter.clear();
        self.filter = Self::fresh_filter(&self.config, &self.params, &mut self.rng);
        let evidence = std::mem::take(&mut self.evidence);
        // Folded sites first, each once (their readings' passes are gone), then the recent
        // readings pass by pass.
        for r in evidence.folded_readings() {
            self.assimilate(&r);
        }
        let recent = evidence.recent();
        let mut pass = recent.first().and_then(|r| r.pass);
        for r in recent {
            if r.pass != pass {
                self.filter
                    .reinject(self.params.reinject_fraction, &mut self.rng);
                pass = r.pass;
            }
            self.assimilate(r);
        }
        self.evidence = evidence;
    }

    /// Run the whole algorithm on a recorded survey (see `replay::Replay`).
    pub fn solve(&mut self, passes: &[Vec<Reading>]) -> Outcome {
        let mut replay = replay::Replay::new(passes.to_vec());
        while replay.advance(self) != replay::Progress::Finished {}
        self.outcome()
    }

    /// The resolved sources, candidates and counters as they stand.
    pub fn outcome(&self) -> Outcome {
        Outcome {
            resolved: self.resolved_records.clone(),
            candidates: self.candidates.clone(),
            stats: self.stats.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::scene::{Protocol, scene, trial_params};
    use crate::readings::group_into_passes;

    /// A Table I scene's engine, its passes and its truth.
    pub(super) fn engine(
        sources: usize,
        steps: usize,
        method: Method,
        seed: u64,
    ) -> (Localizer, Vec<Vec<Reading>>, Vec<Source>) {
        let p = Protocol::table1();
        let (truth, readings) = scene(&p, sources, steps, seed).unwrap();
        let params = trial_params(&p, &readings, steps, method);
        let config = EngineConfig {
            geometry: Geometry::Ground,
            area_min: vec![0.0, 0.0],
            area_max: vec![20.0, 20.0],
            detector: p.detector(),
            params,
            seed,
            prior: None,
        };
        (Localizer::new(config), group_into_passes(readings), truth)
    }

    /// F1 of an outcome's resolved sources against `truth` (matched within 1 m).
    fn f1_of(o: &Outcome, truth: &[Source]) -> f64 {
        let found: Vec<Source> = o.resolved.iter().map(|c| c.source.clone()).collect();
        crate::score::score(&found, truth, 1.0).f1
    }

    /// `passes` with each reading's x and y said off by a normal of `sd` metres (its counts
    /// still from where it was): positions read with error.
    pub(super) fn positions_off(
        passes: Vec<Vec<Reading>>,
        sd: f64,
        seed: u64,
    ) -> Vec<Vec<Reading>> {
        use rand_distr::{Distribution, Normal};
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let off = Normal::new(0.0, sd).expect("a valid sd");
        let mut move_off = |mut r: Reading| {
            r.x += off.sample(&mut rng);
            r.y += off.sample(&mut rng);
            r
        };
        passes
            .into_iter()
            .map(|pass| pass.into_iter().map(&mut move_off).collect())
            .collect()
    }

    #[test]
    fn source_numbers_start_at_one_stay_unique_and_carry_over_between_estimates() {
        for method in [Method::Refit, Method::Paper] {
            let (mut engine, passes, _) = engine(3, 4, method, 11);
            let mut replay = replay::Replay::new(passes);
            let mut earlier: Vec<Candidate> = Vec::new();
            let mut estimates = 0;
            loop {
                match replay.advance(&mut engine) {
                    replay::Progress::Finished => break,
                    // Between scheduled estimates the operator relabels (`r`).
                    step @ (replay::Progress::Estimated { .. } | replay::Progress::StepEnded) => {
                        if step == replay::Progress::StepEnded {
                            engine.estimate();
                        }
                        estimates += 1;
                        let now = engine.candidates().to_vec();
                        let mut ids: Vec<usize> = now.iter().map(|c| c.id).collect();
                        ids.sort_unstable();
                        ids.dedup();
                        assert_eq!(ids.len(), now.len(), "numbers are unique");
                        assert!(ids.first().is_none_or(|&i| i >= 1));
                        // A number seen before belongs to a source near where it was.
                        for c in &now {
                            if let Some(e) = earlier.iter().find(|e| e.id == c.id) {
                                assert!(
                                    c.source.distance(&e.source) <= engine.params().bandwidth_m,
                                    "#{} jumped from {:?} to {:?}",
                                    c.id,
                                    e.source.position,
                                    c.source.position
                                );
                            }
                        }
                        earlier = now;
                    }
                    _ => {}
                }
            }
            assert!(estimates >= 2, "{method:?}: {estimates} estimates");
            let resolved = engine.resolved_records();
            assert!(resolved.iter().all(|r| r.id >= 1));
        }
    }

    #[test]
    fn positions_off_by_0_3_m_are_weighed_for_and_each_source_is_resolved_once() {
        // Table I scenes, positions said off by a normal of 0.3 m. Both seeds fall short of
        // F1 1 with the sites unweighed (0.29 and 0.40 when written) or the checksum not
        // widened for the error (0.75 and 0.86: the outer loop keeps going, and its fresh
        // particles bring ghosts).
        for seed in [22, 29] {
            let (mut e, passes, truth) = engine(3, 4, Method::Refit, seed);
            let o = e.solve(&positions_off(passes, 0.3, seed + 100));
            assert_eq!(f1_of(&o, &truth), 1.0, "seed {seed}: {:?}", o.resolved);
            assert!(e.stats().position_error_m.is_some(), "seed {seed}");
            assert!(
                e.stats().checksum <= e.stats().bg_thresh,
                "seed {seed}: the scatter weighed for is explained: {:?}",
                e.stats()
            );
        }
    }

    #[test]
    fn a_position_error_the_mission_states_is_weighed_for_where_the_scatter_reads_none() {
        // Seed 24 at 0.2 m: the scatter, taken up by a ghost, reads no error (F1 0.67);
        // stated, the fit weighs for it and the ghost goes.
        let (e, passes, truth) = engine(3, 4, Method::Refit, 24);
        let passes = positions_off(passes, 0.2, 124);
        let f1 = |mut e: Localizer| f1_of(&e.solve(&passes), &truth);
        let mut stated = e.clone();
        let mut params = stated.params().clone();
        params.position_error_m = 0.2;
        stated.set_params(params).expect("a valid error");
        assert!(f1(e) < 1.0, "read alone");
        assert_eq!(f1(stated), 1.0, "stated");
    }

    #[test]
    fn a_survey_longer_than_the_recent_window_is_folded_and_finds_the_same_sources() {
        let (mut whole, passes, truth) = engine(3, 6, Method::Refit, 21);
        let (mut folded, _, _) = engine(3, 6, Method::Refit, 21);
        // 100 readings a pass: everything but the last pass and a half gets folded.
        folded.evidence = Evidence::with_limits(150, 10_000);
        let a = whole.solve(&passes);
        let b = folded.solve(&passes);
        assert!(folded.evidence.folded_sites().count() > 0);
        assert_eq!(b.stats.readings, a.stats.readings);
        for o in [&a, &b] {
            assert_eq!(f1_of(o, &truth), 1.0, "{:?}", o.resolved);
        }
        assert!(folded.warnings().iter().any(|w| w.contains("folded into")));
        assert!(!whole.warnings().iter().any(|w| w.contains("folded into")));
        // A re-filter from the folded history still holds the sources.
        folded.refilter_history();
        folded.estimate();
        let again: Vec<Source> = folded
            .candidates()
            .iter()
            .map(|c| c.source.clone())
            .collect();
        assert_eq!(crate::score::score(&again, &truth, 1.0).recall, 1.0);
    }

    #[test]
    fn the_same_seed_gives_identical_outcomes_and_another_seed_differs() {
        let (mut a, passes, _) = engine(3, 4, Method::Refit, 11);
        let (mut b, _, _) = engine(3, 4, Method::Refit, 11);
        assert_eq!(a.solve(&passes), b.solve(&passes));
        assert_eq!(a.particles(), b.particles());
        let (mut c, _, _) = engine(3, 4, Method::Refit, 11);
        c.rng = ChaCha8Rng::seed_from_u64(12);
        c.solve(&passes);
        assert_ne!(a.particles(), c.particles());
    }

    #[test]
    fn resolving_the_sources_brings_the_checksum_under_bg_thresh() {
        let (mut e, passes, truth) = engine(2, 3, Method::Refit, 4);
        for pass in &passes {
            for r in pass {
                e.observe(r);
            }
            e.end_time_step(true);
        }
        // Nothing resolved yet: all source counts are residual.
        assert!(
            e.needs_another_iteration(),
            "checksum {} bg {}",
            e.stats().checksum,
            e.stats().bg_thresh
        );
        e.estimate();
        assert_eq!(e.resolved().len(), truth.len());
        assert!(
            !e.needs_another_iteration(),
            "checksum {} bg {}",
            e.stats().checksum,
            e.stats().bg_thresh
        );
        assert_eq!(e.stats().readings, 300);
    }

    #[test]
    fn resolved_sources_add_to_the_expected_intensity_of_later_readings() {
        let (mut e, passes, _) = engine(1, 3, Method::Paper, 2);
        let r = passes[0][0].clone();
        let before = e.observation(&r).known_rate_cps;
        e.solve(&passes);
        assert!(!e.resolved().is_empty());
        let after = e.observation(&r).known_rate_cps;
        let expected = sources_rate(1e-3, e.resolved(), r.position());
        assert!((after - before - expected).abs() < 1e-9 && expected > 0.0);
    }

    #[test]
    fn naive_runs_one_iteration_and_does_not_feed_back() {
        let (mut e, passes, _) = engine(4, 4, Method::Naive, 3);
        let outcome = e.solve(&passes);
        assert_eq!(outcome.stats.iteration, 1);
        assert_eq!(outcome.stats.time_steps, 4);
        assert!(!e.needs_another_iteration());
    }

    #[test]
    fn a_one_pass_file_is_reused_for_every_time_step_but_counted_once() {
        let (mut e, passes, _) = engine(1, 1, Method::Refit, 5);
        let outcome = e.solve(&passes);
        assert_eq!(outcome.stats.time_steps % e.params().steps_per_estimate, 0);
        assert_eq!(outcome.stats.readings, 100);
        assert_eq!(outcome.stats.assimilated, 100 * outcome.stats.time_steps);
    }

    #[test]
    fn refiltering_from_history_reads_every_reading_once_more() {
        let (mut e, passes, _) = engine(1, 2, Method::Refit, 6);
        e.solve(&passes);
        let before = e.stats().assimilated;
        e.refilter_history();
        assert_eq!(e.stats().assimilated, before + 200);
    }

    /// A survey of `passes` lawnmower passes over the Table I square where source `late`
    /// is present only from pass `from` on (the paper's reason for re-injection).
    fn appearing_source(passes: usize, from: usize, seed: u64) -> Vec<Vec<Reading>> {
        use crate::sim::{Pattern, Survey, simulate};
        let p = Protocol::table1();
        let early = [Source::ground(5.0, 5.0, 60.0)];
        let late = [
            Source::ground(5.0, 5.0, 60.0),
            Source::ground(15.0, 14.0, 50.0),
        ];
        let survey = |n| Survey {
            pattern: Pattern::Lawnmower,
            area_min: [0.0, 0.0],
            area_max: [20.0, 20.0],
            spacing_m: 2.0,
            passes: n,
            height_m: 1.0,
            heights_m: Vec::new(),
            dwell_s: 1.0,
            detector: p.detector(),
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = group_into_passes(simulate(&survey(from), &early, &mut rng));
        out.extend(group_into_passes(simulate(
            &survey(passes - from),
            &late,
            &mut rng,
        )));
        out
    }

    #[test]
    fn reinjection_lets_the_filter_find_a_source_that_appears_late() {
        // The filter alone (no estimate): a source that appears after three background
        // passes needs fresh particles in its region, where the old ones have collapsed onto
        // background-level strengths and climb back only by jitter. Measured: the relative
        // strength error of the best-supported cluster within 1 m of it (1 when none), median
        // over seeds 1-9: 0.14 with re-injection, 1.0 (no cluster) without.
        let late = Source::ground(15.0, 14.0, 50.0);
        let strength_error = |reinject: f64, seed: u64| {
            let passes = appearing_source(6, 3, seed);
            let all: Vec<Reading> = passes.iter().flatten().cloned().collect();
            let mut params = trial_params(&Protocol::table1(), &all, 6, Method::Paper);
            params.reinject_fraction = reinject;
            let mut e = Localizer::new(EngineConfig {
                geometry: Geometry::Ground,
                area_min: vec![0.0, 0.0],
                area_max: vec![20.0, 20.0],
                detector: Protocol::table1().detector(),
                params,
                seed,
                prior: None,
            });
            for pass in &passes {
                for r in pass {
                    e.observe(r);
                }
                e.end_time_step(true);
            }
            e.clusters()
                .iter()
                .filter(|c| c.source.distance(&late) < 1.0)
                .max_by_key(|c| c.support)
                .map_or(1.0, |c| (c.source.strength_uci / 50.0 - 1.0).abs())
        };
        // The median over seeds: one seed in ten ends with a stray cluster that is no
        // better than none, and a mean would be that seed's.
        let median = |reinject| {
            let mut errors: Vec<f64> = (1..=9).map(|s| strength_error(reinject, s)).collect();
            errors.sort_by(f64::total_cmp);
            errors[errors.len() / 2]
        };
        let (with, without) = (median(0.05), median(0.0));
        assert!(with < 0.2, "strength error {with:.3} with re-injection");
        assert!(
            without > 0.4,
            "strength error {without:.3} without: the test is not sensitive"
        );
    }

    #[test]
    fn clustering_follows_the_particle_weights() {
        // Two tight clouds 0.6 m apart (within one bandwidth: one mode); the one at x = 10
        // carries 9 times the weight of the one at x = 10.6, so the mode sits near 10.
        let mut store = ParticleStore::new(3);
        for i in 0..400 {
            let dy = (i % 20) as f64 * 0.005;
            let (x, w) = if i < 200 { (10.0, 9.0) } else { (10.6, 1.0) };
            store.push(&[x, 10.0 + dy, 50.0], w, i as u32);
        }
        let (e, _, _) = engine(1, 2, Method::Refit, 1);
        let e = e.with_particles(store);
        let clusters = e.clusters();
        assert_eq!(clusters.len(), 1, "{clusters:?}");
        assert!(
            (clusters[0].source.x() - 10.06).abs() < 0.05,
            "weighted mode at x = {} (unweighted would be 10.3)",
            clusters[0].source.x()
        );
    }

    #[test]
    fn outlier_flags_follow_the_evidence_and_the_screen_across_estimates() {
        let (mut e, passes, _) = engine(2, 2, Method::Refit, 14);
        let mut readings: Vec<Reading> = passes.into_iter().flatten().collect();
        readings[37].counts = 30_000;
        for r in &readings {
            e.observe(r);
        }
        e.estimate();
        assert_eq!(e.stats().outliers, 1);
        // The same evidence again: still flagged.
        e.estimate();
        assert_eq!(e.stats().outliers, 1);
        // A second spike is a new reading: the screen runs again and finds both.
        let mut spike = readings[52].clone();
        spike.counts = 40_000;
        e.observe(&spike);
        e.estimate();
        assert_eq!(e.stats().outliers, 2);
        // The screen switched off on the same evidence: nothing is left out.
        let mut off = e.params().clone();
        off.outlier_screen = false;
        e.set_params(off).unwrap();
        e.estimate();
        assert_eq!(e.stats().outliers, 0);
    }

    #[test]
    fn invalid_parameters_are_refused_and_change_nothing() {
        let (mut e, _, _) = engine(1, 2, Method::Refit, 6);
        let good = e.params().clone();
        let mut bad = good.clone();
        bad.bandwidth_m = 0.0;
        assert!(e.set_params(bad).unwrap_err().contains("bandwidth_m"));
        assert_eq!(e.params(), &good);
        let mut wider = good.clone();
        wider.fusion_range_m = 5.0;
        assert!(e.set_params(wider).is_ok());
        assert_eq!(e.params().fusion_range_m, 5.0);
    }
}
