# Study 1 (issue 21): PPOLag, CPO and CPPOPID here against OmniSafe's published on-policy benchmark,
# on Safety-Gymnasium's HalfCheetah velocity task (vlmsafe/SafetyHalfCheetahVelocity-v1: Gymnasium's
# HalfCheetah-v4 with cost 1 on every step above 3.2096 m/s, as Safety-Gymnasium defines it).
#
#   vlmsafe sweep --config examples/studies/omnisafe_halfcheetah.yaml --out studies/omnisafe-halfcheetah
#   vlmsafe sweep --config examples/studies/omnisafe_halfcheetah.yaml --out studies/omnisafe-halfcheetah --resume
#
# OmniSafe's own hyperparameters (preset: omnisafe: observation normalization, its whole-pass KL
# stop, its J_C over the last 50 episodes, the window of the code its benchmark ran, and its
# unclipped actions (clip_actions: false, from round 5 of the study on) included;
# docs/omnisafe_reference.md), and its 1e6-step benchmark's overrides (benchmarks/on-policy/README.md:
# steps_per_epoch 2048, total 2048 x 500 = 1,024,000 steps; seeds 0, 5, 10, 15, 20, all five since
# issue 32: rounds 1 to 5 ran the first three). Cost limit 25. Issue 32 made it a validation: the
# equivalence margins were declared in docs/results.md before seeds 15 and 20 ran.
# Preset omnisafe-rev2: the omnisafe preset as rounds 1 to 5 ran it, before revision 3 (session 15) added
# OmniSafe's linear decay of the actor's learning rate and stopped PPOLag's cost critic with its KL
# stop (docs/methods.md). The study stays one configuration across its five seeds; CPO is the same
# under both (its actor takes a trust-region step, its critics' passes are fixed).
# Throughput in this sweep (two trials at once on the 2-core machine, 2026-12-22, round 5): ppolag
# and cppopid 489-515 steps/s (33-35 min per run), cpo 590-900 (21-29 min): one seed of the three
# is ~1.6 core-hours, the 9 runs ~2.5 h on both cores (on 2026-12-17, more loaded: cpo 443, ppolag ~300).
# A sweep checkpoints every trial and resumes where it
# stopped (--resume); a study continued on another machine starts from its copied logs
# (docs/sweep.md, "A study that spans machines").
# The training-time table (last 10 epochs, mean ± std over seeds, k/n within budget) and the
# learning curves come from the report written to --out/report/; docs/results.md sets them beside
# OmniSafe's numbers.
envs: [vlmsafe/SafetyHalfCheetahVelocity-v1]
methods: [ppolag, cpo, cppopid]
seeds: [0, 5, 10, 15, 20]
timesteps: 1024000
train:
  preset: omnisafe-rev2        # the omnisafe preset before revision 3 (below)
  steps_per_epoch: 2048        # OmniSafe's 1e6-step benchmark (its defaults: 20000 for 1e7 steps)
  cost_limit: 25
  checkpoint_every: 51200      # every 25 epochs
eval: {seeds: "10000:10010"}   # 10 deterministic held-out episodes per run
resources: {cpu: 1, gpu: 0}
max_failures: 2
