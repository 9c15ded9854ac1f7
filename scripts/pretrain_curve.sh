#!/usr/bin/env bash
# The error of a streamed pretraining against the frames it has seen: evaluates every kept
# checkpoint (`Train(.., keep_checkpoints: true)` leaves RUN/checkpoints/step_NNNNNNN.safetensors)
# with an evaluation pipeline (default: the validation split) and prints a table of per-joint,
# surface and PA-MPJPE errors per step. Each evaluation persists in OUT/step_NNNNNNN (a rerun
# skips those done). EVERY=k evaluates every k-th checkpoint only.
#
#   scripts/pretrain_curve.sh RUN [PIPELINE] [OUT]
#   (default PIPELINE pipelines/pretrain_stream/validation.ron, OUT RUN/curve_<pipeline name>)
set -euo pipefail
cd "$(dirname "$0")/.."
RUN="${1:?usage: scripts/pretrain_curve.sh RUN [PIPELINE] [OUT]}"
PIPE="${2:-pipelines/pretrain_stream/validation.ron}"
OUT="${3:-$RUN/curve_$(basename "$PIPE" .ron)}"
EVERY="${EVERY:-1}"
BIN="${GRAPH_RUN:-target/release/graph-run}"
[ -x "$BIN" ] || cargo build --release -q -p mocap-graph --bin graph-run
mkdir -p "$OUT"
batch="$(grep -o 'batch: *[0-9]*' "$RUN/pipeline.ron" | head -1 | grep -o '[0-9]*$')"
i=0
rows=()
for ck in "$RUN"/checkpoints/step_*.safetensors; do
  [ -e "$ck" ] || { echo "no kept checkpoints in $RUN/checkpoints" >&2; exit 1; }
  i=$((i + 1))
  [ $(( (i - 1) % EVERY )) -eq 0 ] || continue
  name="$(basename "$ck" .safetensors)"
  step="$((10#${name#step_}))"
  dir="$OUT/$name"
  if [ ! -f "$dir/metrics.json" ]; then
    "$BIN" "$PIPE" --out "$dir" --set "net.checkpoint=\"$(realpath "$ck")\"" >/dev/null 2>"$dir.log" \
      || { echo "evaluation of $ck failed, see $dir.log" >&2; exit 1; }
  fi
  rows+=("$(python3 - "$dir/metrics.json" "$step" "$batch" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))[0]
step, batch = int(sys.argv[2]), int(sys.argv[3])
print(f"| {step} | {step * batch} | {m['per_joint_mm']:.1f} | {m['surface_mm']:.1f} | {m['pa_mpjpe_mm']:.1f} |")
PY
)")
done
{
  echo "| step | frames seen | per-joint (mm) | surface (mm) | PA-MPJPE (mm) |"
  echo "|---:|---:|---:|---:|---:|"
  printf '%s\n' "${rows[@]}"
} > "$OUT/curve.md.tmp" && mv "$OUT/curve.md.tmp" "$OUT/curve.md"
cat "$OUT/curve.md"
