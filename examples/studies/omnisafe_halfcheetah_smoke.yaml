# The smoke variant of omnisafe_halfcheetah.yaml: the same methods, preset and env, cut to seconds
# (tests/test_studies.py runs it end to end so the study file keeps working).
#
#   vlmsafe sweep --config examples/studies/omnisafe_halfcheetah_smoke.yaml --out /tmp/omnisafe-smoke
envs: [vlmsafe/SafetyHalfCheetahVelocity-v1]
methods: [ppolag, cpo, cppopid]
seeds: [0]
timesteps: 256
train:
  preset: omnisafe-rev2        # the omnisafe preset before revision 3 (below)
  steps_per_epoch: 128
  env_kwargs: {max_episode_steps: 50}
  cost_limit: 25
eval: {seeds: "10000:10002"}
resources: {cpu: 1, gpu: 0}
max_failures: 0
