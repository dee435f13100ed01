#!/usr/bin/env bash
# One task of a Slurm job array runs its shard of a sweep; a job after the array merges them.
#
#   sbatch --array=0-3 examples/slurm_shard.sh                       # 4 shards, in parallel
#   sbatch --dependency=afterok:JOBID --wrap 'twoobserve merge runs/isr_sweep.parts/* --out runs/isr_sweep'
#
# The merged result equals the one-process run of the same command bit for bit. Each task is
# a single process on one core (--workers 1): ask Slurm for one CPU per task.
#SBATCH --cpus-per-task=1
set -euo pipefail
OUT=${OUT:-runs/isr_sweep}
twoobserve run --map isr --learner 2observe --seeds "${SEEDS:-100}" --episodes "${EPISODES:-10000}" \
    --grid alpha=0.02,0.05,0.1 --workers 1 --quiet \
    --shard "${SLURM_ARRAY_TASK_ID}/${SLURM_ARRAY_TASK_COUNT}" \
    --out "${OUT}.parts/${SLURM_ARRAY_TASK_ID}"
