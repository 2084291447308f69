#!/usr/bin/env python3
"""Held-out check of `radloc predict` on a bGeigie log: random 60 s blocks are held out,
the model is fitted on the rest, and the Poisson deviance of its predictions at the held-out
readings is compared with the nearest training reading's count rate (computed here, from the
raw fixes, independently of radloc).

  python3 scripts/heldout.py MISSION LOG [--seed N] [--fraction F] [--set KEY=VALUE ...]
"""
import argparse, json, math, os, random, subprocess, sys, tempfile

def fix(line):
    f = line.strip().split(',')
    if len(f) < 13 or not f[0].startswith('$B') or f[12] != 'A':
        return None
    def deg(v, h):
        v = float(v); d = int(abs(v) / 100); x = d + (abs(v) - 100 * d) / 60
        return -x if h in 'SW' or v < 0 else x
    try:
        t = f[2]
        secs = int(t[11:13]) * 3600 + int(t[14:16]) * 60 + int(t[17:19])
        day = t[:10]
        return day, secs, deg(f[7], f[8]), deg(f[9], f[10]), int(f[4])
    except (ValueError, IndexError):
        return None

def deviance(y, mu):
    mu = max(mu, 1e-9)
    return 2 * ((y * math.log(y / mu) if y > 0 else 0.0) - (y - mu))

def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('mission'); ap.add_argument('log')
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--fraction', type=float, default=0.3)
    ap.add_argument('--set', action='append', default=[])
    ap.add_argument('--radloc', default='target/release/radloc')
    a = ap.parse_args()
    lines = [l for l in open(a.log, errors='replace') if fix(l)]
    blocks = sorted({(fix(l)[0], fix(l)[1] // 60) for l in lines})
    rng = random.Random(a.seed)
    held = set(rng.sample(blocks, max(1, int(a.fraction * len(blocks)))))
    train = [l for l in lines if (fix(l)[0], fix(l)[1] // 60) not in held]
    test = [l for l in lines if (fix(l)[0], fix(l)[1] // 60) in held]
    d = tempfile.mkdtemp()
    tp, hp, out = (os.path.join(d, n) for n in ('train.log', 'test.log', 'pred.ndjson'))
    open(tp, 'w').writelines(train); open(hp, 'w').writelines(test)
    cmd = [a.radloc, 'predict', a.mission, '--readings', tp, '--at', hp, '--out', out]
    for s in a.set: cmd += ['--set', s]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(r.stderr)
    preds = [json.loads(l) for l in open(out)]
    tf = [fix(l) for l in train]
    model = base = 0.0
    for l, p in zip(test, preds):
        _, _, lat, lon, cpb = fix(l)
        k = math.cos(math.radians(lat))
        near = min(tf, key=lambda q: (q[2] - lat) ** 2 + ((q[3] - lon) * k) ** 2)
        model += deviance(cpb, p['expected_counts'])
        base += deviance(cpb, near[4])
    print(r.stdout.strip())
    print(f'{len(train)} training, {len(test)} held-out readings in {len(held)} of {len(blocks)} blocks')
    print(f'held-out Poisson deviance: model {model:.1f}, nearest training reading {base:.1f}, '
          f'improvement {100 * (base - model) / base:.1f} %')

main()
