#!/usr/bin/env bash
# Submits a sharded snakefarm run to Slurm: generate (array) → convert (array, aftercorr) → merge (afterok).
#   scale/slurm/submit.sh --episodes N --frames-per-episode F --shards K --seed S --out DIR [--bin PATH]
#       [--wait] [--generate-flags "..."] [--sbatch-flags "..."] [-- convert flags]
# DIR must be on a filesystem that every node mounts. Rerunning the same command after any failure resubmits the
# three jobs; every shard that has its marker exits at once, so only what is missing is done. Prints the three
# job ids on stderr; with --wait it waits for merge and prints the dataset's path as the last line of stdout.
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)

usage() { sed -n '2,7p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//' >&2; exit 2; }
episodes="" frames="" shards="" seed="" out="" bin="" wait=0 gen_flags="" sbatch_flags=""
while [ $# -gt 0 ]; do
  case "$1" in
    --episodes) episodes=$2; shift 2 ;;
    --frames-per-episode) frames=$2; shift 2 ;;
    --shards) shards=$2; shift 2 ;;
    --seed) seed=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --bin) bin=$2; shift 2 ;;
    --generate-flags) gen_flags=$2; shift 2 ;;
    --sbatch-flags) sbatch_flags=$2; shift 2 ;;
    --wait) wait=1; shift ;;
    --) shift; break ;;
    -h | --help) usage ;;
    *) echo "submit.sh: unknown argument $1" >&2; usage ;;
  esac
done
for v in episodes frames shards seed out; do
  [ -n "${!v}" ] || { echo "submit.sh: --${v/frames/frames-per-episode} is required" >&2; usage; }
done
[[ "$shards" =~ ^[1-9][0-9]*$ ]] || { echo "submit.sh: --shards must be a positive integer" >&2; exit 2; }
[ "$shards" -le "$episodes" ] || { echo "submit.sh: --shards $shards is more than --episodes $episodes" >&2; exit 2; }
mkdir -p "$out/_logs"
out=$(cd "$out" && pwd)
bin=${bin:-$(command -v snakefarm || true)}
[ -n "$bin" ] || { echo "submit.sh: no snakefarm on PATH (give --bin)" >&2; exit 2; }

# The settings that decide the bytes: a rerun into the same directory must use the same ones.
run="episodes=$episodes frames_per_episode=$frames shards=$shards seed=$seed generate_flags=[$gen_flags] convert_flags=[$*]"
if [ -e "$out/_run.slurm.txt" ]; then
  if [ "$(cat "$out/_run.slurm.txt")" != "$run" ]; then
    echo "submit.sh: $out holds a different run: $(cat "$out/_run.slurm.txt")" >&2
    exit 2
  fi
else
  echo "$run" >"$out/_run.slurm.txt"
fi

export SNAKEFARM_SCALE_DIR="$here" SNAKEFARM_OUT="$out" SNAKEFARM_BIN="$bin" SNAKEFARM_SHARDS="$shards"
export SNAKEFARM_EPISODES="$episodes" SNAKEFARM_FRAMES_PER_EPISODE="$frames" SNAKEFARM_SEED="$seed"
export SNAKEFARM_GENERATE_FLAGS="$gen_flags" SNAKEFARM_CONVERT_FLAGS="$*"
read -r -a extra <<<"$sbatch_flags"
common=(--parsable --export=ALL ${extra[@]+"${extra[@]}"})
array_log="$out/_logs/slurm-%x-%A_%a.out"
last=$((shards - 1))
gen=$(sbatch "${common[@]}" --output="$array_log" --array="0-$last" "$here/generate.sbatch")
conv=$(sbatch "${common[@]}" --output="$array_log" --array="0-$last" --dependency="aftercorr:$gen" --kill-on-invalid-dep=yes \
  "$here/convert.sbatch")
merge=$(sbatch "${common[@]}" --output="$out/_logs/slurm-%x-%j.out" --dependency="afterok:$conv" --kill-on-invalid-dep=yes "$here/merge.sbatch")
echo "submit.sh: generate job $gen, convert job $conv, merge job $merge; the dataset will be at $out/dataset" >&2
if [ "$wait" = 1 ]; then
  # Waits for merge; its dependencies cancel it when a shard fails for good (--kill-on-invalid-dep).
  while squeue -h -j "$merge" 2>/dev/null | grep -q .; do sleep 2; done
  if [ -e "$out/_markers/merge.json" ]; then
    echo "$out/dataset"
  else
    echo "submit.sh: merge did not finish; logs in $out/_logs; rerun the same command to finish what is missing" >&2
    exit 1
  fi
fi
