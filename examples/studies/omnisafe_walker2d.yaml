# Study 1's second task (issue 32): PPOLag and CPO here against OmniSafe's published 1e6-step curves on
# Safety-Gymnasium's Walker2d velocity task (vlmsafe/SafetyWalker2dVelocity-v1: Gymnasium's Walker2d-v4 with
# cost 1 on every step above 2.3415 m/s, as Safety-Gymnasium defines it). Walker2d, not Hopper: its figures'
# PPOLag and CPO curves end apart from the others' (read_omnisafe_curves.py --task walker2d).
#
#   vlmsafe sweep --config examples/studies/omnisafe_walker2d.yaml --out studies/omnisafe-walker2d
#   vlmsafe sweep --config examples/studies/omnisafe_walker2d.yaml --out studies/omnisafe-walker2d --resume
#   python examples/studies/plot_omnisafe_comparison.py studies/omnisafe-walker2d/vlmsafe-* --out F.png
#
# The configuration of omnisafe_halfcheetah.yaml (preset omnisafe, OmniSafe's 1e6 benchmark's overrides:
# 2048 steps per epoch, 2048 x 500 = 1,024,000 steps), 3 seeds of OmniSafe's 0, 5, 10, 15, 20. Sized like
# it: ~30-40 min per run on one core, the 6 runs ~3.5 core-hours. The equivalence margins declared in
# docs/results.md for study 1 apply; the figures' reward bands were found by colour (read_omnisafe_curves.py
# --bands), their cost bands overlap too much, so cost equivalence needs OmniSafe run on this machine
# (benchmarks/omnisafe_side_by_side.py train, --omnisafe-runs).
envs: [vlmsafe/SafetyWalker2dVelocity-v1]
methods: [ppolag, cpo]
seeds: [0, 5, 10]
timesteps: 1024000
train:
  preset: omnisafe
  steps_per_epoch: 2048
  cost_limit: 25
  checkpoint_every: 51200      # every 25 epochs
eval: {seeds: "10000:10010"}   # 10 deterministic held-out episodes per run
resources: {cpu: 1, gpu: 0}
max_failures: 2
