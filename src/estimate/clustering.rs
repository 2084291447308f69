//! The paper's three ways of grouping particles into candidate sources: mean shift (in
//! `mean_shift`), agglomerative hierarchical clustering, and grouping by particle ID.

use serde::{Deserialize, Serialize};

/// Which clustering turns particles into candidates (`estimate.clustering`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Clustering {
    /// Weighted mean shift over position and strength (radloc's default, at every particle
    /// count). Measured (README, "Clustering"): the fastest of the two accurate methods from
    /// 1e3 to 1e6 particles (clustering stage 1.2-24 ms against hierarchical's 4.6-26 ms),
    /// and the only one that stays quiet on extended contamination (the Fukushima drive:
    /// none resolved, the map explains it; hierarchical resolved 2 at the strength cap out of
    /// 57 clusters, 2.4x slower). Hierarchical parted 8 sources at 1e4-1e5 particles a
    /// little more often (F1 0.993 against 0.971, 20 scenes) and is the choice there when
    /// the sources are known to be points.
    #[default]
    MeanShift,
    /// Average-linkage agglomerative clustering on a weighted sample of the particles, cut
    /// at `HIERARCHICAL_CUT` bandwidths.
    Hierarchical,
    /// Particles that descend from the same initial (or re-injected) particle form a group.
    /// The cheapest (0.03 ms at 1e3 particles, 2.6 ms at 1e5) but only for sparse sets: at
    /// 1e5 a lineage rarely holds the share a candidate needs (F1 0.54-0.88, measured).
    ParticleId,
}

impl Clustering {
    pub fn name(self) -> &'static str {
        match self {
            Clustering::MeanShift => "mean-shift",
            Clustering::Hierarchical => "hierarchical",
            Clustering::ParticleId => "particle-id",
        }
    }
}

/// Particles clustered hierarchically at most: the condensed distance matrix of n points
/// holds n (n - 1) / 2 values (2,000 points: 2 M, 16 MB) and average linkage is O(n^2).
/// Larger particle sets are sampled systematically by weight first.
pub const MAX_HIERARCHICAL: usize = 2_000;

/// Where the dendrogram is cut, in bandwidths (average distance between the members of two
/// clusters, in the space scaled by the bandwidth). Measured on Table I (3-4 sources, 20
/// seeds): 1.0 splits one source's particle cloud into up to 4 groups (the refit merges
/// them back, paper mode rejects them as duplicates), 2.0 keeps one per source and still
/// parts sources 3 m apart.
pub const HIERARCHICAL_CUT: f64 = 2.0;

/// Number of points with each of `groups` labels, and their total weight.
pub fn support(labels: &[Option<usize>], weights: &[f64], groups: usize) -> Vec<(usize, f64)> {
    let mut out = vec![(0usize, 0.0f64); groups];
    for (label, &w) in labels.iter().zip(weights) {
        if let Some(c) = *label {
            out[c].0 += 1;
            out[c].1 += w;
        }
    }
    out
}

/// Groups of points: a centre per group and each point's group.
#[derive(Debug, Clone, PartialEq)]
pub struct Groups {
    pub centers: Vec<Vec<f64>>,
    pub labels: Vec<Option<usize>>,
}

impl Groups {
    /// Number of points in each group, and their total weight.
    pub fn support(&self, weights: &[f64]) -> Vec<(usize, f64)> {
        support(&self.labels, weights, self.centers.len())
    }

    /// Groups from per-point labels `0..k`: weighted centres, largest groups first.
    fn from_labels(columns: &[&[f64]], weights: &[f64], raw: &[usize], k: usize) -> Groups {
        let dims = columns.len();
        let mut sums = vec![vec![0.0; dims]; k];
        let mut mass = vec![0.0; k];
        let mut count = vec![0usize; k];
        for (i, &g) in raw.iter().enumerate() {
            let w = weights[i];
            mass[g] += w;
            count[g] += 1;
            for d in 0..dims {
                sums[g][d] += w * columns[d][i];
            }
        }
        let mut order: Vec<usize> = (0..k).filter(|&g| count[g] > 0).collect();
        order.sort_by(|&a, &b| count[b].cmp(&count[a]).then(a.cmp(&b)));
        let mut relabel = vec![None; k];
        let centers = order
            .iter()
            .enumerate()
            .map(|(new, &g)| {
                relabel[g] = Some(new);
                let m = if mass[g] > 0.0 { mass[g] } else { 1.0 };
                sums[g].iter().map(|s| s / m).collect()
            })
            .collect();
        Groups {
            centers,
            labels: raw.iter().map(|&g| relabel[g]).collect(),
        }
    }
}

