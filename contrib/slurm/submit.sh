#!/usr/bin/env bash
# Submits a sharded ingest as a Slurm array of N tasks, then its merge once every task succeeded.
# DPDATA, CONFIG, WORK and the inputs must be on a file system every node sees; give the inputs as
# the same paths everywhere (a log's shard is a hash of its path as given).
# usage: submit.sh N DPDATA CONFIG WORK OUT INPUT...
set -euo pipefail
shards=$1 dpdata=$2 config=$3 work=$4 out=$5
shift 5
here=$(cd "$(dirname "$0")" && pwd)
job=$(sbatch --parsable --array=0-$((shards - 1)) "$here/dpdata-shards.sbatch" "$dpdata" "$config" "$work" "$@")
sbatch --parsable --dependency=afterok:"$job" --job-name=dpdata-merge --cpus-per-task=2 --mem=8G \
    --wrap "\"$dpdata\" merge \"$work\"/shards/* --out \"$out\" --overwrite"
echo "queued array job $job ($shards shards) and its merge into $out"
