//! Zeros from a channel that drops out, and what they do to the fit.
//!
//! A stuck channel reads 0 now and then wherever it is. Next to a source its zeros
//! contradict their neighbours and the outlier screen takes them out; between sources a 0
//! is as likely as background allows, so those stay in, and with them the fit sees the
//! background and the sources' tails a dropout's share too low (measured on 26
//! `make_scenes.py` stuck channels: the fitted background a median 0.32 cps against 2.0,
//! and warnings to set the mission's background to 0; with this, 2.02).
//!
//! Choice: a zero-inflated Poisson, fitted by EM. Each reading drops out
//! with probability `pi`; a 0 is then a genuine count with probability
//! `r = (1 - pi) p0 / (pi + (1 - pi) p0)`, `p0` its Poisson odds of a 0. The EM step of the
//! Poisson fit gives a 0 the weight `r`, and since a 0 adds no counts that is its dwell
//! times `r`: the sites take that dwell, the fit is unchanged. `p0` comes from the model
//! just fitted, and the estimate fits again on the weighed sites (`Localizer::estimate`).
//! Only when the zeros, the screen's among them, are far over Poisson's share under the
//! fitted model (`ZeroCounts::beyond_poisson`): elsewhere nothing changes.

use std::borrow::Cow;

use super::evidence::Evidence;
use super::{Localizer, ZERO_WINDOW, ZeroCounts, expected_under};
use crate::model::{Detector, Source};
use crate::readings::Reading;

/// Readings of 0 counts beyond the model's expectation that are taken as a channel
/// dropping out: at least this many more, this many standard deviations over it, and this
/// share over it (a model slightly off, or a background that varies over a site, leaves a
/// few more zeros than Poisson with one rate; a stuck channel many more).
const MIN_EXCESS_ZEROS: f64 = 10.0;
const EXCESS_ZEROS_SD: f64 = 5.0;
const EXCESS_ZEROS_RATIO: f64 = 1.5;

impl ZeroCounts {
    /// Whether there are far more zeros than Poisson gives: a channel dropping out.
    pub fn beyond_poisson(&self) -> bool {
        let excess = self.seen as f64 - self.expected;
        excess >= MIN_EXCESS_ZEROS
            && excess > EXCESS_ZEROS_SD * self.variance.sqrt()
            && self.seen as f64 > EXCESS_ZEROS_RATIO * self.expected
    }
}

/// A genuine 0's share of the zeros at odds `p0` when a share `dropout` of the readings
/// drops out (Bayes).
fn genuine_share(p0: f64, dropout: f64) -> f64 {
    let genuine = (1.0 - dropout) * p0;
    let all = dropout + genuine;
    if all > 0.0 { genuine / all } else { 1.0 }
}

/// The share of readings that drop out, by moments: `zeros = pi n + (1 - pi) sum p0` over
/// `n` readings, `zeros_taken_out` of them the screen's (their odds of a 0 are next to
/// none, or it would have kept them).
fn dropout_share(kept: ZeroCounts, kept_readings: usize, zeros_taken_out: usize) -> f64 {
    let n = (kept_readings + zeros_taken_out) as f64;
    let excess = (kept.seen + zeros_taken_out) as f64 - kept.expected;
    let room = n - kept.expected;
    if room > 0.0 {
        (excess / room).clamp(0.0, 1.0)
    } else {
        0.0
    }
}

/// The odds of each of `kept` (the recent readings, outliers left out) reading 0 counts,
/// under the model of `detector`'s background and `sources`: `exp(-I)`, `I` the lower of the model's
/// expected counts and its neighbours' in time (`ZERO_WINDOW` each side). Where the
/// background itself varies (a flight's altitude, a drive past granite) the model's
/// single rate is too high, and zeros there are no fault (the Safecast flight read 90
/// where the model expected none, on the ground at 25 CPM). A channel that drops out
/// now and then lowers its neighbours' rates only by its share of zeros, so its zeros
/// stay unexplained.
fn zero_odds(kept: &[&Reading], detector: Detector, sources: &[Source]) -> Vec<f64> {
    let (mut counts, mut dwell) = (vec![0.0], vec![0.0]);
    for r in kept {
        counts.push(counts[counts.len() - 1] + r.counts as f64);
        dwell.push(dwell[dwell.len() - 1] + r.dwell_s);
    }
    kept.iter()
        .enumerate()
        .map(|(k, r)| {
            let model = expected_under(detector, sources, r);
            let (from, to) = (
                k.saturating_sub(ZERO_WINDOW),
                (k + ZERO_WINDOW + 1).min(kept.len()),
            );
            let around_counts = counts[to] - counts[from] - r.counts as f64;
            let around_dwell = dwell[to] - dwell[from] - r.dwell_s;
            let local = if around_dwell > 0.0 {
                r.dwell_s * around_counts / around_dwell
            } else {
                model
            };
            (-model.min(local)).exp()
        })
        .collect()
}

/// The recent readings' zeros in `evidence` against their expectation under the model of
/// `detector`'s background and `sources` (`ZeroCounts`, `zero_odds`).
pub(super) fn zero_counts(
    evidence: &Evidence,
    detector: Detector,
    sources: &[Source],
) -> ZeroCounts {
    let kept: Vec<&Reading> = evidence.kept_recent().collect();
    tally(&kept, &zero_odds(&kept, detector, sources))
}

