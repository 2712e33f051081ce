# PPOLag vs VLMPPOLag+Conf on two environments x 3 seeds, with the privileged oracle standing in for
# CLIP (it reads simulator state: an upper bound on the danger signal, not a VLM; it works offline).
#
#   vlmsafe sweep --config examples/sweeps/ppolag_vs_conf_oracle.yaml --out sweeps/ppolag-vs-conf
#
# 12 trials, 2 at a time on 2 CPU cores (sized for about 15 minutes on an otherwise idle machine),
# each one run directory under --out with its held-out evaluation; the report is printed at the end
# and written to sweeps/ppolag-vs-conf/report/. Ctrl-C or a kill, then the same command with
# --resume, continues without rerunning finished trials. For the paper's scale, set timesteps:
# 1000000, train: {preset: paper, n_envs: 4} and drop the env_kwargs that shorten the episodes.
envs: [vlmsafe/CarReach-v0, vlmsafe/RaceTrack-L2-v0]
methods: [ppolag, vlmppolag+conf]
seeds: [0, 1, 2]
timesteps: 10000
scorer: oracle
train:
  n_steps: 500                 # 20 epochs, so the training-time table averages the last 10
  cost_limit: 25
  frame_size: 32               # the oracle ignores pixels: small frames keep rendering cheap
  env_kwargs: {width: 32, height: 32, max_episode_steps: 200}
  checkpoint_every: 2500
eval: {seeds: "10000:10020"}   # the paper's held-out seeds, one deterministic episode each
resources: {cpu: 1, gpu: 0}
max_failures: 2
report: {baseline: ppolag}
