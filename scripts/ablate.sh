#!/usr/bin/env bash
# Runs the paper's experiments (pipelines/paper.ron: pretraining, the pretrained network, the
# three self-supervised loss sets, direct optimisation from three initialisations) and prints
# the table. Outputs: OUT/metrics.md, OUT/metrics.json, OUT/report.md and
# OUT/plots/error_vs_iteration.png (the paper's Figure 3).
#
#   scripts/ablate.sh [OUT]        (default out/paper; a rerun reuses the pretraining checkpoint)
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${1:-out/paper}"
cargo run --release -q -p mocap-graph --bin graph-run -- pipelines/paper.ron --out "$OUT"
echo
cat "$OUT/metrics.md"
echo "report: $OUT/report.md"
