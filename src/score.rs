//! Scoring estimates against ground truth.

use serde::Serialize;

use crate::model::Source;

/// How well a set of estimated sources matches the truth.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Score {
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
    pub matched: usize,
    pub estimated: usize,
    pub truth: usize,
    /// Root mean square position error over matched pairs (metres).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub position_rmse_m: Option<f64>,
    /// Mean of |estimated - true| / true strength over matched pairs.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub strength_rel_error: Option<f64>,
    /// The paper's `eps` with position in metres and strength in uCi:
    /// `sqrt(mean(dpos^2 + dstr^2))` over matched pairs.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub paper_error: Option<f64>,
}

/// One-to-one matching within `radius` (metres, horizontal): the closest pair first, then the
/// next closest among the unmatched, and so on.
pub fn match_sources(estimated: &[Source], truth: &[Source], radius: f64) -> Vec<(usize, usize)> {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, e) in estimated.iter().enumerate() {
        for (j, t) in truth.iter().enumerate() {
            let d = e.distance(t);
            if d <= radius {
                pairs.push((d, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let (mut used_e, mut used_t) = (vec![false; estimated.len()], vec![false; truth.len()]);
    let mut out = Vec::new();
    for (_, i, j) in pairs {
        if !used_e[i] && !used_t[j] {
            used_e[i] = true;
            used_t[j] = true;
            out.push((i, j));
        }
    }
    out
}

/// Precision, recall and F1 (an empty estimate has precision 1; an empty truth recall 1),
/// and the errors of the matched pairs.
pub fn score(estimated: &[Source], truth: &[Source], radius: f64) -> Score {
    let matches = match_sources(estimated, truth, radius);
    let m = matches.len() as f64;
    let precision = if estimated.is_empty() {
        1.0
    } else {
        m / estimated.len() as f64
    };
    let recall = if truth.is_empty() {
        1.0
    } else {
        m / truth.len() as f64
    };
    let f1 = if precision + recall > 0.0 {
        2.0 * precision * recall / (precision + recall)
    } else {
        0.0
    };
    let (mut pos2, mut rel, mut paper2) = (0.0, 0.0, 0.0);
    for &(i, j) in &matches {
        let (e, t) = (&estimated[i], &truth[j]);
        let d2 = e.distance(t).powi(2);
        let ds = e.strength_uci - t.strength_uci;
        pos2 += d2;
        rel += ds.abs() / t.strength_uci.abs().max(1e-12);
        paper2 += d2 + ds * ds;
    }
    let some = |v: f64| (!matches.is_empty()).then_some(v);
    Score {
        precision,
        recall,
        f1,
        matched: matches.len(),
        estimated: estimated.len(),
        truth: truth.len(),
        position_rmse_m: some((pos2 / m).sqrt()),
        strength_rel_error: some(rel / m),
        paper_error: some((paper2 / m).sqrt()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perfect_estimates_score_one() {
        let t = vec![
            Source::ground(1.0, 1.0, 10.0),
            Source::ground(5.0, 5.0, 20.0),
        ];
        let s = score(&t, &t, 1.0);
        assert_eq!((s.precision, s.recall, s.f1, s.matched), (1.0, 1.0, 1.0, 2));
        assert_eq!(s.position_rmse_m, Some(0.0));
    }

    #[test]
    fn matching_is_one_to_one_within_the_radius() {
        let t = vec![
            Source::ground(0.0, 0.0, 10.0),
            Source::ground(5.0, 0.0, 10.0),
        ];
        // Two estimates near the first source, one far from everything.
        let e = vec![
            Source::ground(0.3, 0.0, 11.0),
            Source::ground(0.0, 0.4, 10.0),
            Source::ground(9.0, 9.0, 1.0),
        ];
        let s = score(&e, &t, 1.0);
        assert_eq!(s.matched, 1);
        assert!((s.precision - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(s.recall, 0.5);
        assert!((s.f1 - 0.4).abs() < 1e-12);
        assert!((s.position_rmse_m.unwrap() - 0.3).abs() < 1e-12);
        assert!((s.strength_rel_error.unwrap() - 0.1).abs() < 1e-12);
    }

    #[test]
    fn nothing_found_scores_zero_f1() {
        let t = vec![Source::ground(0.0, 0.0, 10.0)];
        let s = score(&[], &t, 1.0);
        assert_eq!((s.precision, s.recall, s.f1), (1.0, 0.0, 0.0));
        assert_eq!(s.position_rmse_m, None);
    }
}
