#!/bin/bash
# Submits a sharded graph-run to Slurm: (for a suite) its Train stages as one job, the shards
# as an array job that depends on it, and the merge as a job that depends on the array.
#
#   scripts/slurm/submit.sh PIPELINE OUT N [SBATCH OPTIONS...]
#
# e.g. scripts/slurm/submit.sh pipelines/demo.ron /shared/out/demo 8 --partition=cpu
# Prints the job ids (train, array, merge). GRAPH_RUN and GRAPH_RUN_ARGS pass through to the
# jobs (see shard.sbatch). OUT must be on a file system every node sees.
set -euo pipefail
if [ $# -lt 3 ]; then
    sed -n '2,9p' "$0" >&2
    exit 2
fi
PIPELINE=$1 OUT=$2 SHARDS=$3
shift 3
case $SHARDS in
    '' | *[!0-9]* | 0) echo "submit.sh: N must be a whole number >= 1, got '$SHARDS'" >&2; exit 2 ;;
esac
HERE=$(cd "$(dirname "$0")" && pwd)
GRAPH_RUN=${GRAPH_RUN:-$PWD/target/release/graph-run}
export PIPELINE OUT SHARDS GRAPH_RUN GRAPH_RUN_ARGS="${GRAPH_RUN_ARGS:-}"
# Validate before queueing anything.
# shellcheck disable=SC2086  # GRAPH_RUN_ARGS holds several options
"$GRAPH_RUN" "$PIPELINE" --check --shard "1/$SHARDS" $GRAPH_RUN_ARGS >/dev/null
mkdir -p "$OUT"
dep=()
if grep -qE '^[[:space:]]*Suite[[:space:]]*\(' "$PIPELINE"; then
    train=$(sbatch --parsable --chdir="$PWD" --output="$OUT/slurm-train-%j.out" "$@" "$HERE/train.sbatch")
    echo "train job: $train"
    dep=(--dependency="afterok:$train")
fi
# A failed job cancels those that depend on it (instead of leaving them pending forever).
array=$(sbatch --parsable --chdir="$PWD" --kill-on-invalid-dep=yes --array="1-$SHARDS" --output="$OUT/slurm-shard-%A_%a.out" \
    "${dep[@]}" "$@" "$HERE/shard.sbatch")
echo "shard array: $array (tasks 1-$SHARDS)"
merge=$(sbatch --parsable --chdir="$PWD" --kill-on-invalid-dep=yes --dependency="afterok:$array" --output="$OUT/slurm-merge-%j.out" \
    "$@" "$HERE/merge.sbatch")
echo "merge job: $merge"