/// Average-linkage agglomerative clustering of the points (`columns[d][i]`), with distances
/// measured in units of `bandwidth` per dimension, cut at `cut`. Centres are the weighted
/// means of the groups.
pub fn hierarchical(columns: &[&[f64]], weights: &[f64], bandwidth: &[f64], cut: f64) -> Groups {
    let n = weights.len();
    let dims = columns.len();
    if n == 0 {
        return Groups {
            centers: Vec::new(),
            labels: Vec::new(),
        };
    }
    let scaled: Vec<Vec<f64>> = (0..n)
        .map(|i| (0..dims).map(|d| columns[d][i] / bandwidth[d]).collect())
        .collect();
    let mut condensed = Vec::with_capacity(n * n.saturating_sub(1) / 2);
    for a in 0..n {
        for b in a + 1..n {
            let d2: f64 = scaled[a]
                .iter()
                .zip(&scaled[b])
                .map(|(x, y)| (x - y) * (x - y))
                .sum();
            condensed.push(d2.sqrt());
        }
    }
    let dendrogram = kodama::linkage(&mut condensed, n, kodama::Method::Average);
    // Union the merges under the cut. Step s creates cluster n + s (kodama's labelling).
    let mut parent: Vec<usize> = (0..2 * n).collect();
    fn root(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    for (s, step) in dendrogram.steps().iter().enumerate() {
        if step.dissimilarity > cut {
            continue;
        }
        let new = n + s;
        let (a, b) = (
            root(&mut parent, step.cluster1),
            root(&mut parent, step.cluster2),
        );
        parent[a] = new;
        parent[b] = new;
    }
    let mut index = std::collections::HashMap::new();
    let raw: Vec<usize> = (0..n)
        .map(|i| {
            let r = root(&mut parent, i);
            let next = index.len();
            *index.entry(r).or_insert(next)
        })
        .collect();
    Groups::from_labels(columns, weights, &raw, index.len())
}

/// Group particles by ID: a resampled particle keeps its parent's ID, so each group is one
/// initial (or re-injected) particle's descendants. Centres are the weighted means.
pub fn particle_id(columns: &[&[f64]], weights: &[f64], ids: &[u32]) -> Groups {
    let mut index = std::collections::HashMap::new();
    let raw: Vec<usize> = ids
        .iter()
        .map(|id| {
            let next = index.len();
            *index.entry(*id).or_insert(next)
        })
        .collect();
    Groups::from_labels(columns, weights, &raw, index.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two blobs of 30 points (x, y, strength) 3 m apart, with one far point.
    fn blobs() -> (Vec<Vec<f64>>, Vec<f64>) {
        let mut cols = vec![Vec::new(), Vec::new(), Vec::new()];
        for i in 0..60 {
            let (cx, a) = if i < 30 { (5.0, 40.0) } else { (8.0, 60.0) };
            let j = (i % 30) as f64;
            cols[0].push(cx + 0.01 * (j % 5.0));
            cols[1].push(5.0 + 0.01 * (j / 5.0).floor());
            cols[2].push(a + 0.1 * (j % 3.0));
        }
        cols[0].push(15.0);
        cols[1].push(15.0);
        cols[2].push(5.0);
        let w = vec![1.0; 61];
        (cols, w)
    }

    #[test]
    fn hierarchical_parts_sources_further_apart_than_the_cut() {
        let (cols, w) = blobs();
        let refs: Vec<&[f64]> = cols.iter().map(Vec::as_slice).collect();
        let g = hierarchical(&refs, &w, &[1.0, 1.0, 20.0], HIERARCHICAL_CUT);
        assert_eq!(g.centers.len(), 3, "{:?}", g.centers);
        let support: Vec<usize> = g.support(&w).iter().map(|s| s.0).collect();
        assert_eq!(support, vec![30, 30, 1]);
        assert!((g.centers[0][0] - 5.02).abs() < 0.05 || (g.centers[0][0] - 8.02).abs() < 0.05);
        // A cut wider than the blobs' distance merges them.
        let merged = hierarchical(&refs, &w, &[1.0, 1.0, 20.0], 4.0);
        assert_eq!(merged.centers.len(), 2, "{:?}", merged.centers);
    }

    #[test]
    fn particle_id_groups_descendants_and_weights_their_centre() {
        let cols = [
            vec![1.0, 3.0, 10.0],
            vec![0.0, 0.0, 0.0],
            vec![5.0, 5.0, 9.0],
        ];
        let refs: Vec<&[f64]> = cols.iter().map(Vec::as_slice).collect();
        let g = particle_id(&refs, &[3.0, 1.0, 1.0], &[7, 7, 2]);
        assert_eq!(g.centers.len(), 2);
        assert_eq!(g.labels, vec![Some(0), Some(0), Some(1)]);
        assert!((g.centers[0][0] - 1.5).abs() < 1e-12, "{:?}", g.centers);
    }
}
