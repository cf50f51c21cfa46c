#!/usr/bin/env bash
# One idempotent step of a sharded snakefarm run on a shared filesystem: `step.sh generate|convert INDEX COUNT`
# or `step.sh merge COUNT`. Run by the sbatch templates beside it; the layout of SNAKEFARM_OUT is the one that
# scale/ray_farm.py writes into a directory:
#   shards/mcap/shard-IIIII-of-KKKKK/  shards/dataset/shard-IIIII-of-KKKKK/  dataset/
#   _markers/<step>.json (written last, with link(2) so only one attempt writes it)  _logs/<step>.attempt-*.log
# A step whose marker exists exits 0 at once; otherwise it works in a fresh scratch directory under _scratch/ and
# publishes with a rename. Environment (exported by submit.sh):
#   SNAKEFARM_OUT, SNAKEFARM_EPISODES, SNAKEFARM_FRAMES_PER_EPISODE, SNAKEFARM_SEED (required)
#   SNAKEFARM_BIN (default: snakefarm on PATH), SNAKEFARM_JOBS (default: SLURM_CPUS_PER_TASK or 1)
#   SNAKEFARM_GENERATE_FLAGS, SNAKEFARM_CONVERT_FLAGS (extra flags, split on spaces)
#   SNAKEFARM_TEST_HOLD=STEP:INDEX:SECONDS, SNAKEFARM_TEST_PID_DIR (the fault test: the first attempt of that
#   step writes its PID there and sleeps)
set -euo pipefail

step_kind=${1:?usage: step.sh generate|convert INDEX COUNT | step.sh merge COUNT}
out=${SNAKEFARM_OUT:?SNAKEFARM_OUT is not set}
bin=${SNAKEFARM_BIN:-snakefarm}
jobs=${SNAKEFARM_JOBS:-${SLURM_CPUS_PER_TASK:-1}}
read -r -a generate_flags <<<"${SNAKEFARM_GENERATE_FLAGS:-}"
read -r -a convert_flags <<<"${SNAKEFARM_CONVERT_FLAGS:-}"

shard_name() { printf 'shard-%05d-of-%05d' "$1" "$2"; }

case "$step_kind" in
  generate | convert)
    index=${2:?missing shard index}
    count=${3:?missing shard count}
    name=$(shard_name "$index" "$count")
    step="$step_kind-$name"
    if [ "$step_kind" = generate ]; then publish="shards/mcap/$name"; else publish="shards/dataset/$name"; fi
    ;;
  merge)
    count=${2:?missing shard count}
    step=merge
    publish=dataset
    ;;
  *)
    echo "step.sh: unknown step $step_kind" >&2
    exit 2
    ;;
esac

marker="$out/_markers/$step.json"
if [ -e "$marker" ]; then
  echo "$step: done before ($marker), skipped" >&2
  exit 0
fi
mkdir -p "$out/_markers" "$out/_logs" "$out/_scratch" "$out/shards/mcap" "$out/shards/dataset"
shopt -s nullglob
earlier=("$out/_logs/$step".attempt-*.log)
shopt -u nullglob
attempt=$((${#earlier[@]} + 1))
log="$out/_logs/$step.attempt-$(date -u +%Y%m%dT%H%M%SZ)-${SLURM_JOB_ID:-local}-$$.log"
header="$step: attempt $attempt on $(hostname) (job ${SLURM_JOB_ID:-none}, restart ${SLURM_RESTART_COUNT:-0})"
if [ "$attempt" -gt 1 ]; then header+="; a retry: $((attempt - 1)) earlier attempt(s) left no marker: ${earlier[*]}"; fi
echo "$header" | tee "$log" >&2

scratch=$(mktemp -d "$out/_scratch/$step.XXXXXX")
trap 'rm -rf "$scratch"' EXIT

if [ -n "${SNAKEFARM_TEST_HOLD:-}" ] && [ "$attempt" = 1 ]; then
  IFS=: read -r hold_step hold_index hold_s <<<"$SNAKEFARM_TEST_HOLD"
  if [ "$hold_step" = "$step_kind" ] && { [ "$step_kind" = merge ] || [ "$hold_index" = "$index" ]; }; then
    mkdir -p "${SNAKEFARM_TEST_PID_DIR:?}"
    echo $$ >"$SNAKEFARM_TEST_PID_DIR/$step.pid"
    sleep "$hold_s"
  fi
fi

# The binary runs in the scratch directory with relative paths that mirror the layout, so that the paths a
# dataset records are the same on every node and attempt (and as `cd OUT && snakefarm convert shards/mcap/…`).
cd "$scratch"
case "$step_kind" in
  generate)
    argv=("$bin" -q generate --out "$publish"
      --episodes "${SNAKEFARM_EPISODES:?}" --frames-per-episode "${SNAKEFARM_FRAMES_PER_EPISODE:?}"
      --seed "${SNAKEFARM_SEED:?}" --shard-index "$index" --shard-count "$count" --jobs "$jobs"
      ${generate_flags[@]+"${generate_flags[@]}"})
    ;;
  convert)
    mkdir -p shards/mcap shards/dataset
    ln -s "$out/shards/mcap/$name" "shards/mcap/$name"
    argv=("$bin" -q convert "shards/mcap/$name" --out "$publish" --jobs "$jobs"
      ${convert_flags[@]+"${convert_flags[@]}"})
    ;;
  merge)
    mkdir -p shards/dataset
    inputs=()
    for ((i = 0; i < count; i++)); do
      n=$(shard_name "$i" "$count")
      ln -s "$out/shards/dataset/$n" "shards/dataset/$n"
      inputs+=("shards/dataset/$n")
    done
    argv=("$bin" -q merge "${inputs[@]}" --out "$publish")
    ;;
esac

echo "\$ ${argv[*]}" >>"$log"
started=$(date +%s.%N)
rc=0
"${argv[@]}" >"$scratch/report.json" 2>>"$log" || rc=$?
seconds=$(awk -v a="$started" -v b="$(date +%s.%N)" 'BEGIN { printf "%.3f", b - a }')
echo "exit code $rc after $seconds s" >>"$log"
if [ "$rc" != 0 ] && [ "$rc" != 3 ]; then
  echo "$step: snakefarm exited with code $rc (log: $log)" >&2
  exit 1
fi

{
  printf '{\n  "attempt": %d,\n  "exit_code": %d,\n  "files": {' "$attempt" "$rc"
  sep=""
  while IFS= read -r -d '' f; do
    printf '%s\n    "%s": "%s"' "$sep" "${f#"$scratch/$publish/"}" "$(sha256sum "$f" | cut -d' ' -f1)"
    sep=","
  done < <(find "$scratch/$publish" -type f -print0 | LC_ALL=C sort -z)
  printf '\n  },\n  "log": "%s",\n  "node": "%s",\n  "seconds": %s,\n  "step": "%s",\n  "url": "%s"\n}\n' \
    "$log" "$(hostname)" "$seconds" "$step" "$out/$publish"
} >"$scratch/marker.json"

if ! mv -T "$scratch/$publish" "$out/$publish" 2>/dev/null; then
  [ -d "$out/$publish" ] || { echo "$step: cannot publish $out/$publish" >&2; exit 1; }
fi
ln "$scratch/marker.json" "$marker" 2>/dev/null || true  # another attempt finished first: the same bytes
echo "published $out/$publish" >>"$log"
echo "$step: done ($out/$publish)" >&2
