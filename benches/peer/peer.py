"""The paper's algorithm in plain numpy and scikit-learn: the peer radloc is timed against.

Written from ../shared/paper.md (not from radloc's code), with radloc's defaults for the
numbers the paper leaves open, so both do the same work on the same readings:
- particles (x, y, strength) uniform over the area and [smax/1000, smax] uCi, weights 1/N;
- each reading reweights the particles within the fusion range by p* (eq. 10, with the
  known sources of eq. 11 and radloc's 25 % filter model error), then resamples that subset
  systematically with Gaussian jitter; the subset keeps its total weight;
- 5 % of the particles re-drawn uniformly at each later time step;
- every `steps` time steps: scikit-learn's MeanShift (bin seeding) on a weighted draw of at
  most 20,000 particles, scaled by the position and strength bandwidths; clusters with 1 %
  of the draw are candidates; Alg. 1 labels them: strength over source_thresh, c_3 (eq. 12,
  equal weights, the 3 nearest readings) over confidence_thresh;
- the outer loop reruns while the checksum (residual counts of the last pass) is over
  bg_thresh, at most 4 iterations.

Usage: python3 peer.py READINGS.ndjson PARAMS.json   (PARAMS: radloc's report)
Prints one JSON line: the sources and the algorithm's wall time (loading excluded).
"""

import json
import math
import sys
import time

import numpy as np
from scipy.special import gammaln
from sklearn.cluster import MeanShift

BQ_PER_UCI = 3.7e4
MIN_DISTANCE_SQ = 1e-2


def load(path):
    rows = [json.loads(line) for line in open(path) if line.strip()]
    cols = {k: np.array([r.get(k, 0) for r in rows], dtype=float) for k in
            ["t", "x", "y", "z", "counts", "dwell_s", "pass"]}
    return cols


def ln_pstar(m, mu):
    """ln p*(m | mu) = ln p(m | mu) - ln p(floor(mu) | mu) (eq. 10)."""
    mu = np.maximum(mu, 1e-12)
    f = np.floor(mu)
    return (m - f) * np.log(mu) - gammaln(m + 1.0) + gammaln(f + 1.0)


