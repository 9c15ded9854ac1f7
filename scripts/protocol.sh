#!/usr/bin/env bash
# The evaluation protocol for Table 1 and Figure 3 (splits: pipelines/protocol/SPLITS.md).
#
#   scripts/protocol.sh [SIZE] [STEP...]
#
# SIZE: `small` (default; finishes in about an hour on 2 cores: small pretrainings of 2000
# frames), `medium` (the full streamed pretraining recipe `pipelines/pretrain_stream.ron` per
# run, evaluated on 8 test sequences of 12 frames) or `full` (the streamed recipe and the
# paper's evaluation sizes: hours; resumable). STEP: `pretrain`, `validate`, `test`, `report` (default: all four), or
# `fixed` (only the test rows no validation choice touches, for the finished pretrainings) or
# `optimize` (only the direct-optimisation baseline).
#
# - pretrain: one pretraining per run r = 1..RUNS on the train split (seed r), into
#   OUT/pretrain/r<r>, unless PRETRAIN_ROOT names finished ones (PRETRAIN_ROOT/r<r>/checkpoints/
#   regressor.safetensors);
# - validate: the candidate settings on the validation split (seed 100 + r), into
#   OUT/validation/<evidence>/r<r>/<variant>; table: OUT/validation/paper_protocol.md;
# - test: the committed pipelines of pipelines/protocol/ (settings chosen on validation) on the
#   test split (seed 1000 + r), exact and detector-like evidence, into OUT/test/<evidence>/
#   r<r>/<stage>;
# - report: protocol-report over OUT/test (and OUT/validation): means and 95 % t-intervals over
#   runs, paired differences, failure analysis, Figure 3 with interval bands.
#
# Every stage persists in its folder; a rerun skips the stages whose summary.json exists, so an
# interrupted protocol continues where it stopped. Environment: OUT (default
# out/protocol/SIZE), BIN / REPORT (the graph-run / protocol-report binaries), PRETRAIN_ROOT,
# RUNS (number of runs; default 5 at medium, 3 otherwise), VAL_RUNS (validation runs, default
# 1), JOBS (1: one process at a time; default 2: the two evidence modes side by side), ONLY
# (validate: an extended regular expression; only the candidates whose name matches run, e.g.
# ONLY='_sgd_').
set -euo pipefail
cd "$(dirname "$0")/.."
SIZE=${1:-small}
[ $# -gt 0 ] && shift
STEPS=("$@")
[ ${#STEPS[@]} -eq 0 ] && STEPS=(pretrain validate test report)
BIN=${BIN:-target/release/graph-run}
REPORT=${REPORT:-target/release/protocol-report}
OUT=${OUT:-out/protocol/$SIZE}
P=pipelines/protocol

# Sizes. Pretraining: sequences x frames, epochs. Evaluation: sequences per run (test,
# validation), frames per sequence. Direct optimisation (the costliest baseline) runs on the
# first OPT_RUNS runs only: compute goes to more runs of the self-supervised rows.
case $SIZE in
  small) RUNS=${RUNS:-3} PRE_SEQS=200 PRE_FRAMES=10 PRE_EPOCHS=12 SEQS=4 VAL_SEQS=4 FRAMES=12 OPT_RUNS=1 OPT_ITERS=150 ;;
  medium) RUNS=${RUNS:-5} PRE_STREAM=1 SEQS=8 VAL_SEQS=4 FRAMES=12 OPT_RUNS=1 OPT_ITERS=150 ;;
  full) RUNS=${RUNS:-3} PRE_STREAM=1 SEQS=20 VAL_SEQS=10 FRAMES=30 OPT_RUNS=3 OPT_ITERS=300 ;;
  *) echo "protocol: unknown size $SIZE (small, medium or full)" >&2; exit 2 ;;
esac

if [ ! -x "$BIN" ] || [ ! -x "$REPORT" ]; then
  cargo build --release -q -p mocap-graph --bins
fi
if [ ! -d data/motion ]; then
  scripts/fetch_motion.sh
fi

# The Mix motion of a split: motion SPLIT (pipelines/protocol/motion.sh).
source $P/motion.sh

pre_dir() { echo "${PRETRAIN_ROOT:-$OUT/pretrain}/r$1"; }
ckpt() { echo "$(pre_dir "$1")/checkpoints/regressor.safetensors"; }
# A pretraining is finished when its summary exists (a running or interrupted streamed run
# already has a checkpoint, mid-schedule).
pretrained() { [ -f "$(pre_dir "$1")/summary.json" ] && [ -f "$(ckpt "$1")" ]; }

log() { echo "[$(date -u +%H:%M:%S)] $*"; }

pretrain() {
  [ -n "${PRETRAIN_ROOT:-}" ] && { log "pretrained networks from $PRETRAIN_ROOT"; return; }
  local r dir
  for r in $(seq 1 "$RUNS"); do
    dir=$OUT/pretrain/r$r
    if [ -f "$dir/summary.json" ]; then log "done: $dir"; continue; fi
    log "pretrain r$r"
    mkdir -p "$OUT/pretrain"
    if [ -n "${PRE_STREAM:-}" ]; then
      # The streamed recipe (its train split is SPLITS.md's); a rerun resumes its checkpoint.
      "$BIN" pipelines/pretrain_stream.ron --out "$dir" --quiet --set seed="$r" \
        > "$dir.log" 2>&1 || { log "FAILED: $dir.log"; return 1; }
    else
      "$BIN" $P/pretrain.ron --out "$dir" --quiet --set seed="$r" \
        --set data.sequences=$PRE_SEQS --set data.frames=$PRE_FRAMES --set schedule.epochs=$PRE_EPOCHS \
        --set "data.motion=$(motion Train)" > "$dir.log" 2>&1 || { log "FAILED: $dir.log"; return 1; }
    fi
  done
}

