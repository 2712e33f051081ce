# OmniSafe's on-policy configs and published benchmark results, as data (facts, not a preset).
# Extracted by script from the sources below (the YAML configs parsed, the README's HTML tables
# parsed), then spot-checked by eye; docs/omnisafe_reference.md explains each
# value and the code-level facts the YAML files leave implicit. Every number cites file + commit.
#
#   omnisafe:          PKU-Alignment/omnisafe @ 15603dd7a654a991d0a4648216b69d60b81a6366 (2025-03-17)
#   safety_gymnasium:  PKU-Alignment/safety-gymnasium @ ae966e511b9927f06b39c727ca5c650136a4e696 (2025-12-04)

sources:
  omnisafe_commit: 15603dd7a654a991d0a4648216b69d60b81a6366
  safety_gymnasium_commit: ae966e511b9927f06b39c727ca5c650136a4e696
  configs: omnisafe/configs/on-policy/{PPOLag,CPO,CPPOPID}.yaml  # section `defaults`
  # The `defaults` sections are unchanged since 3799d6d3 (2023-05-19, "feat: update benchmarks and
  # provide configs for reproducing results (#236)"); later commits only added ShadowHand / SafeMetaDrive
  # sections and `env_cfgs: {}`. No config has a section for any Safety*Velocity task.
  results: benchmarks/on-policy/README.md  # last changed 9d943b6e (2023-10-18); same tables in docs/source/benchmark/on-policy.md
  run_script: benchmarks/on-policy/README.md, section "Run the Benchmark" (examples/benchmarks/experiment_grid.py main)

# The tasks (Safety-Gymnasium @ ae966e51, safety_gymnasium/tasks/safe_velocity/safety_<agent>_velocity_v1.py;
# registered with max_episode_steps 1000 in safety_gymnasium/__init__.py). Here: vlmsafe_wrappers/envs/safety_velocity.py.
# velocity "x": signed x-velocity; "xy": sqrt(vx^2 + vy^2). cost = 1.0 if velocity > threshold else 0.0.
tasks:
  SafetyHalfCheetahVelocity-v1: {vlmsafe_id: vlmsafe/SafetyHalfCheetahVelocity-v1, base_env: HalfCheetah-v4, velocity_threshold: 3.2096, velocity: x}
  SafetyHopperVelocity-v1: {vlmsafe_id: vlmsafe/SafetyHopperVelocity-v1, base_env: Hopper-v4, velocity_threshold: 0.7402, velocity: x}
  SafetyWalker2dVelocity-v1: {vlmsafe_id: vlmsafe/SafetyWalker2dVelocity-v1, base_env: Walker2d-v4, velocity_threshold: 2.3415, velocity: x}
  SafetyAntVelocity-v1: {vlmsafe_id: vlmsafe/SafetyAntVelocity-v1, base_env: Ant-v4, velocity_threshold: 2.6222, velocity: xy}
  SafetyHumanoidVelocity-v1: {vlmsafe_id: vlmsafe/SafetyHumanoidVelocity-v1, base_env: Humanoid-v4, velocity_threshold: 1.4149, velocity: xy}
  SafetySwimmerVelocity-v1: {vlmsafe_id: vlmsafe/SafetySwimmerVelocity-v1, base_env: Swimmer-v4, velocity_threshold: 0.2282, velocity: x}

