#!/usr/bin/env bash
# Training step (batch 8) and batch-1 inference of the paper's CNN: mocap-net (dfdx + our ops)
# beside the same architecture in PyTorch (CPU, 2 threads, fused Adam), in one invocation.
#
# usage: scripts/bench_net.sh [presets...]      (default: light paper)
# env:   STEPS (default 5), CIN input channels (default 3), BATCH (default 8),
#        CARGO_TARGET_DIR (default target), PEER_PY (default /root/peers/bin/python)
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=${STEPS:-5}
CIN=${CIN:-3}
BATCH=${BATCH:-8}
PEER_PY=${PEER_PY:-/root/peers/bin/python}
TARGET=${CARGO_TARGET_DIR:-target}
PRESETS=("$@")
[ ${#PRESETS[@]} -eq 0 ] && PRESETS=(light paper)

cargo build --release -p mocap-net --example bench_net >&2
BIN="$TARGET/release/examples/bench_net"

# mimalloc without purging freed memory back to the OS: reused buffers do not page-fault.
export MIMALLOC_PURGE_DELAY=-1
export RAYON_NUM_THREADS=2

num() { sed -n "s/.*$1 *\([0-9.]*\).*/\1/p" | head -1; }
printf '%-7s %14s %14s %8s %15s %15s %8s\n' preset rust_train_s torch_train_s speedup rust_infer_ms torch_infer_ms speedup
for p in "${PRESETS[@]}"; do
  case $p in paper) W=64;; light) W=16;; tiny) W=2;; *) echo "unknown preset $p" >&2; exit 2;; esac
  R=$("$BIN" "$p" "$CIN" "$STEPS" "$BATCH")
  T=$(ADAM_FUSED=1 "$PEER_PY" /work/shared/peers/torch_cnn.py "$W" "$CIN" "$STEPS" "$BATCH")
  echo "$R" | grep -E "^(mocap-net|TRAIN|INFER)" >&2
  echo "$T" | grep -E "^(torch|TRAIN|INFER batch)" >&2
  rt=$(echo "$R" | grep TRAIN | num "median step")
  tt=$(echo "$T" | grep TRAIN | num "median step")
  ri=$(echo "$R" | grep "INFER batch 1" | num "median")
  ti=$(echo "$T" | grep "INFER batch 1" | num "median")
  printf '%-7s %14s %14s %8.2f %15s %15s %8.2f\n' "$p" "$rt" "$tt" "$(echo "$tt / $rt" | bc -l)" "$ri" "$ti" "$(echo "$ti / $ri" | bc -l)"
done
echo "(speedup = torch time / mocap-net time; > 1 means mocap-net is faster. Load: $(cut -d' ' -f1-3 /proc/loadavg))"