class Peer:
    def __init__(self, area, det, p, rng):
        self.lo, self.hi = np.array(area[0], float), np.array(area[1], float)
        self.e, self.b = det["efficiency"], det["background_cps"]
        self.p, self.rng = p, rng
        self.resolved = []  # (x, y, strength)

    def uniform(self, n):
        p = self.p
        xy = self.rng.uniform(self.lo, self.hi, size=(n, 2))
        a = self.rng.uniform(p["strength_min_uci"], p["strength_max_uci"], size=(n, 1))
        return np.hstack([xy, a])

    def known_rate(self, x, y, h2):
        rate = np.zeros_like(x)
        for sx, sy, sa in self.resolved:
            r2 = np.maximum((x - sx) ** 2 + (y - sy) ** 2 + h2, MIN_DISTANCE_SQ)
            rate += self.e * BQ_PER_UCI * sa / r2
        return rate

    def assimilate(self, x, y, z, m, dwell):
        p = self.p
        P, w = self.P, self.w
        d2 = (P[:, 0] - x) ** 2 + (P[:, 1] - y) ** 2
        idx = np.nonzero(d2 <= p["fusion_range_m"] ** 2)[0]
        n = idx.size
        if n == 0:
            return
        r2 = np.maximum(d2[idx] + z * z, MIN_DISTANCE_SQ)
        known = self.known_rate(np.array([x]), np.array([y]), z * z)[0]
        mu = dwell * (self.b + known + self.e * BQ_PER_UCI * P[idx, 2] / r2)
        lw = ln_pstar(m, mu) / (1.0 + p["filter_model_error"] ** 2 * mu)
        prior = w[idx]
        post = prior * np.exp(lw - lw.max())
        total = post.sum()
        if not total > 0:
            return
        mass = prior.sum()
        # Systematic resampling of the subset, with jitter.
        u = (self.rng.random() + np.arange(n)) / n
        pick = np.minimum(np.searchsorted(np.cumsum(post) / total, u), n - 1)
        new = P[idx[pick]].copy()
        new[:, :2] += self.rng.normal(0.0, p["jitter_m"], size=(n, 2))
        new[:, 2] *= 1.0 + self.rng.normal(0.0, p["jitter_strength_rel"], size=n)
        new[:, :2] = np.clip(new[:, :2], self.lo, self.hi)
        new[:, 2] = np.clip(new[:, 2], p["strength_min_uci"], p["strength_max_uci"])
        P[idx] = new
        w[idx] = mass / n

    def reinject(self):
        n = len(self.w)
        k = int(round(self.p["reinject_fraction"] * n))
        if k == 0:
            return
        idx = self.rng.choice(n, size=k, replace=False)
        self.P[idx] = self.uniform(k)

    def estimate(self, r):
        p = self.p
        n = min(len(self.w), 20_000)
        u = (self.rng.random() + np.arange(n)) / n
        draw = self.P[np.minimum(np.searchsorted(np.cumsum(self.w) / self.w.sum(), u), len(self.w) - 1)]
        scale = np.array([p["bandwidth_m"], p["bandwidth_m"], p["bandwidth_uci"]])
        ms = MeanShift(bandwidth=1.0, bin_seeding=True, cluster_all=False).fit(draw / scale)
        labels = ms.labels_
        new = []
        for c, centre in enumerate(ms.cluster_centers_):
            if (labels == c).sum() < max(3, p["min_support_fraction"] * n):
                continue
            x, y, a = centre * scale
            if a < p["source_thresh_uci"]:
                continue
            if any(math.hypot(x - sx, y - sy) < p["bandwidth_m"] for sx, sy, _ in self.resolved):
                continue
            # c_3 (eq. 12): p* of the 3 nearest readings under the candidate and the known.
            d2 = (r["x"] - x) ** 2 + (r["y"] - y) ** 2
            near = np.argsort(d2)[: p["k"]]
            h2 = r["z"][near] ** 2
            rate = self.b + self.known_rate(r["x"][near], r["y"][near], h2) \
                + self.e * BQ_PER_UCI * a / np.maximum(d2[near] + h2, MIN_DISTANCE_SQ)
            mu = r["dwell_s"][near] * rate
            # c_k's model error as radloc's: p* of a Poisson widened by 5 % of the mean.
            ck = float(np.mean(np.exp(ln_pstar(r["counts"][near], mu) / (1.0 + p["model_error"] ** 2 * mu))))
            if ck >= p["confidence_thresh"]:
                new.append((x, y, a))
        self.resolved.extend(new)

    def checksum(self, r, last):
        h2 = r["z"][last] ** 2
        i = r["dwell_s"][last] * (self.b + self.known_rate(r["x"][last], r["y"][last], h2))
        return float((r["counts"][last] - i).sum()), float(2.0 * math.sqrt(i.sum()))

    def run(self, r):
        p = self.p
        passes = sorted(set(r["pass"].astype(int)))
        steps = max(1, p["steps_per_estimate"])
        self.iterations = 0
        for _ in range(p["max_iterations"]):
            self.iterations += 1
            self.P = self.uniform(p["particles"])
            self.w = np.full(p["particles"], 1.0 / p["particles"])
            for s, q in enumerate(passes[:steps]):
                if s > 0:
                    self.reinject()
                for i in np.nonzero(r["pass"] == q)[0]:
                    self.assimilate(r["x"][i], r["y"][i], r["z"][i], r["counts"][i], r["dwell_s"][i])
            self.estimate(r)
            chk, bg = self.checksum(r, r["pass"] == passes[min(steps, len(passes)) - 1])
            if chk < bg:
                break
        return self.resolved


def main():
    readings, report = sys.argv[1], sys.argv[2]
    rep = json.load(open(report))
    p = rep["params"]
    r = load(readings)
    det = {"efficiency": float(sys.argv[3]), "background_cps": float(sys.argv[4])}
    area = ([0.0, 0.0], [float(sys.argv[5]), float(sys.argv[5])])
    peer = Peer(area, det, p, np.random.default_rng(1))
    start = time.perf_counter()
    found = peer.run(r)
    took = time.perf_counter() - start
    print(json.dumps({
        "runtime_s": took,
        "iterations": peer.iterations,
        "sources": [[round(v, 3) for v in s] for s in found],
    }))


if __name__ == "__main__":
    main()
