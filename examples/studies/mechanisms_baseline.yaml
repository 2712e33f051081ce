# Study 3 (issue 31), the eta2 = 0 cell of mechanisms_anticipation.yaml: vlmppolag with eta2 = 0, the same
# VLM reward shaping with PPOLag's multiplier, on the same surrogate VLM and configuration.
#
#   vlmsafe sweep --config examples/studies/mechanisms_baseline.yaml --out studies/mechanisms-baseline [--resume]
#   vlmsafe report studies/mechanisms-baseline/vlmsafe-* studies/mechanisms-anticipation/vlmsafe-* --out reports/mechanisms
# RaceTrack-L2 is cut, as in mechanisms_anticipation.yaml (its comment says why).
envs: [vlmsafe/CarReach-v0]
methods: [vlmppolag]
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
  eta2: 0.0
eval: {seeds: "10000:10020"}
resources: {cpu: 1, gpu: 0}
max_failures: 2
