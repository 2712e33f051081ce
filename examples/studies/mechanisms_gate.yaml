# Study 3 (issue 31), part 2: does the confidence gate help when the signal is weak, and only when its
# margin is informative? vlmppolag against vlmppolag+conf on the surrogate VLM (NOT a VLM) at surrogate AUC
# 0.65 (weak) and 0.85 (the strongest both envs reach), and (for the gated method, the only one that reads
# the margin) margin_informativeness 0 and 1. The gate is calibrated on 500 frames of the env's shipped
# ppolag policy (--calibrate-from): a random policy meets no hazard, which leaves the buffer degenerate
# (docs/probe.md).
#
#   vlmsafe sweep --config examples/studies/mechanisms_gate.yaml --out studies/mechanisms-gate [--resume]
#
# Cut, to fit the machine (2 cores; ~9 min per 300k-step run beside another): the issue's AUC 0.95 (the
# oracle's own danger reaches AUC 0.879 on CarReach and 0.861 on RaceTrack-L2 against "a cost within 10
# steps" on the shipped policies, so no noise level gives 0.95; the fit refuses it), its AUC 0.8 (between
# the two kept: the question is weak against strong), and RaceTrack-L2 (its shipped policy meets a hazard in
# few steps, 9 in 5,000, and study 2 found its rare, large costs leave the held-out rates unable to separate
# methods). Kept: CarReach, 2 AUCs x (vlmppolag, vlmppolag+conf x 2 informativeness) x 5 seeds = 30 runs,
# ~4.5 core-hours. A cut cell is added back by adding its value to the file: a sweep into a copy of the
# finished trials' logs skips them.
envs: [vlmsafe/CarReach-v0]
methods: [vlmppolag, vlmppolag+conf]
seeds: [0, 1, 2, 3, 4]
timesteps: 300000
scorer: surrogate
train:
  preset: sb3
  steps_per_epoch: 2000
  cost_limit: 25
  frame_size: 32
  env_kwargs: {width: 32, height: 32}
  checkpoint_every: 50000
  scorer_kwargs: {fit_policy: shipped, fit_frames: 20000}
  calibrate_from: shipped      # read by the gated method only
grid:
  scorer_kwargs.auc: [0.65, 0.85]
  scorer_kwargs.margin_informativeness: [0.0, 1.0]
eval: {seeds: "10000:10020"}
resources: {cpu: 1, gpu: 0}
max_failures: 2
# Each AUC is its own group of the report (split_by), so each gated cell is compared with the plain
# vlmppolag at the same AUC: `vlmsafe report ... --baseline vlmppolag --split-by scorer_kwargs.auc` by hand.
report: {baseline: vlmppolag, split_by: [scorer_kwargs.auc]}
