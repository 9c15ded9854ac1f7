#!/usr/bin/env bash
# One self-supervised adaptation step: graph-run's Adapt schedule against the PyTorch peer
# (scripts/adapt_step_peer.py: CNN fwd+bwd, smplx SMPL fwd+bwd, projection, keypoint loss,
# torch.cdist Chamfer, bilinear flow sampling, Open3D visibility), same sizes, one invocation.
#
# Both sides print a per-stage breakdown: graph-run's `--profile` times every node's forward
# and backward pass (the Regressor's backward is the CNN's backward and Adam); the median over
# ITERS steps of one sequence, the first step excluded as a warm-up, as the peer does.
#
# usage: scripts/bench_adapt.sh MODEL.npz [presets...]   (default: light paper)
# env:   PEER_PY (required), GRAPH_RUN (default target/release/graph-run, built if missing),
#        PAIRS (default 4), CROP (default 64), ITERS (default 6), STEPS (peer, 5),
#        THREADS (default 2: rayon and torch threads), NICE (e.g. -10, as root)
set -euo pipefail
cd "$(dirname "$0")/.."
MODEL=${1:?usage: bench_adapt.sh MODEL.npz [presets...]}
shift
: "${PEER_PY:?set PEER_PY to a Python with torch, smplx, open3d}"
PRESETS=("$@")
[ ${#PRESETS[@]} -eq 0 ] && PRESETS=(light paper)
PAIRS=${PAIRS:-4}; CROP=${CROP:-64}; ITERS=${ITERS:-6}; STEPS=${STEPS:-5}
GRAPH_RUN=${GRAPH_RUN:-target/release/graph-run}
[ -x "$GRAPH_RUN" ] || cargo build --release -p mocap-graph --bin graph-run >&2
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
export RAYON_NUM_THREADS=${THREADS:-2}

pipeline() { # preset iterations
  cat <<RON
Pipeline(
    name: "adapt step timing",
    seed: 7,
    nodes: {
        "data": (kind: SyntheticSequences(preset: SurrealTest, sequences: 1, frames: $((2 * PAIRS + 2)), crop: $CROP)),
        "net": (kind: Regressor(preset: $1), inputs: { "image": "data.crop", "heatmaps": "data.heatmaps" }),
        "body": (kind: Smpl(), inputs: { "params": "net.params" }),
        "cam": (kind: Camera(projection: FixedDepth(5.0)), inputs: {
            "params": "net.params", "crop": "data.crop", "vertices": "body.vertices", "joints": "body.joints",
        }),
        "vis": (kind: Visibility(), inputs: { "vertices_cam": "cam.vertices_cam" }),
        "kpt": (kind: KeypointLoss(weight: 1.0), inputs: {
            "joints2d": "cam.joints2d", "keypoints": "data.keypoints",
        }),
        "seg": (kind: SegmentationLoss(weight: 20.0, alpha: 0.5, scale: 0.5), inputs: {
            "vertices2d": "cam.vertices2d", "mask": "data.mask",
        }),
        "motion": (kind: MotionLoss(weight: 10.0), inputs: {
            "vertices2d": "cam.vertices2d", "flow": "data.flow", "visible": "vis.visible",
        }),
    },
    schedule: Adapt(iterations: $2, learning_rate: 1e-4, pairs_per_batch: $PAIRS, batchnorm: Frozen),
)
RON
}

echo "cpu: $(lscpu | sed -n 's/^Model name: *//p'), $(nproc) cores, $RAYON_NUM_THREADS thread(s) per side; pairs $PAIRS, crop $CROP"
for p in "${PRESETS[@]}"; do
  case $p in paper) W=64; P=Paper;; light) W=16; P=Light;; *) echo "unknown preset $p" >&2; exit 2;; esac
  pipeline "$P" "$ITERS" > "$TMP/p.ron"
  rm -rf "$TMP/out"
  nice -n "${NICE:-0}" "$GRAPH_RUN" "$TMP/p.ron" --out "$TMP/out" --quiet --profile > "$TMP/log" 2>&1 \
    || { cat "$TMP/log" >&2; exit 1; }
  grep '^|' "$TMP/out/timing.md" | tail -n +3 | sed "s/^/  graph-run $p /"
  ours=$(sed -n 's/^| step | *\([0-9.]*\) |.*/\1/p' "$TMP/out/timing.md")
  T=$(nice -n "${NICE:-0}" "$PEER_PY" scripts/adapt_step_peer.py "$MODEL" --width "$W" --crop "$CROP" \
    --pairs "$PAIRS" --steps "$STEPS" --threads "$RAYON_NUM_THREADS")
  echo "$T" | grep STAGE | sed "s/^/  torch $p /"
  theirs=$(echo "$T" | sed -n 's/^STAGE step *median *\([0-9.]*\).*/\1/p')
  echo "$p: graph-run Adapt step $ours ms (median of $((ITERS - 1))); torch $theirs ms (median of $STEPS); speedup $(echo "scale=2; $theirs / $ours" | bc -l)"
done
echo "load average: $(cut -d' ' -f1-3 /proc/loadavg)"
