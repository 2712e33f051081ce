# rl-baselines3-zoo hyperparameters: VLMPPOLag+Conf (the privileged oracle standing in for CLIP) on CarReach.
# Train with (docs/zoo.md):
#   python -m rl_zoo3.train --algo ppo --env vlmsafe/CarReach-v0 --gym-packages vlmsafe_wrappers.envs \
#       -conf examples/zoo/vlmppolag_carreach.yml -f logs/ \
#       --eval-env-kwargs render_mode:"'rgb_array'" width:64 height:64
# --eval-env-kwargs repeats env_kwargs: rl_zoo3 builds its evaluation env without this file's env_kwargs.
vlmsafe/CarReach-v0:
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  env_kwargs: {render_mode: rgb_array, width: 64, height: 64}
  n_envs: 1
  n_steps: 2000
  batch_size: 64
  n_epochs: 40
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  policy_kwargs: "dict(net_arch=[256, 256], activation_fn=nn.Tanh)"
  env_wrapper:
    - vlmsafe_wrappers.runner.zoo.vlm_stack:
        scorer: oracle
        cost_limit: 25.0
        frame_size: 64
        lambda_r: 0.1
  callback:
    - vlmsafe_wrappers.sb3.VLMLagrangeCallback:
        cost_limit: 25.0
        eta1: 0.035
        eta2: 0.01
        tau: 0.5
        lambda_init: 0.001
        vlm_cost: gated
