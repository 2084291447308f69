#!/usr/bin/env bash
# radloc against the numpy + scikit-learn peer (peer.py) on the Table I 4-source scene
# (400 readings, 1,000 particles), both on the same readings: medians of 21 radloc runs
# (a few milliseconds each, where this machine's noise is largest) and of 7 peer runs.
#   bash benches/peer/run.sh            (makes a venv with numpy and scikit-learn once)
set -euo pipefail
cd "$(dirname "$0")/../.."
venv=${PEER_VENV:-target/peer-venv}
[ -x "$venv/bin/python" ] || { python3 -m venv "$venv" && "$venv/bin/pip" install -q numpy scikit-learn; }
cargo build --release -q
work=$(mktemp -d)
./target/release/radloc simulate missions/table1-4src.toml --out "$work/r.ndjson" >/dev/null
median() { sort -g | awk '{a[NR]=$1} END {print a[int((NR+1)/2)]}'; }
# The paper's algorithm alone, as the peer runs it: radloc's second opinion (a refit once the
# outer loop stops, to warn of what the paper's labelling missed) is timed on its own line.
run() { # name method second_opinion
  for i in $(seq 21); do
    ./target/release/radloc replay missions/table1-4src.toml --readings "$work/r.ndjson" --no-tui \
      --no-log --set "estimate.method=\"$2\"" --set "estimate.second_opinion=$3" \
      --report "$work/$1.json" >/dev/null
    python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['runtime_s'])" "$work/$1.json"
  done | median > "$work/$1.t"
}
run paper paper false
run refit refit true
run paper+second-opinion paper true
for i in $(seq 7); do
  "$venv/bin/python" benches/peer/peer.py "$work/r.ndjson" "$work/paper.json" 1e-3 2.0 20 \
    | python3 -c "import json,sys; print(json.load(sys.stdin)['runtime_s'])"
done | median > "$work/peer.t"
python3 - "$work" <<'PY'
import sys
w = sys.argv[1]
names = ["paper", "refit", "paper+second-opinion"]
t = {k: float(open(f"{w}/{k}.t").read()) for k in names + ["peer"]}
print(f"peer (numpy + scikit-learn): {t['peer'] * 1e3:.1f} ms, median of 7")
for k in names:
    print(f"radloc {k}: {t[k] * 1e3:.2f} ms (median of 21), {t['peer'] / t[k]:.0f}x the peer")
PY
