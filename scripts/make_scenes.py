#!/usr/bin/env python3
"""Field-like test scenes for radloc, written independently of radloc's own simulator.

Each scene is a folder with `mission.toml` (detector, area, the ground truth as
[[simulate.source]]) and `readings.ndjson` (a lawnmower survey with Poisson counts, then the
scene's fault: a glitch, a stuck channel, a wrong background, ...). Only the Python standard
library is used, so the physics and the noise here share no code with the engine under test.

    python3 scripts/make_scenes.py --out tests/scenes --seed 1        # the suite's scenes
    python3 scripts/make_scenes.py --out /tmp/fresh --seed 77         # fresh ones to judge by

The suite's scenes are generated with seed 1 and committed; judge changes on other seeds.
"""

import argparse
import json
import math
import os
import random

BQ_PER_UCI = 3.7e4


def poisson(rng, mean):
    """An exact Poisson draw: multiplication below 30, Hoermann's PTRS above."""
    if mean <= 0:
        return 0
    if mean < 30:
        limit, k, p = math.exp(-mean), 0, rng.random()
        while p > limit:
            k += 1
            p *= rng.random()
        return k
    slam = math.sqrt(mean)
    loglam = math.log(mean)
    b = 0.931 + 2.53 * slam
    a = -0.059 + 0.02483 * b
    inv_alpha = 1.1239 + 1.1328 / (b - 3.4)
    vr = 0.9277 - 3.6224 / (b - 2)
    while True:
        u = rng.random() - 0.5
        v = rng.random()
        us = 0.5 - abs(u)
        k = math.floor((2 * a / us + b) * u + mean + 0.43)
        if us >= 0.07 and v <= vr:
            return k
        if k < 0 or (us < 0.013 and v > us):
            continue
        if (math.log(v) + math.log(inv_alpha) - math.log(a / (us * us) + b)) <= (
            -mean + k * loglam - math.lgamma(k + 1)
        ):
            return k


def rate(sources, efficiency, background, x, y, h):
    total = background
    for (sx, sy, a) in sources:
        r2 = (x - sx) ** 2 + (y - sy) ** 2 + h * h
        total += BQ_PER_UCI * efficiency * a / max(r2, 0.01)
    return total