impl Localizer {
    /// When a channel drops out under the model of `detector`'s background and `sources`
    /// (an estimate's fit): the recent readings the fit takes (outliers left out), each 0
    /// with its dwell cut to its share as a genuine count (the module's EM step), and the
    /// share of readings that drop out. `None` when the zeros are as many as Poisson gives.
    pub(super) fn weighing_dropouts(
        &self,
        detector: Detector,
        sources: &[Source],
    ) -> Option<(Vec<Cow<'_, Reading>>, f64)> {
        let kept: Vec<&Reading> = self.evidence.kept_recent().collect();
        let odds = zero_odds(&kept, detector, sources);
        let zeros = tally(&kept, &odds);
        // The zeros the screen took out count too: they are the channel's plainest.
        let taken_out = self.outlier_readings().filter(|r| r.counts == 0).count();
        let all_zeros = ZeroCounts {
            seen: zeros.seen + taken_out,
            ..zeros
        };
        if !all_zeros.beyond_poisson() {
            return None;
        }
        let dropout = dropout_share(zeros, kept.len(), taken_out);
        // A 0 with no share left is left out: a site of no dwell has no rate (`c_k`).
        let weighed = kept
            .into_iter()
            .zip(odds)
            .filter_map(|(r, p0)| {
                if r.counts > 0 {
                    return Some(Cow::Borrowed(r));
                }
                let share = genuine_share(p0, dropout);
                (share > 0.0).then(|| {
                    let mut genuine = r.clone();
                    genuine.dwell_s *= share;
                    Cow::Owned(genuine)
                })
            })
            .collect();
        Some((weighed, dropout))
    }
}

/// The zeros among `kept` against their odds.
fn tally(kept: &[&Reading], odds: &[f64]) -> ZeroCounts {
    let mut zeros = ZeroCounts::default();
    for (r, &p0) in kept.iter().zip(odds) {
        zeros.seen += usize::from(r.counts == 0);
        zeros.expected += p0;
        zeros.variance += p0 * (1.0 - p0);
    }
    zeros
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::warnings::tests::read;

    #[test]
    fn a_zeros_share_as_a_genuine_count_is_bayes_between_its_odds_and_the_dropouts() {
        assert_eq!(
            genuine_share(0.135, 0.0),
            1.0,
            "no dropouts: every 0 genuine"
        );
        // Background 2 counts a reading, 12 % dropping out: half the zeros are genuine.
        let half = genuine_share((-2.0f64).exp(), 0.12);
        assert!((half - 0.4975).abs() < 1e-3, "{half}");
        // Where Poisson gives a 0 odds of 1e-8, a 0 is the channel.
        assert!(genuine_share(1e-8, 0.12) < 1e-6);
        assert_eq!(
            genuine_share(0.0, 0.0),
            1.0,
            "no odds at all: taken as read"
        );
    }

    #[test]
    fn the_dropout_share_is_what_the_zeros_exceed_poisson_by() {
        // 1,000 readings, 20 % of them dropping out: 500 beside sources, where a 0 has no
        // odds and the screen took their 100 zeros out, and 500 of 3 counts expected, whose
        // 100 dropouts and 0.8 * 500 * exp(-3) genuine zeros stay in.
        let p0 = (-3.0f64).exp();
        let kept = ZeroCounts {
            seen: (100.0 + 0.8 * 500.0 * p0).round() as usize,
            expected: 500.0 * p0,
            variance: 500.0 * p0 * (1.0 - p0),
        };
        let share = dropout_share(kept, 900, 100);
        assert!((share - 0.2).abs() < 0.002, "{share}");
        assert_eq!(dropout_share(ZeroCounts::default(), 0, 0), 0.0);
        // Fewer zeros than Poisson gives: no dropouts, not a negative share.
        let few = ZeroCounts {
            seen: 10,
            expected: 50.0,
            variance: 47.5,
        };
        assert_eq!(dropout_share(few, 1000, 0), 0.0);
    }

    #[test]
    fn a_dropping_channels_zeros_lose_their_dwell_and_the_background_is_fitted_without_them() {
        // Background 2 cps over 5 s: 10 counts a reading, and every fifth reads 0.
        let stuck: Vec<u64> = (0..200).map(|k| if k % 5 == 2 { 0 } else { 10 }).collect();
        let mut e = read(&stuck);
        let det = e.detector();
        let (weighed, share) = e
            .weighing_dropouts(det, &[])
            .expect("40 zeros where Poisson gives 0.1");
        assert!((share - 0.2).abs() < 0.01, "{share}");
        assert_eq!(weighed.len(), stuck.len());
        for (r, &counts) in weighed.iter().zip(&stuck) {
            if counts == 0 {
                assert!(r.dwell_s < 0.05, "{}", r.dwell_s);
            } else {
                assert_eq!(r.dwell_s, 5.0);
            }
        }
        // As read, the zeros would put the background at 1.6 cps.
        e.estimate();
        let fitted = e.stats().background_cps;
        assert!((fitted - 2.0).abs() < 0.05, "{fitted}");
        let w = e.warnings().join("\n");
        assert!(w.contains("the fit took 20 % of the readings"), "{w}");
        // Zeros as counting noise allows: nothing is weighed.
        assert!(read(&[10; 200]).weighing_dropouts(det, &[]).is_none());
    }

    #[test]
    fn a_zero_where_poisson_leaves_it_no_odds_is_left_out_not_given_no_dwell() {
        // Beside a 500 uCi source, unscreened: a 0 among thousands of counts has odds
        // exp(-I) = 0, and a reading of no dwell would give its site no rate.
        let stuck: Vec<u64> = (0..200)
            .map(|k| if k % 5 == 2 { 0 } else { 5000 })
            .collect();
        let e = read(&stuck);
        let source = crate::model::Source::ground(9.5, 10.0, 500.0);
        let (weighed, share) = e
            .weighing_dropouts(e.detector(), &[source])
            .expect("40 zeros where Poisson gives none");
        assert!((share - 0.2).abs() < 0.01, "{share}");
        assert_eq!(weighed.len(), 160);
        assert!(weighed.iter().all(|r| r.counts > 0 && r.dwell_s == 5.0));
    }
}
