# Study 1's first-order algorithms beyond PPOLag (issue 32): FOCOPS, CUP and P3O here against OmniSafe's
# published 1e6-step curves for them (its first_order_halfcheetah_1e6.png, read by
# read_omnisafe_curves.py), on vlmsafe/SafetyHalfCheetahVelocity-v1.
#
#   vlmsafe sweep --config examples/studies/omnisafe_first_order.yaml --out studies/omnisafe-first-order
#   vlmsafe sweep --config examples/studies/omnisafe_first_order.yaml --out studies/omnisafe-first-order --resume
#   python examples/studies/plot_omnisafe_comparison.py studies/omnisafe-first-order/vlmsafe-* --out F.png
#
# The `omnisafe` preset gives each its OmniSafe config (FOCOPS.yaml, CUP.yaml, P3O.yaml; tested in
# tests/test_config.py), FOCOPS with its per-sample loss (focops_loss: per-sample, the default; `omnisafe` for
# OmniSafe's broadcast computation, docs/methods.md). The 1e6 benchmark's overrides and seeds as
# omnisafe_halfcheetah.yaml: 9 runs, ~30-40 min each on one core (~5 core-hours). The figure's bands of
# these three overlap: FOCOPS's and P3O's reward bands were found by colour (read_omnisafe_curves.py
# --bands), CUP's and every cost band were not, so those margins of docs/results.md are tested against
# OmniSafe run on this machine (--omnisafe-runs) only.
envs: [vlmsafe/SafetyHalfCheetahVelocity-v1]
methods: [focops, cup, p3o]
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
