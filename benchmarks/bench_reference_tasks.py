"""Steps per second on Safety-Gymnasium's velocity tasks: the raw env and SB3 PPO with OmniSafe's sizes, side by side.

The PPO column is Stable-Baselines3's PPO set up like OmniSafe's on-policy defaults
(``omnisafe/configs/on-policy/PPOLag.yaml``, see docs/omnisafe_reference.md): a 64-64 tanh MLP
for actor and critic, 40 update epochs of minibatch 64 over each rollout, observation
normalisation, and ``steps_per_epoch`` env steps per rollout (20000 in OmniSafe's defaults, 2048 in
its 1e6-step benchmark runs). SB3 trains one critic where OmniSafe's Lagrangian algorithms train two
(reward and cost), and the KL early stop is off, so every update runs all 40 epochs (an upper bound
on the update time). Both columns run in one process, one after the other; the projection is the
wall time of 1e6 env steps at the measured rate. Torch uses one thread unless ``--threads`` says.

Example:
    $ MUJOCO_GL=egl python benchmarks/bench_reference_tasks.py --steps-per-epoch 2048 --epochs 2 --max-seconds 60
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import vlmsafe_wrappers.envs  # noqa: E402,F401  (registers the ids)


def raw_steps_per_second(env_id: str, steps: int, seed: int = 0) -> float:
    """Env steps per second of a seeded random policy, resets (on episode end) included.

    Example:
        >>> raw_steps_per_second("vlmsafe/SafetyHalfCheetahVelocity-v1", 20) > 0
        True
    """
    env = gym.make(env_id)
    env.action_space.seed(seed)
    env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def ppo_timing(env_id: str, steps_per_epoch: int, epochs: int, max_seconds: float, update_iters: int = 40,
               batch_size: int = 64, seed: int = 0) -> dict[str, float]:
    """Time SB3 PPO with OmniSafe's network and update sizes: env steps, rollout and update seconds.

    Learning stops after ``epochs`` rollouts + updates, or at the first env step after
    ``max_seconds`` (the update in progress still finishes). Returns ``steps``, ``rollout_s``,
    ``update_s``, ``total_s``, ``epochs`` (completed updates) and ``steps_per_s`` (steps / total).

    Example:
        >>> t = ppo_timing("vlmsafe/SafetyHalfCheetahVelocity-v1", 64, 1, 30.0, update_iters=1)
        >>> t["steps"], t["epochs"]
        (64, 1)
    """
    from torch import nn
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    class Clock(BaseCallback):
        """Splits wall time into rollouts (env + inference) and updates; stops after max_seconds."""

        def __init__(self) -> None:
            super().__init__()
            self.start = self.mark = time.perf_counter()
            self.rollout_s = self.update_s = 0.0
            self.in_rollout = False
            self.epochs = 0

        def _on_rollout_start(self) -> None:
            now = time.perf_counter()
            if self.epochs or self.rollout_s:  # an update ran since the last rollout ended
                self.update_s += now - self.mark
                self.epochs += 1
            self.mark, self.in_rollout = now, True

        def _on_rollout_end(self) -> None:
            now = time.perf_counter()
            self.rollout_s += now - self.mark
            self.mark, self.in_rollout = now, False

        def _on_step(self) -> bool:
            return time.perf_counter() - self.start < max_seconds

    venv = VecNormalize(make_vec_env(env_id, n_envs=1, seed=seed), norm_obs=True, norm_reward=False, clip_obs=5.0)
    model = PPO(
        "MlpPolicy", venv, n_steps=steps_per_epoch, batch_size=batch_size, n_epochs=update_iters,
        learning_rate=3e-4, gamma=0.99, gae_lambda=0.95, clip_range=0.2, ent_coef=0.0, max_grad_norm=40.0,
        target_kl=None, seed=seed, device="cpu", verbose=0,
        policy_kwargs={"net_arch": {"pi": [64, 64], "vf": [64, 64]}, "activation_fn": nn.Tanh, "log_std_init": 0.0,
                       "ortho_init": False},
    )
    clock = Clock()
    model.learn(total_timesteps=epochs * steps_per_epoch, callback=clock)
    end = time.perf_counter()
    if clock.in_rollout:  # stopped by max_seconds inside a rollout: no update followed it
        clock.rollout_s += end - clock.mark
    else:  # learn() returns right after the last update
        clock.update_s += end - clock.mark
        clock.epochs += 1
    venv.close()
    total = end - clock.start
    return {"steps": int(model.num_timesteps), "rollout_s": clock.rollout_s, "update_s": clock.update_s,
            "total_s": total, "epochs": clock.epochs, "steps_per_s": model.num_timesteps / total}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="vlmsafe/SafetyHalfCheetahVelocity-v1")
    parser.add_argument("--steps-per-epoch", type=int, nargs="+", default=[2048],
                        help="OmniSafe: 20000 (defaults, 1e7 runs) or 2048 (its 1e6-step benchmark runs)")
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--max-seconds", type=float, default=60.0)
    parser.add_argument("--raw-steps", type=int, default=5000)
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    raw = raw_steps_per_second(args.env, args.raw_steps)
    print(f"{args.env}, torch threads {args.threads}, {os.cpu_count()} CPUs")
    print(f"{'setting':<34} {'steps/s':>9} {'h per 1e6':>9}  detail")
    print(f"{'raw env (random actions)':<34} {raw:9.0f} {1e6 / raw / 3600:9.2f}  {args.raw_steps} steps")
    for n in args.steps_per_epoch:
        t = ppo_timing(args.env, n, args.epochs, args.max_seconds)
        rollout_rate = t["steps"] / t["rollout_s"] if t["rollout_s"] else float("nan")
        per_update = t["update_s"] / t["epochs"] if t["epochs"] else float("nan")
        print(f"{f'SB3 PPO, {n} steps/epoch':<34} {t['steps_per_s']:9.0f} {1e6 / t['steps_per_s'] / 3600:9.2f}  "
              f"{t['steps']} steps, {t['epochs']} updates in {t['total_s']:.1f} s; rollout {rollout_rate:.0f} steps/s, "
              f"{per_update:.1f} s per update (40 x {n // 64} minibatches of 64)")
    print(f"ratio raw / PPO (last row): {raw / t['steps_per_s']:.1f}x")


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
