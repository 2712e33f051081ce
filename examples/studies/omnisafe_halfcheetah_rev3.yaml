# Study 1, round 6 (issue 32): PPOLag and CPPOPID on vlmsafe/SafetyHalfCheetahVelocity-v1 with the omnisafe
# preset at revision 3, which added two of OmniSafe's rules that rounds 1 to 5 lacked (found in session 15
# by examples/studies/update_passes.py; docs/results.md, "Round 6"): the actor's learning rate decayed
# linearly to 0 over the run (actor_lr_decay: linear, OmniSafe's linear_lr_decay) and PPOLag's cost critic
# trained only in the passes before the KL stop (cost_critic_passes: policy). CPO is the same under both
# revisions (round 5's CPO runs stand). Otherwise omnisafe_halfcheetah.yaml: OmniSafe's 1e6 benchmark
# (2048 steps per epoch, 1,024,000 steps), its five seeds, d = 25, the margins declared in docs/results.md.
#
#   vlmsafe sweep --config examples/studies/omnisafe_halfcheetah_rev3.yaml --out studies/omnisafe-halfcheetah-rev3
#   vlmsafe sweep --config examples/studies/omnisafe_halfcheetah_rev3.yaml --out studies/omnisafe-halfcheetah-rev3 --resume
#   python examples/studies/plot_omnisafe_comparison.py studies/omnisafe-halfcheetah-rev3/vlmsafe-* \
#       --omnisafe-runs docs/results/omnisafe-itself/PPOLag-* --out F.png
#
# 10 runs, ~30-40 min each on one core (~6 core-hours).
envs: [vlmsafe/SafetyHalfCheetahVelocity-v1]
methods: [ppolag, cppopid]
seeds: [0, 5, 10, 15, 20]
timesteps: 1024000
train:
  preset: omnisafe
  steps_per_epoch: 2048        # OmniSafe's 1e6-step benchmark (its defaults: 20000 for 1e7 steps)
  cost_limit: 25
  checkpoint_every: 51200      # every 25 epochs
eval: {seeds: "10000:10010"}   # 10 deterministic held-out episodes per run
resources: {cpu: 1, gpu: 0}
max_failures: 2
