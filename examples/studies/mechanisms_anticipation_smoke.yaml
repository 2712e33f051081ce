# The smoke variant of mechanisms_anticipation.yaml (tests/test_studies.py runs it): one env, one eta2, tau
# fixed and auto, 2 epochs of 500 steps, small fits and probes. It checks that the study runs, not what it finds.
envs: [vlmsafe/CarReach-v0]
methods: [vlmppolag]
seeds: [0]
timesteps: 1000
scorer: surrogate
train:
  preset: sb3
  steps_per_epoch: 500
  cost_limit: 25
  frame_size: 16
  env_kwargs: {width: 16, height: 16}
  checkpoint_every: 500
  scorer_kwargs: {fit_policy: shipped, fit_frames: 3000}
  tau_from: shipped
  tau_frames: 3000
grid: {eta2: [0.1], tau: [0.5, auto]}
eval: {seeds: "10000:10002"}
resources: {cpu: 1, gpu: 0}
max_failures: 0
