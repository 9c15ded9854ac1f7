#!/bin/bash
# Combines the shards of DIR into what the unsharded run writes there.
#
#   sbatch --dependency=afterok:ARRAY_JOB_ID --export=ALL,OUT=DIR scripts/slurm/merge.sbatch
#SBATCH --job-name=graph-run-merge
#SBATCH --cpus-per-task=1
#SBATCH --output=slurm-%j.out
set -euo pipefail
: "${OUT:?set OUT}"
GRAPH_RUN=${GRAPH_RUN:-target/release/graph-run}
exec "$GRAPH_RUN" merge "$OUT"
