#!/usr/bin/env bash
# Evaluates pretrained networks on one split of the protocol (pipelines/protocol/SPLITS.md):
# the split's mix (half procedural, half its mocap clips), then its procedural half and its
# mocap half alone, and prints per-joint, PA-MPJPE and global-rotation error per checkpoint
# (the rotation error is the angle of the best rotation between predicted and true joints,
# metrics.rs). Each evaluation persists in OUT/<name>/<part>; a rerun skips those done.
# SEED overrides the split's sequence seed (default: the pipeline's, 101 or 1001).
#
#   scripts/pretrain_eval.sh SPLIT OUT NAME=CHECKPOINT [NAME=CHECKPOINT ...]
#   (SPLIT: validation or test; e.g. scripts/pretrain_eval.sh validation out/cands a=out/a/checkpoints/regressor.safetensors)
set -euo pipefail
cd "$(dirname "$0")/.."
SPLIT="${1:?usage: scripts/pretrain_eval.sh SPLIT OUT NAME=CHECKPOINT ...}"
OUT="${2:?usage: scripts/pretrain_eval.sh SPLIT OUT NAME=CHECKPOINT ...}"
shift 2
case $SPLIT in
  validation) PIPE=pipelines/pretrain_stream/validation.ron CLIPS=Validation ;;
  test) PIPE=pipelines/pretrain_stream/test.ron CLIPS=Test ;;
  *) echo "pretrain_eval: SPLIT is validation or test, not $SPLIT" >&2; exit 2 ;;
esac
BIN="${GRAPH_RUN:-target/release/graph-run}"
[ -x "$BIN" ] || cargo build --release -q -p mocap-graph --bin graph-run
[ -d data/motion ] || scripts/fetch_motion.sh
source pipelines/protocol/motion.sh
echo "| network | split | part | per-joint (mm) | PA-MPJPE (mm) | rotation (deg) | frames |"
echo "|---|---|---|---:|---:|---:|---:|"
for arg in "$@"; do
  name="${arg%%=*}"
  ck="${arg#*=}"
  [ -f "$ck" ] || { echo "pretrain_eval: no checkpoint $ck" >&2; exit 1; }
  for part in mix:0.5 procedural:0.0 mocap:1.0; do
    dir="$OUT/$name/${part%%:*}"
    if [ ! -f "$dir/summary.json" ]; then
      mkdir -p "$(dirname "$dir")"
      "$BIN" "$PIPE" --out "$dir" --quiet --set "net.checkpoint=\"$(realpath "$ck")\"" \
        --set "data.motion=$(motion "$CLIPS" "${part##*:}")" ${SEED:+--set seed=$SEED} > "$dir.log" 2>&1 \
        || { echo "pretrain_eval: evaluation failed, see $dir.log" >&2; exit 1; }
    fi
    python3 - "$dir/frames.json" "$name" "$SPLIT" "${part%%:*}" <<'PY'
import json, sys
rows = json.load(open(sys.argv[1]))
mean = lambda k: sum(r["errors"][k] for r in rows) / max(len(rows), 1)
print(f"| {sys.argv[2]} | {sys.argv[3]} | {sys.argv[4]} | {mean('per_joint_mm'):.1f} | "
      f"{mean('pa_mpjpe_mm'):.1f} | {mean('rotation_deg'):.1f} | {len(rows)} |")
PY
  done
done
