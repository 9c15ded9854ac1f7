#!/bin/bash
# The unsharded part of a sharded suite: its Train stages, run once before the array.
#
#   sbatch --export=ALL,PIPELINE=SUITE.ron,OUT=DIR scripts/slurm/train.sbatch
#
# Environment as in shard.sbatch (SHARDS unused).
#SBATCH --job-name=graph-run-train
#SBATCH --cpus-per-task=2
#SBATCH --output=slurm-%j.out
set -euo pipefail
: "${PIPELINE:?set PIPELINE}" "${OUT:?set OUT}"
GRAPH_RUN=${GRAPH_RUN:-target/release/graph-run}
# shellcheck disable=SC2086
exec "$GRAPH_RUN" "$PIPELINE" --out "$OUT" --quiet --train-only ${GRAPH_RUN_ARGS:-}
