#!/usr/bin/env bash
# merge of the shard datasets, one job: submit.sh runs
#   sbatch --dependency=afterok:$CONVERT_JOB ... merge.sbatch
#SBATCH --job-name=snakefarm-merge
#SBATCH --cpus-per-task=1
#SBATCH --requeue
#SBATCH --open-mode=append
set -euo pipefail
exec bash "${SNAKEFARM_SCALE_DIR:?}/step.sh" merge "${SNAKEFARM_SHARDS:?}"
