#!/bin/bash
# One task of a sharded graph-run: task K of an array 1-N runs `--shard K/N`.
#
#   sbatch --array=1-N --export=ALL,PIPELINE=P.ron,OUT=DIR,SHARDS=N scripts/slurm/shard.sbatch
#
# Environment: PIPELINE (pipeline or suite file), OUT (the run's --out folder on a file system
# every node sees), SHARDS (N, the array's size), GRAPH_RUN (the graph-run binary; default
# target/release/graph-run), GRAPH_RUN_ARGS (more options, e.g. "--set schedule.iterations=50").
# The merge runs as a job that depends on the whole array (scripts/slurm/submit.sh).
#SBATCH --job-name=graph-run-shard
#SBATCH --cpus-per-task=1
#SBATCH --output=slurm-%A_%a.out
set -euo pipefail
: "${PIPELINE:?set PIPELINE}" "${OUT:?set OUT}" "${SHARDS:?set SHARDS}"
: "${SLURM_ARRAY_TASK_ID:?submit with --array=1-N}"
GRAPH_RUN=${GRAPH_RUN:-target/release/graph-run}
# shellcheck disable=SC2086  # GRAPH_RUN_ARGS holds several options
exec "$GRAPH_RUN" "$PIPELINE" --out "$OUT" --quiet --shard "$SLURM_ARRAY_TASK_ID/$SHARDS" ${GRAPH_RUN_ARGS:-}
