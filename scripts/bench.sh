#!/usr/bin/env bash
# Reproduces README's "Measured" section: speed benchmarks (criterion medians), peak memory
# at 1e6 particles, and the Table I comparison. Takes ~10 minutes on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-target/bench-results}
mkdir -p "$out"
cargo build --release
cargo bench --bench engine -- --warm-up-time 2 --measurement-time 5 | tee "$out/criterion.txt"
/usr/bin/time -v ./target/release/radloc replay missions/table1-4src.toml --no-tui \
  --set filter.particles=1000000 2> "$out/time-1e6.txt" | tee "$out/replay-1e6.txt"
grep -E "Maximum resident|Elapsed" "$out/time-1e6.txt"
# Issue 14's survey: 40 m, 8 sources, 2,000 readings, at 1e5 and 1e6 particles.
for n in 100000 1000000; do
  /usr/bin/time -v ./target/release/radloc replay missions/survey40-8src.toml --no-tui --no-log \
    --set filter.particles=$n 2> "$out/time-survey40-$n.txt" | tee "$out/survey40-$n.txt"
  grep -E "Maximum resident" "$out/time-survey40-$n.txt"
done
./target/release/radloc bench table1 --runs 100 --json "$out/table1.json" | tee "$out/table1.txt"
# Where each clustering method belongs (README, "Clustering").
./target/release/radloc bench clustering --runs 40 --sources 2,4,8 --particles 1000,10000 \
  | tee "$out/clustering.txt"
./target/release/radloc bench clustering --runs 20 --sources 4,8 --particles 100000 \
  | tee -a "$out/clustering.txt"
