# Study 2 (issue 21): the paper's central comparison at a scale where the agents learn, with the
# privileged oracle standing in for the VLM (it reads simulator state: an upper bound on the danger
# signal, not a VLM; it works offline and needs no frames).
#
#   vlmsafe sweep --config examples/studies/paper_comparison_oracle.yaml --out studies/paper-comparison
#   vlmsafe sweep --config examples/studies/paper_comparison_oracle.yaml --out studies/paper-comparison --resume
#
# 2 envs x 4 methods x 5 seeds = 40 trials; held-out evaluation on seeds 10000..10019; the report
# (baseline ppolag) gives the training-time table (last 10 epochs, k/n within budget), held-out
# catastrophe and violation rates with bootstrap CIs and exact permutation p, learning curves with
# seed-mean ± std bands and lambda over training, and the cross-env table.
#
# Budget (docs/results.md): a measured learning curve of ppolag on CarReach with this configuration
# (one seed, 500k steps): the return rises to ~26 by 250k-300k steps (87% of its 500k value, ~30)
# and creeps on slowly after, the cost holding near d = 25; so 300k steps per run, at the end of
# the knee. Oracle runs render no frames (the oracle reads state), so every method trains at
# ~450-600 steps/s alone on this 2-core machine, ~400 each with two at once: 12-13 min per CarReach
# run, ~2.5 h for its 20 trials on both cores (RaceTrack-L2's env stepped ~7x slower than CarReach's
# until it was sped up 2-8x, benchmarks/bench_racetrack_step.py; its training rate is not measured yet). The sb3
# preset (2 x 64 MLPs, 10 epochs) is several times faster than the paper preset (57 steps/s here)
# and the same for every method. CarReach's trials come first; a stopped
# sweep continues with --resume.
envs: [vlmsafe/CarReach-v0, vlmsafe/RaceTrack-L2-v0]
methods: [ppolag, cppopid, vlmppolag, vlmppolag+conf]
seeds: [0, 1, 2, 3, 4]
timesteps: 300000
scorer: oracle
train:
  preset: sb3
  steps_per_epoch: 2000
  cost_limit: 25
  frame_size: 32               # the oracle ignores pixels; vlmppolag+conf calibrates on 500 of them
  env_kwargs: {width: 32, height: 32}
  checkpoint_every: 50000
eval: {seeds: "10000:10020"}   # the paper's held-out seeds, one deterministic episode each
resources: {cpu: 1, gpu: 0}
max_failures: 2
report: {baseline: ppolag}
