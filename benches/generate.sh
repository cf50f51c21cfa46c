#!/usr/bin/env bash
# generate throughput with the release binary: one core vs two (--jobs 1/2), the paper preset, peak RSS at two run
# sizes (memory must not grow with the number of episodes). Each row is the median of $REPS runs.
#   cargo build --release && bash benches/generate.sh
# The per-frame floor (bare physics + render + PNG) and the full generate on one core come from the criterion
# bench in the same build: cargo bench --bench pipeline
set -euo pipefail
BIN="${SNAKEFARM_BIN:-target/release/snakefarm}"
REPS="${REPS:-3}"
WORK="$(mktemp -d)"; trap 'rm -rf "$WORK"' EXIT
median() { sort -n | awk '{a[NR]=$1} END {print a[int((NR+1)/2)]}'; }
# run NAME FRAMES ARGS...: prints "NAME frames wall_s frames/s rss_MB"
run() {
  local name="$1" frames="$2"; shift 2
  local walls=() rss=()
  for r in $(seq 1 "$REPS"); do
    rm -rf "$WORK/out"
    /usr/bin/time -f "%e %M" -o "$WORK/time" "$BIN" generate --out "$WORK/out" -q "$@"
    read -r wall kb < "$WORK/time"
    walls+=("$wall"); rss+=("$kb")
  done
  local w m
  w=$(printf '%s\n' "${walls[@]}" | median); m=$(printf '%s\n' "${rss[@]}" | median)
  awk -v n="$name" -v f="$frames" -v w="$w" -v m="$m" \
    'BEGIN { printf "| %-44s | %8d | %7.2f | %9.0f | %6.1f |\n", n, f, w, f / w, m / 1024 }'
}
echo "machine: $(nproc) cores, load $(cut -d' ' -f1-3 /proc/loadavg), $($BIN --version)"
echo "| run | frames | wall s | frames/s | peak RSS MB |"
echo "|---|---|---|---|---|"
run "--episodes 8 --frames-per-episode 1500 --jobs 1" 12000 --episodes 8 --frames-per-episode 1500 --jobs 1
run "--episodes 8 --frames-per-episode 1500 --jobs 2" 12000 --episodes 8 --frames-per-episode 1500 --jobs 2
run "--episodes 80 --frames-per-episode 150 --jobs 2" 12000 --episodes 80 --frames-per-episode 150 --jobs 2
run "--episodes 800 --frames-per-episode 15 --jobs 2" 12000 --episodes 800 --frames-per-episode 15 --jobs 2
REPS=1 run "--preset paper --jobs 2" 144000 --preset paper --jobs 2
