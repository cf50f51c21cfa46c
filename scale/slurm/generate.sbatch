#!/usr/bin/env bash
# generate as a job array, one task per shard: submit.sh runs
#   sbatch --array=0-$((K-1)) --export=ALL,SNAKEFARM_SCALE_DIR=...,SNAKEFARM_OUT=...,... generate.sbatch
# Shard SLURM_ARRAY_TASK_ID of SLURM_ARRAY_TASK_COUNT (SNAKEFARM_SHARDS when only some tasks are resubmitted).
#SBATCH --job-name=snakefarm-generate
#SBATCH --cpus-per-task=1
#SBATCH --requeue
#SBATCH --open-mode=append
set -euo pipefail
exec bash "${SNAKEFARM_SCALE_DIR:?}/step.sh" generate "$SLURM_ARRAY_TASK_ID" \
  "${SNAKEFARM_SHARDS:-$SLURM_ARRAY_TASK_COUNT}"
