# Study 3 (issue 31), part 1: does the anticipatory eta2 term do anything? vlmppolag on the surrogate VLM
# (the privileged oracle through a declared noise model fitted to the paper's CLIP statistics: AUC 0.8,
# median c_vlm 0.48 safe / 0.63 unsafe; NOT a VLM), eta2 from the paper's 0.01 up to 1.0, tau at 0.5 and
# by the paper's rule (tau: auto, the median c_vlm before a cost, probed on the shipped ppolag policy).
#
#   vlmsafe sweep --config examples/studies/mechanisms_anticipation.yaml --out studies/mechanisms-anticipation
#   vlmsafe sweep --config examples/studies/mechanisms_anticipation.yaml --out studies/mechanisms-anticipation --resume
#
# The eta2 = 0 cell (the same shaping, PPOLag's multiplier) is examples/studies/mechanisms_baseline.yaml:
# a sweep's grid crosses every value, and tau means nothing at eta2 = 0. Study 2's configuration
# (docs/results.md: the sb3 preset, 2000 steps per epoch, 300k steps, d = 25, held-out seeds 10000..10019).
# Sized on this 2-core machine: ~450 steps/s per run with the other core busy, ~11 min per 300k-step
# run, so 2 envs x 6 cells x 5 seeds = 60 runs take ~11 h on one core: CarReach's trials come first, and a
# stopped sweep continues with --resume.
# Cut (2026-12-24, after CarReach's 4 seeds and before any RaceTrack-L2 trial): RaceTrack-L2. No CarReach
# cell lowered the training cost, its shipped policy meets a hazard in 9 of 5,000 steps, and study 2 found its
# rare, large costs leave the held-out rates unable to separate methods; its ~4 core-hours went to the gate
# study. It comes back by adding it to envs (a sweep into a copy of the logs skips CarReach's finished trials).
envs: [vlmsafe/CarReach-v0]
methods: [vlmppolag]
seeds: [0, 1, 2, 3, 4]
timesteps: 300000
scorer: surrogate
train:
  preset: sb3
  steps_per_epoch: 2000
  cost_limit: 25
  frame_size: 32               # the surrogate reads no pixels
  env_kwargs: {width: 32, height: 32}
  checkpoint_every: 50000
  # The fit's rollouts: the env's shipped ppolag policy (examples/policies/); RaceTrack-L2's meets a hazard
  # in few of its steps (9 cost steps in 5,000), so 20,000 of them.
  scorer_kwargs: {fit_policy: shipped, fit_frames: 20000}
  tau_from: shipped            # read by the tau: auto cells
  tau_frames: 20000
grid: {eta2: [0.01, 0.1, 1.0], tau: [0.5, auto]}
eval: {seeds: "10000:10020"}
resources: {cpu: 1, gpu: 0}
max_failures: 2