# stage SPLIT EVIDENCE RUN NAME FILE [graph-run args...]: one method on one split, once.
stage() {
  local split=$1 evid=$2 r=$3 name=$4 file=$5
  shift 5
  local dir=$OUT/$split/$evid/r$r/$name seed seqs clips ev=GroundTruth
  if [ -f "$dir/summary.json" ]; then log "done: $dir"; return 0; fi
  case $split in
    validation) seed=$((100 + r)) seqs=$VAL_SEQS clips=Validation ;;
    test) seed=$((1000 + r)) seqs=$SEQS clips=Test ;;
  esac
  [ "$evid" = detector ] && ev=Detector
  local extra=()
  if grep -q '"net": (kind: Regressor' "$file"; then
    if ! pretrained "$r"; then
      log "no finished pretraining for run $r: run the pretrain step"
      return 1
    fi
    extra+=(--set "net.checkpoint=\"$(ckpt "$r")\"")
  fi
  if grep -q '"teacher":' "$file"; then extra+=(--set "teacher.checkpoint=\"$(ckpt "$r")\""); fi
  mkdir -p "$(dirname "$dir")"
  log "$split $evid r$r $name"
  "$BIN" "$file" --out "$dir" --quiet --set seed=$seed --set data.sequences="$seqs" \
    --set data.frames=$FRAMES --set data.evidence=$ev --set "data.motion=$(motion $clips)" \
    "${extra[@]}" "$@" > "$dir.log" 2>&1 || { log "FAILED: $dir.log"; return 1; }
}

# The candidates compared on validation (VARIANTS below): name, file, overrides.
source $P/variants.sh

# both FUNCTION ARGS...: FUNCTION for the exact and the detector-like evidence, side by side
# when JOBS=2 (the default: two processes share the machine better than one), else in turn.
both() {
  local f=$1
  shift
  if [ "${JOBS:-2}" -ge 2 ]; then
    "$f" exact "$@" &
    local a=$!
    "$f" detector "$@" &
    local b=$!
    wait $a && wait $b
  else
    "$f" exact "$@" && "$f" detector "$@"
  fi
}

validate_mode() {
  local evid=$1 r v
  for r in $(seq 1 "${VAL_RUNS:-1}"); do
    stage validation "$evid" "$r" pretrained $P/evaluate.ron
    for v in "${VARIANTS[@]}"; do
      # shellcheck disable=SC2086
      set -- $v
      local name=$1 file=$2
      shift 2
      if [ -n "${ONLY:-}" ] && ! [[ $name =~ $ONLY ]]; then continue; fi
      local sets=()
      for kv in "$@"; do sets+=(--set "$kv"); done
      stage validation "$evid" "$r" "$name" "$P/$file" --set "name=\"$name\"" "${sets[@]}"
    done
  done
}

validate() {
  both validate_mode
  "$REPORT" "$OUT/validation" --size "$SIZE" --split validation \
    --commit "$(git rev-parse --short HEAD)" --command "scripts/protocol.sh $SIZE validate" > /dev/null
  log "validation table: $OUT/validation/paper_protocol.md"
}

# The test split of one evidence mode: the self-supervised rows first (each for every run); then the
# extra rows; the optimisation baseline last and on OPT_RUNS runs only.
test_mode() {
  local evid=$1 r st
  for st in pretrained:evaluate selfsup_kpt selfsup_kpt_seg selfsup_all; do
    for r in $(seq 1 "$RUNS"); do
      stage test "$evid" "$r" "${st%%:*}" "$P/${st##*:}.ron"
    done
  done
  for r in $(seq 1 "$RUNS"); do
    stage test "$evid" "$r" paper_all $P/paper_all.ron
    stage test "$evid" "$r" drift_all $P/drift_all.ron
    stage test "$evid" "$r" drift_prior_all $P/drift_prior_all.ron
  done
  for r in $(seq 1 "$OPT_RUNS"); do
    stage test "$evid" "$r" optimize $P/optimize.ron --set schedule.iterations=$OPT_ITERS
  done
}

test_split() { both test_mode; }

# Only the optimisation baseline (on OPT_RUNS runs).
optimize_mode() {
  local evid=$1 r
  for r in $(seq 1 "$OPT_RUNS"); do
    stage test "$evid" "$r" optimize $P/optimize.ron --set schedule.iterations=$OPT_ITERS
  done
}

# The test rows whose settings no validation choice touches (the pretrained network and the
# paper's method as published), for the runs whose pretraining is done: they can run while
# the validation step is still choosing the others.
fixed_mode() {
  local evid=$1 r
  for r in $(seq 1 "$RUNS"); do
    pretrained "$r" || continue
    stage test "$evid" "$r" pretrained $P/evaluate.ron
    stage test "$evid" "$r" paper_all $P/paper_all.ron
  done
}

report() {
  "$REPORT" "$OUT/test" --size "$SIZE" --split test --commit "$(git rev-parse --short HEAD)" \
    --command "scripts/protocol.sh $SIZE"
  log "report: $OUT/test/paper_protocol.md, failure.md, plots/"
}

for s in "${STEPS[@]}"; do
  case $s in
    pretrain) pretrain ;;
    validate) validate ;;
    test) test_split ;;
    fixed) both fixed_mode ;;
    optimize) both optimize_mode ;;
    report) report ;;
    *) echo "protocol: unknown step $s" >&2; exit 2 ;;
  esac
done
