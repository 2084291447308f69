#!/usr/bin/env bash
# Peak RSS of `radloc stream` over TCP at 1e5 and at 1e6 readings (issue 12's soak): the
# evidence is bounded (src/engine/evidence.rs), so the two should be within 20 %.
#   bash scripts/soak_rss.sh            (builds release; ~2 minutes on 2 cores)
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
R=target/release/radloc
M=missions/live-two-sources.toml
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
# A 0.2 m lawnmower over the 20 m yard: 10,000 positions a pass, 100 passes.
$R simulate $M --out "$work/1e6.ndjson" --set simulate.spacing_m=0.2 --set simulate.passes=100 >/dev/null
head -100000 "$work/1e6.ndjson" > "$work/1e5.ndjson"
port=$((20000 + RANDOM % 20000))
for n in 1e5 1e6; do
  /usr/bin/time -v $R stream $M --listen tcp://127.0.0.1:$port --no-tui --until-idle 2 \
    --estimate-every 0 --log "$work/$n.mcap" --report "$work/$n.json" \
    >/dev/null 2>"$work/$n.time" &
  pid=$!
  sleep 0.5
  $R feed "$work/$n.ndjson" --to tcp://127.0.0.1:$port --speed 0 >/dev/null
  wait $pid
  rss=$(awk '/Maximum resident/ {print $NF}' "$work/$n.time")
  wall=$(awk '/Elapsed/ {print $NF}' "$work/$n.time")
  f1=$(python3 -c "import json,sys; r=json.load(open(sys.argv[1])); print(r['input']['readings'], r['score']['f1'])" "$work/$n.json")
  echo "$n readings: peak RSS ${rss} kB, wall $wall, readings and F1: $f1"
  eval "rss_${n/e/_}=$rss"
done
python3 -c "print(f'RSS at 1e6 / RSS at 1e5 = {$rss_1_6 / $rss_1_5:.3f}')"
