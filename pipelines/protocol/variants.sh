# The candidates scripts/protocol.sh compares on the validation split (sourced by it): one
# string per candidate, "NAME FILE OVERRIDE...", each override a graph-run `--set PATH=VALUE`
# (no spaces inside a value). Every candidate runs on validation runs 1..VAL_RUNS, exact and
# detector-like evidence. `i100p4`: the paper's schedule as published here (100 Adam steps of 4
# frame pairs); `i200p2`: more, cheaper steps at the same cost (200 steps of 2 pairs).
VARIANTS=(
  # Keypoints alone: the two schedules.
  "kpt_i100p4 selfsup_kpt.ron schedule.iterations=100 schedule.pairs_per_batch=4"
  "kpt_i200p2 selfsup_kpt.ron schedule.iterations=200 schedule.pairs_per_batch=2"
  # Segmentation: the paper's weight 20; weight 10 with the truncated (robust) Chamfer at 8 px.
  "seg_w20_i100p4 selfsup_kpt_seg.ron schedule.iterations=100 schedule.pairs_per_batch=4 seg.weight=20.0"
  "seg_w10_trunc8_i200p2 selfsup_kpt_seg.ron schedule.iterations=200 schedule.pairs_per_batch=2 seg.weight=10.0 seg.truncate=Some(8.0)"
  # Motion: the paper's L1 at weight 10 (with seg 20: the method as published); L1 at 0.5 and
  # Huber (1 px) at weight 2, both with the truncated Chamfer.
  "all_w20_m10_i100p4 selfsup_all.ron schedule.iterations=100 schedule.pairs_per_batch=4 seg.weight=20.0 motion.weight=10.0"
  "all_trunc8_m0.5_i200p2 selfsup_all.ron schedule.iterations=200 schedule.pairs_per_batch=2 seg.weight=10.0 seg.truncate=Some(8.0) motion.weight=0.5"
  "all_trunc8_huber1_m2_i200p2 selfsup_all.ron schedule.iterations=200 schedule.pairs_per_batch=2 seg.weight=10.0 seg.truncate=Some(8.0) motion.weight=2.0 motion.penalty=Huber(1.0)"
  # The optimiser: the paper's plain gradient descent (SGD, momentum 0) in place of Adam for the
  # kpt+seg+motion choice above, at rates RATE (SGD's step is rate x gradient, so its rates are
  # not Adam's 1e-4: 1e-5 diverged within 20 steps on one validation sequence); names
  # `all_..._sgd_RATE`.
  "all_trunc8_huber1_m2_i200p2_sgd_3e-7 selfsup_all.ron schedule.iterations=200 schedule.pairs_per_batch=2 seg.weight=10.0 seg.truncate=Some(8.0) motion.weight=2.0 motion.penalty=Huber(1.0) schedule.optimizer=Sgd(momentum:0.0) schedule.learning_rate=3e-7"
  "all_trunc8_huber1_m2_i200p2_sgd_1e-6 selfsup_all.ron schedule.iterations=200 schedule.pairs_per_batch=2 seg.weight=10.0 seg.truncate=Some(8.0) motion.weight=2.0 motion.penalty=Huber(1.0) schedule.optimizer=Sgd(momentum:0.0) schedule.learning_rate=1e-6"
  "all_trunc8_huber1_m2_i200p2_sgd_3e-6 selfsup_all.ron schedule.iterations=200 schedule.pairs_per_batch=2 seg.weight=10.0 seg.truncate=Some(8.0) motion.weight=2.0 motion.penalty=Huber(1.0) schedule.optimizer=Sgd(momentum:0.0) schedule.learning_rate=3e-6"
  "all_trunc8_huber1_m2_i200p2_sgd_6e-6 selfsup_all.ron schedule.iterations=200 schedule.pairs_per_batch=2 seg.weight=10.0 seg.truncate=Some(8.0) motion.weight=2.0 motion.penalty=Huber(1.0) schedule.optimizer=Sgd(momentum:0.0) schedule.learning_rate=6e-6"
  # Heavy-ball momentum 0.9 (a step of about rate / (1 - 0.9) x gradient once it builds up).
  "all_trunc8_huber1_m2_i200p2_sgdm0.9_1e-7 selfsup_all.ron schedule.iterations=200 schedule.pairs_per_batch=2 seg.weight=10.0 seg.truncate=Some(8.0) motion.weight=2.0 motion.penalty=Huber(1.0) schedule.optimizer=Sgd(momentum:0.9) schedule.learning_rate=1e-7"
  "all_trunc8_huber1_m2_i200p2_sgdm0.9_3e-7 selfsup_all.ron schedule.iterations=200 schedule.pairs_per_batch=2 seg.weight=10.0 seg.truncate=Some(8.0) motion.weight=2.0 motion.penalty=Huber(1.0) schedule.optimizer=Sgd(momentum:0.9) schedule.learning_rate=3e-7"
  # A 10x lower rate for each loss set (added when the full-size pretrained network, size
  # medium, got worse under every candidate above at 1e-4).
  "kpt_i100p4_lr1e-5 selfsup_kpt.ron schedule.iterations=100 schedule.pairs_per_batch=4 schedule.learning_rate=1e-5"
  "seg_w10_trunc8_i200p2_lr1e-5 selfsup_kpt_seg.ron schedule.iterations=200 schedule.pairs_per_batch=2 seg.weight=10.0 seg.truncate=Some(8.0) schedule.learning_rate=1e-5"
  "all_trunc8_huber1_m2_i200p2_lr1e-5 selfsup_all.ron schedule.iterations=200 schedule.pairs_per_batch=2 seg.weight=10.0 seg.truncate=Some(8.0) motion.weight=2.0 motion.penalty=Huber(1.0) schedule.learning_rate=1e-5"
  # Beyond the paper: the anchor to the teacher's predictions and temporal smoothness on top.
  # (Its base is the kpt+seg+motion candidate validation picked: Huber motion at weight 2.)
  "drift_a0.1_s1_i200p2 drift_all.ron schedule.iterations=200 schedule.pairs_per_batch=2 seg.weight=10.0 seg.truncate=Some(8.0) motion.weight=2.0 motion.penalty=Huber(1.0) anchor.weight=0.1 smooth.weight=1.0"
  # Stronger anchors (added with the lower rates above, for the same reason).
  "drift_a1_s1_i200p2 drift_all.ron schedule.iterations=200 schedule.pairs_per_batch=2 seg.weight=10.0 seg.truncate=Some(8.0) motion.weight=2.0 motion.penalty=Huber(1.0) anchor.weight=1.0 smooth.weight=1.0"
  "drift_a10_s1_i200p2 drift_all.ron schedule.iterations=200 schedule.pairs_per_batch=2 seg.weight=10.0 seg.truncate=Some(8.0) motion.weight=2.0 motion.penalty=Huber(1.0) anchor.weight=10.0 smooth.weight=1.0"
  # A linear warm-up of the rate over the first 50 of 200 steps (added when Figure 3 showed the
  # error rising over Adam's first ~30 steps and falling back after), for each loss set.
  "kpt_i200p2_warm50 selfsup_kpt.ron schedule.iterations=200 schedule.pairs_per_batch=2 schedule.warmup=50"
  "seg_w10_trunc8_i200p2_warm50 selfsup_kpt_seg.ron schedule.iterations=200 schedule.pairs_per_batch=2 seg.weight=10.0 seg.truncate=Some(8.0) schedule.warmup=50"
  "all_trunc8_m0.5_i200p2_warm50 selfsup_all.ron schedule.iterations=200 schedule.pairs_per_batch=2 seg.weight=10.0 seg.truncate=Some(8.0) motion.weight=0.5 schedule.warmup=50"
  # The anchor and the smoothness comparing rotations as matrices (added with the 6D rotation
  # output, whose angles are read off a matrix: their differences jump at side-on bodies).
  "drift_a1_s1_i200p2_matrix drift_all.ron schedule.iterations=200 schedule.pairs_per_batch=2 seg.weight=10.0 seg.truncate=Some(8.0) motion.weight=2.0 motion.penalty=Huber(1.0) anchor.weight=1.0 smooth.weight=1.0 anchor.rotation=Matrix smooth.rotation=Matrix"
  "drift_a10_s1_i200p2_matrix drift_all.ron schedule.iterations=200 schedule.pairs_per_batch=2 seg.weight=10.0 seg.truncate=Some(8.0) motion.weight=2.0 motion.penalty=Huber(1.0) anchor.weight=10.0 smooth.weight=1.0 anchor.rotation=Matrix smooth.rotation=Matrix"
  # Beyond the paper: SMPLify's pose prior (8 Gaussians fitted on the train clips' poses) on
  # the kpt+seg+motion choice, at three weights.
  "prior_w1_i200p2 prior_all.ron schedule.iterations=200 schedule.pairs_per_batch=2 prior.weight=1.0"
  "prior_w0.01_i200p2 prior_all.ron schedule.iterations=200 schedule.pairs_per_batch=2 prior.weight=0.01"
  "prior_w0.1_i200p2 prior_all.ron schedule.iterations=200 schedule.pairs_per_batch=2 prior.weight=0.1"
  # The prior on top of the committed anchor row (added when the prior alone helped only
  # detector-like evidence).
  "drift_prior_w0.01_i200p2 drift_prior_all.ron schedule.iterations=200 schedule.pairs_per_batch=2 prior.weight=0.01"
  "drift_prior_w0.1_i200p2 drift_prior_all.ron schedule.iterations=200 schedule.pairs_per_batch=2 prior.weight=0.1"
)
