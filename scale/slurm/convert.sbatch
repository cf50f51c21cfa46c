#!/usr/bin/env bash
# convert of each shard as a job array: submit.sh runs
#   sbatch --array=0-$((K-1)) --dependency=aftercorr:$GENERATE_JOB ... convert.sbatch
# (aftercorr: task i starts when generate task i has finished successfully, as the Ray graph does).
#SBATCH --job-name=snakefarm-convert
#SBATCH --cpus-per-task=1
#SBATCH --requeue
#SBATCH --open-mode=append
set -euo pipefail
exec bash "${SNAKEFARM_SCALE_DIR:?}/step.sh" convert "$SLURM_ARRAY_TASK_ID" \
  "${SNAKEFARM_SHARDS:-$SLURM_ARRAY_TASK_COUNT}"
