#!/usr/bin/env bash
# Fuzz the line decoders (NDJSON, bGeigie, CSV), the mission parser and the MCAP reader for
# a bounded time each (FUZZ_SECONDS, default 45), with a corpus seeded from the shipped and
# shared fixtures. Needs the nightly toolchain (installed on this project's machines) and
# cargo-fuzz (installed here when missing). Exits non-zero on the first crash, leaving its
# input under fuzz/artifacts/.
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${FUZZ_SECONDS:-45}
if ! cargo fuzz --version >/dev/null 2>&1; then
  cargo install cargo-fuzz --locked -q
fi
corpus=target/fuzz-corpus
mkdir -p "$corpus/line_decoder" "$corpus/mission" "$corpus/mcap_reader"
cp ../shared/data/safecast/fixtures/* "$corpus/line_decoder/" 2>/dev/null || true
head -40 missions/recorded-survey.ndjson > "$corpus/line_decoder/recorded.ndjson"
printf 'x,y,counts,dwell_s\n1,2,3,1\n"4",5,,1\n' > "$corpus/line_decoder/readings.csv"
cp missions/*.toml tests/scenes/glitch/mission.toml "$corpus/mission/" 2>/dev/null || true
cp target/test-logs/*.mcap "$corpus/mcap_reader/" 2>/dev/null || true
for target in line_decoder mission mcap_reader; do
  log="target/fuzz-$target.log"
  # -O: the release profile, as shipped (overflow checks off). With debug assertions the
  # mcap crate's linear reader panics on a chunk whose records overrun its declared size
  # (`compressed_remaining -= ...` in mcap 0.26 linear_reader.rs:745); the release build
  # wraps there, and radloc's reader then stops on a bad record.
  if ! cargo +nightly fuzz run -O "$target" "$corpus/$target" -- \
      -max_total_time="$seconds" -rss_limit_mb=2048 -print_final_stats=1 >"$log" 2>&1; then
    tail -40 "$log"
    echo "fuzz: $target found a crash (input under fuzz/artifacts/$target)" >&2
    exit 1
  fi
  echo "fuzz: $target: $(grep -Eo 'Done [0-9]+ runs in [0-9]+ second' "$log" | tail -1), no crash"
done