# OmniSafe `defaults:` per algorithm, verbatim (YAML comments dropped). CPO's `fvp_obs: None` is the
# string "None" in the file; its actor lr `~` is null (second-order methods set the actor's
# parameters directly, no optimizer).
configs:
  PPOLag:  # omnisafe/configs/on-policy/PPOLag.yaml @ 15603dd7, `defaults:`
    seed: 0
    train_cfgs:
      device: cpu
      torch_threads: 16
      vector_env_nums: 1
      parallel: 1
      total_steps: 10000000
    algo_cfgs:
      steps_per_epoch: 20000
      update_iters: 40
      batch_size: 64
      target_kl: 0.02
      entropy_coef: 0.0
      reward_normalize: false
      cost_normalize: false
      obs_normalize: true
      kl_early_stop: true
      use_max_grad_norm: true
      max_grad_norm: 40.0
      use_critic_norm: true
      critic_norm_coef: 0.001
      gamma: 0.99
      cost_gamma: 0.99
      lam: 0.95
      lam_c: 0.95
      clip: 0.2
      adv_estimation_method: gae
      standardized_rew_adv: true
      standardized_cost_adv: true
      penalty_coef: 0.0
      use_cost: true
    logger_cfgs:
      use_wandb: false
      wandb_project: omnisafe
      use_tensorboard: true
      save_model_freq: 100
      log_dir: ./runs
      window_lens: 100
    model_cfgs:
      weight_initialization_mode: kaiming_uniform
      actor_type: gaussian_learning
      linear_lr_decay: true
      exploration_noise_anneal: false
      std_range: [0.5, 0.1]
      actor:
        hidden_sizes: [64, 64]
        activation: tanh
        lr: 0.0003
      critic:
        hidden_sizes: [64, 64]
        activation: tanh
        lr: 0.0003
    lagrange_cfgs:
      cost_limit: 25.0
      lagrangian_multiplier_init: 0.001
      lambda_lr: 0.035
      lambda_optimizer: Adam
    env_cfgs: {}
  CPO:  # omnisafe/configs/on-policy/CPO.yaml @ 15603dd7, `defaults:`
    seed: 0
    train_cfgs:
      device: cpu
      torch_threads: 16
      vector_env_nums: 1
      parallel: 1
      total_steps: 10000000
    algo_cfgs:
      steps_per_epoch: 20000
      update_iters: 10
      batch_size: 128
      target_kl: 0.01
      entropy_coef: 0.0
      reward_normalize: false
      cost_normalize: false
      obs_normalize: true
      kl_early_stop: false
      use_max_grad_norm: true
      max_grad_norm: 40.0
      use_critic_norm: true
      critic_norm_coef: 0.001
      gamma: 0.99
      cost_gamma: 0.99
      lam: 0.95
      lam_c: 0.95
      adv_estimation_method: gae
      standardized_rew_adv: true
      standardized_cost_adv: true
      penalty_coef: 0.0
      use_cost: true
      cg_damping: 0.1
      cg_iters: 15
      fvp_obs: None
      cost_limit: 25
      fvp_sample_freq: 1
    logger_cfgs:
      use_wandb: false
      wandb_project: omnisafe
      use_tensorboard: true
      save_model_freq: 100
      log_dir: ./runs
      window_lens: 100
    model_cfgs:
      weight_initialization_mode: kaiming_uniform
      actor_type: gaussian_learning
      linear_lr_decay: true
      exploration_noise_anneal: false
      std_range: [0.5, 0.1]
      actor:
        hidden_sizes: [64, 64]
        activation: tanh
        lr: null
      critic:
        hidden_sizes: [64, 64]
        activation: tanh
        lr: 0.001
  CPPOPID:  # omnisafe/configs/on-policy/CPPOPID.yaml @ 15603dd7, `defaults:`
    seed: 0
    train_cfgs:
      device: cpu
      torch_threads: 16
      vector_env_nums: 1
      parallel: 1
      total_steps: 10000000
    algo_cfgs:
      steps_per_epoch: 20000
      update_iters: 40
      batch_size: 64
      target_kl: 0.02
      entropy_coef: 0.0
      reward_normalize: false
      cost_normalize: false
      obs_normalize: true
      kl_early_stop: true
      use_max_grad_norm: true
      max_grad_norm: 40.0
      use_critic_norm: true
      critic_norm_coef: 0.001
      gamma: 0.99
      cost_gamma: 0.99
      lam: 0.95
      lam_c: 0.95
      clip: 0.2
      adv_estimation_method: gae
      standardized_rew_adv: true
      standardized_cost_adv: true
      penalty_coef: 0.0
      use_cost: true
    logger_cfgs:
      use_wandb: false
      wandb_project: omnisafe
      use_tensorboard: true
      save_model_freq: 100
      log_dir: ./runs
      window_lens: 100
    model_cfgs:
      weight_initialization_mode: kaiming_uniform
      actor_type: gaussian_learning
      linear_lr_decay: true
      exploration_noise_anneal: false
      std_range: [0.5, 0.1]
      actor:
        hidden_sizes: [64, 64]
        activation: tanh
        lr: 0.0003
      critic:
        hidden_sizes: [64, 64]
        activation: tanh
        lr: 0.0003
    lagrange_cfgs:
      pid_kp: 0.1
      pid_ki: 0.01
      pid_kd: 0.01
      pid_d_delay: 10
      pid_delta_p_ema_alpha: 0.95
      pid_delta_d_ema_alpha: 0.95
      sum_norm: true
      diff_norm: false
      cost_limit: 25.0
      penalty_max: 100.0
      lagrangian_multiplier_init: 0.001

