# The protocol's Mix motion, sourced by scripts/protocol.sh and scripts/pretrain_eval.sh:
# `motion SPLIT [FRACTION]` prints the RON value of `SyntheticSequences(motion: ...)` for a split
# (Train, Validation or Test) with the clip lists of SPLITS.md, mocap with probability FRACTION
# (default 0.5), else procedural.
motion() {
  echo "Mix(mocap: (dir: \"data/motion\", split: $1, explicit_split: (train: [\"humanoid3d_backflip\", \"humanoid3d_cartwheel\", \"humanoid3d_crawl\", \"humanoid3d_dance_b\", \"humanoid3d_getup_faceup\", \"humanoid3d_jump\", \"humanoid3d_kick\", \"humanoid3d_roll\", \"humanoid3d_spin\", \"humanoid3d_walk\"], validation: [\"01_01\", \"humanoid3d_punch\", \"humanoid3d_run\"], test: [\"humanoid3d_dance_a\", \"humanoid3d_getup_facedown\", \"humanoid3d_spinkick\"])), fraction: ${2:-0.5})"
}
