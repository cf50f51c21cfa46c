#!/usr/bin/env bash
# Trainer throughput side by side with the PyTorch peer (../shared/peers/TRAINER.md): forward + backward + Adam
# step on preloaded batches of 64, 2 threads, for the default 128² net and the --small 64² net. Ours and torch
# run alternately (ours, torch, ours, torch, …) REPS times per model, each a fresh process, because the box is
# shared and noisy; the table gives the median [min–max] samples/s of each side and the ratio of the medians.
#
# Data: synthetic snake-like scenes on both sides, preloaded in memory (ours: `scenes()` in benches/train.rs,
# 1024 frames; torch: `torch_ae.py --synthetic 1024`, drawn with numpy and PNG round-tripped). The step's cost
# does not depend on the pixel values, only on the shapes.
#
# It builds nothing unless asked: ours is $TRAIN_BENCH_BIN (a built `benches/train.rs` executable, e.g. from
# `cargo bench --bench train --no-run`) or else `cargo bench --bench train` (which builds when stale).
#
#   bash benches/train_vs_torch.sh                   # REPS=3, TIMED=30, both models
#   REPS=5 MODELS=small bash benches/train_vs_torch.sh
#
# Environment: REPS (3), TIMED (30 timed batches per run, after 5 warm-up ones), THREADS (2), MODELS
# ("default small"), TORCH_PY (~/.cache/snakefarm-peers/torch-venv/bin/python), TORCH_AE (torch_ae.py of the
# peer, default $SNAKEFARM_PEERS_DIR/torch_ae.py, SNAKEFARM_PEERS_DIR defaulting to ../shared/peers beside the repo), LOGS
# (/tmp/train_vs_torch: one log per run).
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
REPS=${REPS:-3}
TIMED=${TIMED:-30}
THREADS=${THREADS:-2}
MODELS=${MODELS:-default small}
PRELOAD=1024
TORCH_PY=${TORCH_PY:-$HOME/.cache/snakefarm-peers/torch-venv/bin/python}
if [[ -z ${TORCH_AE:-} ]]; then
    TORCH_AE=${SNAKEFARM_PEERS_DIR:-$ROOT/../shared/peers}/torch_ae.py
fi
LOGS=${LOGS:-/tmp/train_vs_torch}
mkdir -p "$LOGS"

[[ -x $TORCH_PY ]] || { echo "no torch venv at $TORCH_PY (see TRAINER.md, 'How to run')" >&2; exit 2; }
[[ -f $TORCH_AE ]] || { echo "no torch_ae.py at $TORCH_AE: set SNAKEFARM_PEERS_DIR to the project's shared/peers folder (or TORCH_AE to the script)" >&2; exit 2; }

ours_cmd() { # model
    local env=(BENCH_PEER_ONLY=1 "BENCH_MODEL=$1" "BENCH_THREADS=$THREADS" "BENCH_TIMED=$TIMED")
    if [[ -n ${TRAIN_BENCH_BIN:-} ]]; then
        echo "env ${env[*]} $TRAIN_BENCH_BIN --bench"
    else
        echo "env ${env[*]} cargo bench --manifest-path $ROOT/Cargo.toml --bench train"
    fi
}
torch_cmd() { # model
    local small=""
    [[ $1 == small ]] && small=" --small"
    echo "$TORCH_PY $TORCH_AE --synthetic $PRELOAD --preload $PRELOAD --skip-pipeline --threads $THREADS --batch 64 --timed $TIMED$small"
}
# samples/s of (a) from the RESULT line of a log.
rate() { grep '^RESULT ' "$1" | tail -1 | cut -d' ' -f2- |
    "$TORCH_PY" -c 'import json,sys; print(round(json.load(sys.stdin)["a_preloaded"]["samples_per_s"], 1))'; }

echo "loadavg at start: $(cut -d' ' -f1-3 /proc/loadavg)" >&2
declare -A OURS TORCH
for model in $MODELS; do
    for rep in $(seq 1 "$REPS"); do
        log=$LOGS/ours-$model-$rep.log
        # shellcheck disable=SC2046
        $(ours_cmd "$model") >"$log" 2>&1
        OURS[$model]+="$(rate "$log") "
        log=$LOGS/torch-$model-$rep.log
        # shellcheck disable=SC2046
        $(torch_cmd "$model") >"$log" 2>&1
        TORCH[$model]+="$(rate "$log") "
        echo "$model rep $rep: ours $(rate "$LOGS/ours-$model-$rep.log"), torch $(rate "$log") samples/s" >&2
    done
done
echo "loadavg at end: $(cut -d' ' -f1-3 /proc/loadavg)" >&2

# median [min–max] of a list of numbers.
summary() { "$TORCH_PY" -c 'import statistics,sys; v=[float(x) for x in sys.argv[1:]]; print(f"{statistics.median(v):.1f} [{min(v):.1f}–{max(v):.1f}]")' "$@"; }
ratio() { "$TORCH_PY" -c 'import statistics,sys; n=len(sys.argv)//2; a=[float(x) for x in sys.argv[1:n+1]]; b=[float(x) for x in sys.argv[n+1:]]; print(f"{statistics.median(a)/statistics.median(b):.2f}×")' "$@"; }

echo "| model | ours samples/s, median [min–max] of $REPS | torch samples/s, median [min–max] of $REPS | ours / torch |"
echo "|---|---|---|---|"
for model in $MODELS; do
    # shellcheck disable=SC2086
    echo "| $model | $(summary ${OURS[$model]}) | $(summary ${TORCH[$model]}) | $(ratio ${OURS[$model]} ${TORCH[$model]}) |"
done
echo
echo "batch 64, $THREADS threads, $TIMED timed batches per run, runs interleaved; commands:"
for model in $MODELS; do
    echo "  ours:  $(ours_cmd "$model")"
    echo "  torch: $(torch_cmd "$model")"
done
echo "logs: $LOGS"
