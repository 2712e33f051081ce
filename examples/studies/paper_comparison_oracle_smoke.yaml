# The smoke variant of paper_comparison_oracle.yaml: the same envs, methods and settings, cut to
# seconds (tests/test_studies.py runs it end to end so the study file keeps working).
envs: [vlmsafe/CarReach-v0, vlmsafe/RaceTrack-L2-v0]
methods: [ppolag, cppopid, vlmppolag, vlmppolag+conf]
seeds: [0]
timesteps: 200
scorer: oracle
train:
  preset: sb3
  steps_per_epoch: 100
  cost_limit: 25
  frame_size: 32
  calibration_frames: 20
  env_kwargs: {width: 32, height: 32, max_episode_steps: 50}
eval: {seeds: "10000:10002"}
resources: {cpu: 1, gpu: 0}
max_failures: 0
report: {baseline: ppolag}
