#!/bin/bash
# railquake: the EAT(V) sweep of one config as a Slurm array job, one shard per task, then a
# dependent merge job that writes the sim-cache entry (bit-identical to a one-machine run).
#
#   sbatch --array=0-15 --export=ALL,CONFIG=/shared/bridges/b042/railquake.toml,SHARDS=16 \
#          deploy/batch/eat-slurm.sbatch
#   sbatch --dependency=afterok:<array job id> --export=ALL,CONFIG=...,MERGE=1 deploy/batch/eat-slurm.sbatch
#
# CONFIG and the model/record files it names must be on a file system every node sees; the shard
# files go to $CONFIG's directory/eat-shards (override with OUT). Each task uses all the CPUs Slurm
# gives it (rayon reads the affinity mask).
#SBATCH --job-name=railquake-eat
#SBATCH --cpus-per-task=4
#SBATCH --time=00:30:00
#SBATCH --output=railquake-eat-%A_%a.out
set -euo pipefail
: "${CONFIG:?set CONFIG to the railquake.toml whose [eat] simulates}"
OUT="${OUT:-$(dirname "$CONFIG")/eat-shards}"
RAILQUAKE="${RAILQUAKE:-railquake}"
if [ -n "${MERGE:-}" ]; then
    exec "$RAILQUAKE" simulate eat --config "$CONFIG" --merge "$OUT"
fi
: "${SHARDS:?set SHARDS to the array size (N of --shard K/N)}"
exec "$RAILQUAKE" simulate eat --config "$CONFIG" \
    --shard "${SLURM_ARRAY_TASK_ID:?not an array task}/$SHARDS" --out "$OUT"