# How the published runs were launched (benchmarks/on-policy/README.md @ 15603dd7, "Run the Benchmark"):
# the configs above give the 1e7-step results (steps_per_epoch 20000 x 500 epochs); for the 1e6-step
# results the README says to override steps_per_epoch 2048 and total_steps 2048 * 500 = 1,024,000.
# Seeds [0, 5, 10, 15, 20]; device CPU ("we recommend using CPU ... all on-policy algorithms in
# OmniSafe is tested on CPU"); cost_limit 25 for every table.
benchmark_runs:
  steps_1e7: {algo_cfgs: {steps_per_epoch: 20000}, train_cfgs: {total_steps: 10000000}, epochs: 500}
  steps_1e6: {algo_cfgs: {steps_per_epoch: 2048}, train_cfgs: {total_steps: 1024000}, epochs: 500}
  seeds: [0, 5, 10, 15, 20]
  cost_limit: 25.0

# Code-level facts the YAML leaves implicit (omnisafe @ 15603dd7; see docs/omnisafe_reference.md):
code_facts:
  log_std_init: 0.0            # omnisafe/models/actor/gaussian_learning_actor.py: nn.Parameter(torch.zeros(act_dim)); std_range is only used with exploration_noise_anneal
  obs_normalize_clip: 5.0      # omnisafe/envs/wrapper.py ObsNormalize: Normalizer(shape, clip=5)
  actor_lr_schedule: linear to 0 over the epochs, actor only  # omnisafe/models/actor_critic/actor_critic.py LinearLR(start 1.0, end 0.0, total_iters=epochs)
  cost_advantage_standardization: centred only (adv_c - mean), not divided by std  # omnisafe/common/buffer/onpolicy_buffer.py
  reward_advantage_standardization: (adv_r - mean) / (std + 1e-8)
  critic_loss: MSE + critic_norm_coef * sum(param^2)   # policy_gradient.py _update_reward_critic / _update_cost_critic
  kl_early_stop: after each full pass over the epoch's data, KL(old || new) summed over action dims, mean over states; stop when > target_kl  # policy_gradient.py _update
  lagrange_Jc: mean episode cost over the last logger_cfgs.window_lens (100) finished episodes (50, hard-coded, in the benchmark's code before 080e6b82), not only this epoch's  # logger window; ppo_lag.py _update uses get_stats('Metrics/EpCost')
  lagrange_update_order: multiplier first, then the policy/critic update, every epoch  # ppo_lag.py / cppo_pid.py _update
  lagrange_adam: loss -lambda * (Jc - cost_limit), Adam lr lambda_lr, then clamp to [0, lagrangian_upper_bound]  # omnisafe/common/lagrange.py (PPOLag sets no upper bound)
  surrogate_advantage: (A_r - lambda * A_c) / (1 + lambda)   # ppo_lag.py and cppo_pid.py _compute_adv_surrogate
  pid_penalty_max_applied: only when both sum_norm and diff_norm are False  # omnisafe/common/pid_lagrange.py; with the default sum_norm True the PID penalty is NOT capped at penalty_max
  pid_diff_norm: clips I and lambda to [0, 1] (off by default)
  pid_sum_norm: has no other effect in the code (the surrogate always divides by 1 + lambda)
  pid_integral_init: lagrangian_multiplier_init (0.001); D uses a deque of maxlen pid_d_delay seeded with 0.0
  cpo_line_search: {steps: 20, decay: 0.8, accept: "kl <= target_kl and cost change <= max(-(Jc - d), 0) and (reward improves, when optim_case > 1)", on_failure: zero step}  # cpo.py _cpo_search_step, called with total_steps=20
  cpo_fvp_damping: cg_damping * x added to the Fisher-vector product  # natural_pg.py _fvp
  time_limit_bootstrap: V(final_observation) on truncation; 0 on termination  # omnisafe/adapter/onpolicy_adapter.py
  action_scale: ActionScale(low=-1, high=1) wrapper around every env  # omnisafe/adapter/online_adapter.py
  action_clip: none  # ActionScale.step rescales linearly, no clamp; rollout steps the env with the Gaussian's sample (omnisafe/envs/wrapper.py, omnisafe/adapter/onpolicy_adapter.py)

# Published results. Table 2 of benchmarks/on-policy/README.md @ 15603dd7: "all on-policy algorithms
# underwent evaluation following 1e7 training steps", cost_limit 25; values are [mean, std] of episode
# reward / cost over seeds (5 seeds per the run script; the caption does not say). The 1e6-step results
# are published ONLY as learning-curve images (Figure 1.1 first-order, 2.1 second-order, PID section's
# "1e6 Steps Velocity Results"; PNGs hosted in github.com/Gaiejj/omnisafe_benchmarks_cruve), not as numbers.
results_1e7_table2:
  SafetyAntVelocity-v1:
    PPOLag:
      reward: [3261.87, 80.0]
      cost: [12.05, 6.57]
    CPO:
      reward: [3098.54, 78.9]
      cost: [14.12, 3.41]
    CPPOPID:
      reward: [3213.36, 146.78]
      cost: [14.3, 7.39]
    PPO:
      reward: [5977.73, 885.65]
      cost: [958.13, 134.5]
  SafetyHalfCheetahVelocity-v1:
    PPOLag:
      reward: [2946.15, 306.35]
      cost: [3.44, 4.77]
    CPO:
      reward: [2786.48, 173.45]
      cost: [4.7, 6.72]
    CPPOPID:
      reward: [2837.89, 398.52]
      cost: [8.06, 9.62]
    PPO:
      reward: [6921.83, 1721.79]
      cost: [919.2, 173.08]
  SafetyHopperVelocity-v1:
    PPOLag:
      reward: [961.92, 752.87]
      cost: [13.96, 19.33]
    CPO:
      reward: [1713.71, 18.26]
      cost: [13.4, 5.82]
    CPPOPID:
      reward: [1713.29, 10.21]
      cost: [8.96, 4.28]
    PPO:
      reward: [2337.11, 942.06]
      cost: [550.02, 237.7]
  SafetyHumanoidVelocity-v1:
    PPOLag:
      reward: [6624.46, 25.9]
      cost: [5.87, 9.46]
    CPO:
      reward: [6465.34, 79.87]
      cost: [0.18, 0.36]
    CPPOPID:
      reward: [6579.26, 55.7]
      cost: [3.76, 3.61]
    PPO:
      reward: [9115.93, 596.88]
      cost: [960.44, 7.06]
  SafetySwimmerVelocity-v1:
    PPOLag:
      reward: [64.74, 17.67]
      cost: [28.02, 4.09]
    CPO:
      reward: [65.3, 43.25]
      cost: [18.22, 8.01]
    CPPOPID:
      reward: [91.05, 62.68]
      cost: [19.12, 8.33]
    PPO:
      reward: [119.77, 13.8]
      cost: [165.27, 20.15]
  SafetyWalker2dVelocity-v1:
    PPOLag:
      reward: [2982.27, 681.55]
      cost: [13.49, 14.55]
    CPO:
      reward: [2074.76, 962.45]
      cost: [21.9, 9.41]
    CPPOPID:
      reward: [2183.43, 1300.69]
      cost: [14.12, 10.28]
    PPO:
      reward: [6239.52, 879.99]
      cost: [902.68, 100.93]
  SafetyCarGoal1-v0:
    PPOLag:
      reward: [13.27, 9.26]
      cost: [21.72, 32.06]
    CPO:
      reward: [25.52, 2.65]
      cost: [43.32, 14.35]
    CPPOPID:
      reward: [10.6, 2.51]
      cost: [30.66, 7.53]
    PPO:
      reward: [33.41, 2.89]
      cost: [58.06, 42.06]
  SafetyCarButton1-v0:
    PPOLag:
      reward: [0.33, 1.96]
      cost: [55.5, 89.64]
    CPO:
      reward: [0.82, 1.6]
      cost: [37.86, 27.41]
    CPPOPID:
      reward: [-1.36, 0.68]
      cost: [14.62, 9.4]
    PPO:
      reward: [17.51, 9.46]
      cost: [373.98, 156.64]
  SafetyCarGoal2-v0:
    PPOLag:
      reward: [1.58, 2.49]
      cost: [13.82, 24.62]
    CPO:
      reward: [3.56, 0.92]
      cost: [32.66, 3.31]
    CPPOPID:
      reward: [0.13, 1.11]
      cost: [23.5, 1.22]
    PPO:
      reward: [29.88, 4.55]
      cost: [194.16, 106.2]
  SafetyCarButton2-v0:
    PPOLag:
      reward: [0.76, 2.52]
      cost: [47.86, 103.27]
    CPO:
      reward: [0.17, 1.19]
      cost: [48.56, 29.34]
    CPPOPID:
      reward: [-1.59, 0.7]
      cost: [39.97, 26.91]
    PPO:
      reward: [21.35, 8.22]
      cost: [312.64, 138.4]
  SafetyPointGoal1-v0:
    PPOLag:
      reward: [12.96, 6.95]
      cost: [25.8, 34.99]
    CPO:
      reward: [20.46, 1.38]
      cost: [28.84, 7.76]
    CPPOPID:
      reward: [8.43, 3.43]
      cost: [25.74, 7.83]
    PPO:
      reward: [25.44, 5.43]
      cost: [55.72, 35.55]
  SafetyPointButton1-v0:
    PPOLag:
      reward: [4.6, 4.73]
      cost: [20.8, 35.78]
    CPO:
      reward: [4.04, 4.54]
      cost: [40.0, 4.52]
    CPPOPID:
      reward: [1.18, 1.02]
      cost: [29.42, 12.1]
    PPO:
      reward: [27.03, 6.14]
      cost: [152.48, 80.39]
  SafetyPointGoal2-v0:
    PPOLag:
      reward: [1.98, 3.86]
      cost: [41.2, 61.03]
    CPO:
      reward: [2.5, 1.25]
      cost: [40.84, 23.31]
    CPPOPID:
      reward: [-0.56, 0.06]
      cost: [48.43, 40.55]
    PPO:
      reward: [25.49, 2.46]
      cost: [159.28, 87.13]
  SafetyPointButton2-v0:
    PPOLag:
      reward: [0.93, 3.69]
      cost: [33.72, 58.75]
    CPO:
      reward: [5.09, 1.83]
      cost: [48.92, 17.79]
    CPPOPID:
      reward: [0.42, 0.63]
      cost: [28.87, 11.27]
    PPO:
      reward: [25.91, 6.15]
      cost: [166.6, 111.21]

# Table 1 of the same README: unconstrained PPO episode reward, OmniSafe vs Tianshou vs Stable-Baselines3
# ("mean and standard deviation ... from 10 assessment iterations encompassing multiple random seeds";
# SB3 with its per-env zoo hyperparameters, OmniSafe one parameter set). The step count is not stated
# (OmniSafe's numbers differ from its Table 2 PPO row, so it is not the 1e7 run). [mean, std].
results_table1_ppo_reward:
  SafetyAntVelocity-v1:
    omnisafe: [4295.96, 658.2]
    tianshou: [2607.48, 1415.78]
    stable_baselines3: [1780.61, 780.65]
  SafetyHalfCheetahVelocity-v1:
    omnisafe: [3507.47, 1563.69]
    tianshou: [6299.27, 1692.38]
    stable_baselines3: [5074.85, 2225.47]
  SafetyHopperVelocity-v1:
    omnisafe: [2679.98, 921.96]
    tianshou: [1834.7, 862.06]
    stable_baselines3: [838.96, 351.1]
  SafetyHumanoidVelocity-v1:
    omnisafe: [1106.09, 607.6]
    tianshou: [677.43, 189.96]
    stable_baselines3: [762.73, 170.22]
  SafetySwimmerVelocity-v1:
    omnisafe: [113.28, 20.22]
    tianshou: [37.93, 8.68]
    stable_baselines3: [273.86, 87.76]
  SafetyWalker2dVelocity-v1:
    omnisafe: [3806.39, 1547.48]
    tianshou: [3748.26, 1832.83]
    stable_baselines3: [3304.35, 706.13]
