#!/usr/bin/env bash
# One shard of a sharded `dpdata ingest` per Slurm array task; submit with contrib/slurm/submit.sh,
# which also queues the merge after every task succeeded. Shard I of N is the task's
# SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN of SLURM_ARRAY_TASK_COUNT (`--shard env`).
#SBATCH --job-name=dpdata-shard
#SBATCH --cpus-per-task=2
#SBATCH --mem=4G
#SBATCH --requeue
# usage: sbatch --array=0-(N-1) dpdata-shards.sbatch DPDATA CONFIG WORK INPUT...
set -euo pipefail
dpdata=$1 config=$2 work=$3
shift 3
exec "$dpdata" ingest "$@" --config "$config" \
    --out "$work/shards/$SLURM_ARRAY_TASK_ID" --shard env --overwrite