def lawnmower(side, spacing):
    n = max(1, int(side // spacing))
    margin = (side - (n - 1) * spacing) / 2
    axis = [margin + i * spacing for i in range(n)]
    out = []
    for row, y in enumerate(axis):
        xs = axis if row % 2 == 0 else list(reversed(axis))
        out.extend((x, y) for x in xs)
    return out


def place(rng, count, side, margin, separation, strengths):
    """`count` sources at least `separation` apart, `margin` inside the square."""
    for _ in range(10000):
        pts = []
        for a in strengths[:count]:
            for _ in range(1000):
                x = rng.uniform(margin, side - margin)
                y = rng.uniform(margin, side - margin)
                if all(math.hypot(x - px, y - py) >= separation for px, py, _ in pts):
                    pts.append((x, y, a))
                    break
        if len(pts) == count:
            return pts
    raise SystemExit("cannot place the sources")


def pair_at_distance(rng, side, margin, distance, strengths):
    """Two sources exactly `distance` apart, both `margin` inside the square."""
    while True:
        x = rng.uniform(margin, side - margin)
        y = rng.uniform(margin, side - margin)
        angle = rng.uniform(0, 2 * math.pi)
        x2, y2 = x + distance * math.cos(angle), y + distance * math.sin(angle)
        if margin <= x2 <= side - margin and margin <= y2 <= side - margin:
            return [(x, y, strengths[0]), (x2, y2, strengths[1])]


def survey(rng, sources, side=20.0, spacing=2.0, passes=4, h=1.0, eff=1e-3, bg=2.0):
    readings, t = [], 0.0
    for p in range(passes):
        for (x, y) in lawnmower(side, spacing):
            mean = rate(sources, eff, bg, x, y, h)
            readings.append(
                {"t": t, "x": x, "y": y, "z": h, "counts": poisson(rng, mean), "dwell_s": 1.0, "pass": p}
            )
            t += 1.0
    return readings


def mission_text(name, comment, truth, side=20.0, h=1.0, eff=1e-3, bg=2.0, particles=1000, spacing=2.0, passes=4):
    lines = [f"# {line}" if line else "#" for line in comment.strip().splitlines()]
    lines += [
        f'name = "{name}"',
        "seed = 1",
        "",
        "[area]",
        "min = [0.0, 0.0]",
        f"max = [{side}, {side}]",
        "",
        "[detector]",
        f"height_m = {h}",
        f"efficiency = {eff}",
        f"background_cps = {bg}",
        "dwell_s = 1.0",
        "",
        "[filter]",
        f"particles = {particles}",
        "",
        "[readings]",
        'file = "readings.ndjson"',
        "",
        "# The ground truth used for scoring (the readings come from the file).",
        "[simulate]",
        f"spacing_m = {spacing}",
        f"passes = {passes}",
    ]
    for (x, y, a) in truth:
        lines += ["", "[[simulate.source]]", f"position = [{x:.3f}, {y:.3f}]", f"strength_uci = {a}"]
    return "\n".join(lines) + "\n"


def scenes(seed):
    """Every scene kind: (name, comment, truth, readings, mission keyword overrides)."""
    out = []
    rng = random.Random(seed * 1000 + 1)
    truth = pair_at_distance(rng, 20.0, 2.0, 8.0, [500.0, 20.0])
    out.append(("weak-beside-strong", "A 500 uCi and a 20 uCi source 8 m apart (25:1).", truth, survey(rng, truth), {}))

    rng = random.Random(seed * 1000 + 2)
    truth = pair_at_distance(rng, 20.0, 2.0, 8.0, [500.0, 10.0])
    out.append(("dynamic-range-50", "A 500 uCi and a 10 uCi source 8 m apart (50:1).", truth, survey(rng, truth), {}))

    rng = random.Random(seed * 1000 + 3)
    truth = place(rng, 2, 20.0, 1.0, 3.0, [rng.uniform(20, 100), rng.uniform(20, 100)])
    out.append(
        ("low-detector", "Two sources surveyed with the detector at 0.3 m instead of 1 m.", truth, survey(rng, truth, h=0.3), {"h": 0.3})
    )

    rng = random.Random(seed * 1000 + 4)
    truth = place(rng, 2, 20.0, 1.0, 3.0, [rng.uniform(20, 100), rng.uniform(20, 100)])
    readings = survey(rng, truth)
    # A detector glitch: one reading far from both sources reads 20,000 counts.
    far = max(range(len(readings)), key=lambda i: min(math.hypot(readings[i]["x"] - x, readings[i]["y"] - y) for x, y, _ in truth) + rng.random())
    readings[far]["counts"] = 20000
    out.append(("glitch", f"Two sources; reading {far + 1} is a 20,000-count glitch.", truth, readings, {}))

    rng = random.Random(seed * 1000 + 5)
    truth = place(rng, 2, 20.0, 1.0, 3.0, [rng.uniform(20, 100), rng.uniform(20, 100)])
    readings = survey(rng, truth)
    for r in readings:
        if rng.random() < 0.12:
            r["counts"] = 0
    out.append(("stuck-channel", "Two sources; 12 % of the readings report 0 counts (a stuck channel).", truth, readings, {}))

    rng = random.Random(seed * 1000 + 6)
    truth = place(rng, 2, 20.0, 1.0, 3.0, [rng.uniform(20, 100), rng.uniform(20, 100)])
    readings = survey(rng, truth, bg=6.0)
    out.append(
        ("wrong-background", "Two sources; the real background is 6 cps, the mission says 2.", truth, readings, {})
    )

    rng = random.Random(seed * 1000 + 7)
    inside = place(rng, 1, 20.0, 4.0, 3.0, [rng.uniform(30, 100)])
    outside = (rng.uniform(4.0, 16.0), -1.5, 60.0)
    readings = survey(rng, inside + [outside])
    out.append(
        (
            "source-outside",
            f"One source inside; a 60 uCi source at ({outside[0]:.2f}, {outside[1]:.2f}), outside the area,\n"
            "also reaches the readings. Only the inside one is truth: the outside one may be\n"
            "reported at the boundary (flagged), never as a confident interior source.",
            inside,
            readings,
            {},
        )
    )
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    for name, comment, truth, readings, kw in scenes(args.seed):
        folder = os.path.join(args.out, name)
        os.makedirs(folder, exist_ok=True)
        header = f"{comment}\nGenerated by scripts/make_scenes.py --seed {args.seed}."
        with open(os.path.join(folder, "mission.toml"), "w") as f:
            f.write(mission_text(name, header, truth, **kw))
        with open(os.path.join(folder, "readings.ndjson"), "w") as f:
            for r in readings:
                f.write(json.dumps(r) + "\n")
    print(f"wrote {len(scenes(args.seed))} scenes to {args.out}")


if __name__ == "__main__":
    main()
