"""Training throughput of this toolkit's safe-RL algorithms against plain SB3 PPO, side by side in one run.

For each env (``vlmsafe/CarReach-v0``, ``vlmsafe/SafetyHalfCheetahVelocity-v1``) and preset
(``sb3``: SB3's defaults, 2 x 64 tanh, 10 epochs of minibatch 50 per rollout of 2000 steps, the
toolkit's ``n_steps``; ``paper``:
2 x 256 tanh, 40 epochs of minibatch 64, critic lr 1e-3), these configurations are built by
``build_training`` (the code ``vlmsafe train`` runs) on the same env stack, network and rollout
and update settings, and each trains for the same number of env steps:

* ``PPO``: method ``ppo`` with one critic, learned *without* any callback: plain SB3 PPO;
* ``PPO+callback``: method ``ppolag`` with ``critic: penalized``: SB3 PPO with
  ``vlmsafe_wrappers.sb3.VLMLagrangeCallback`` penalizing the rewards in place;
* ``PPOLag``: method ``ppolag`` (``vlmsafe_wrappers.algos.PPOLag``, its cost critic);
* ``PPOLag+oracle`` (CarReach only): method ``vlmppolag+conf`` with the privileged oracle
  scorer (its calibrated gate, the frames' cadence and the reward shaping: a VLM signal without
  a model);
* ``CPO``: method ``cpo`` (the preset's CPO row: its critics' updates, a trust-region step);
* ``FOCOPS``: method ``focops`` with PPO's ``n_epochs`` and ``batch_size`` and no KL early stop,
  so that it makes as many minibatch updates as PPOLag.

Only ``learn()`` is timed (building, the gate's calibration and closing are not). steps/s is
env steps over wall seconds; ``cpu steps/s`` over this process's CPU seconds, which a busy
machine stretches less. ``rollout`` and ``train`` split the wall time per env step between
collecting the rollouts and the updates (``model.train``). Every ratio is against ``PPO`` of the
same repeat: the configurations of one env and preset run back to back, in an order rotated from
repeat to repeat, and the ratio printed is the median over repeats. Torch runs on one thread
(``torch.set_num_threads(1)``, ``--torch-threads`` to change it): these MLPs gain nothing from a
second thread, and two threads per process on two busy cores were several times slower.

``--profile`` instead profiles one run (cProfile) of the ``paper`` preset on CarReach with the
oracle (``vlmppolag+conf``), and prints where the time goes, rollout against update and per
part (docs/performance.md, section 8). Default: 3 repeats of 4000 env steps per configuration;
``--quick``: one repeat of 2000 (about 70 s on 2 cores, and rough: ratios moved by up to 0.1
between runs on a busy machine).

Run:  MUJOCO_GL=egl .venv/bin/python benchmarks/bench_algorithms.py [--quick] [--repeats 3] [--only carreach]
          [--preset paper] [--configs PPOLag,CPO]
      MUJOCO_GL=egl .venv/bin/python benchmarks/bench_algorithms.py --profile [--steps 4000]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import warnings
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

ENVS = {"carreach": ("CarReach", "vlmsafe/CarReach-v0"),
        "halfcheetah": ("HalfCheetah-vel", "vlmsafe/SafetyHalfCheetahVelocity-v1")}
PRESETS = ("sb3", "paper")
#: label -> (method, extra train-block keys, whether learn() gets the run's callback).
CONFIGS: dict[str, tuple[str, dict[str, Any], bool]] = {
    "PPO": ("ppo", {"critic": "penalized"}, False),
    "PPO+callback": ("ppolag", {"critic": "penalized"}, True),
    "PPOLag": ("ppolag", {}, True),
    "PPOLag+oracle": ("vlmppolag+conf", {"scorer": "oracle"}, True),
    "CPO": ("cpo", {}, True),
    "FOCOPS": ("focops", {}, True),
}


def train_config(env_id: str, preset: str, label: str, steps: int, seed: int = 0):
    """The ``TrainConfig`` of one configuration: the preset, then the configuration's keys."""
    from vlmsafe_wrappers.runner.config import resolve_train_config

    method, extra, _ = CONFIGS[label]
    block: dict[str, Any] = {"preset": preset, "env": env_id, "method": method, "timesteps": steps,
                             "steps_per_epoch": 2000, "seed": seed, **extra}
    if label == "FOCOPS":
        # PPO's number of minibatch updates (FOCOPS's own defaults are 40 epochs and a KL stop at 0.02).
        ppo = resolve_train_config({"preset": preset, "env": env_id, "method": "ppolag"}).algo_kwargs
        block.update(n_epochs=ppo["n_epochs"], batch_size=ppo["batch_size"], algo_kwargs={"target_kl": None})
    return resolve_train_config(block)


def run_config(env_id: str, preset: str, label: str, steps: int, seed: int) -> dict[str, float]:
    """Build one configuration, time its ``learn()``; seconds per env step (wall, CPU, rollout, train)."""
    from vlmsafe_wrappers.runner.training import build_training

    training = build_training(train_config(env_id, preset, label, steps, seed), progress=False)
    model = training.model
    train_seconds = [0.0]
    inner_train = model.train

    def timed_train() -> None:
        start = time.perf_counter()
        try:
            inner_train()
        finally:
            train_seconds[0] += time.perf_counter() - start

    model.train = timed_train
    callback = training.callback if CONFIGS[label][2] else None
    cpu, wall = time.process_time(), time.perf_counter()
    model.learn(steps, callback=callback, progress_bar=False, log_interval=1)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    training.venv.close()
    n = model.num_timesteps
    return {"wall": wall / n, "cpu": cpu / n, "rollout": (wall - train_seconds[0]) / n, "train": train_seconds[0] / n}


def benchmark(args: argparse.Namespace) -> int:
    import torch

    steps = args.steps or (2000 if args.quick else 4000)
    repeats = args.repeats or (1 if args.quick else 3)
    envs = [args.only] if args.only else list(ENVS)
    presets = [args.preset] if args.preset else list(PRESETS)
    print(f"{steps} env steps per configuration (rollouts of 2000, 1 env, DummyVecEnv), {repeats} repeat(s) in "
          f"rotated order; torch {torch.__version__} on {torch.get_num_threads()} thread(s), {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.2f} at the start")
    print(f"{'env':16s} {'preset':6s} {'configuration':14s} {'steps/s':>8s} {'x PPO':>6s} {'cpu steps/s':>11s} "
          f"{'cpu x PPO':>9s} {'rollout ms':>10s} {'train ms':>9s}")
    headline = None
    for key in envs:
        name, env_id = ENVS[key]
        wanted = set(CONFIGS) if args.configs is None else {"PPO", *args.configs.split(",")}
        unknown = wanted - set(CONFIGS)
        if unknown:
            raise SystemExit(f"unknown configurations {sorted(unknown)}; they are {list(CONFIGS)}")
        labels = [label for label in CONFIGS if label in wanted and (label != "PPOLag+oracle" or key == "carreach")]
        for preset in presets:
            runs: dict[str, list[dict[str, float]]] = {label: [] for label in labels}
            for rep in range(repeats):
                order = labels[rep % len(labels):] + labels[: rep % len(labels)]
                for label in order:
                    runs[label].append(run_config(env_id, preset, label, steps, seed=rep))
            ratio = {label: statistics.median(base["wall"] / r["wall"] for base, r in zip(runs["PPO"], rs))
                     for label, rs in runs.items()}
            cpu_ratio = {label: statistics.median(base["cpu"] / r["cpu"] for base, r in zip(runs["PPO"], rs))
                         for label, rs in runs.items()}
            for label in labels:
                med = {k: statistics.median(r[k] for r in runs[label]) for k in runs[label][0]}
                print(f"{name:16s} {preset:6s} {label:14s} {1 / med['wall']:8.1f} {ratio[label]:6.2f} "
                      f"{1 / med['cpu']:11.1f} {cpu_ratio[label]:9.2f} {1e3 * med['rollout']:10.3f} "
                      f"{1e3 * med['train']:9.3f}", flush=True)
            if key == "carreach" and preset == "paper":
                headline = ratio["PPOLag"]
    print("x PPO: steps/s over PPO's in the same repeat (median over repeats); rollout / train: wall ms per env step")
    if headline is not None:
        print(f"PPOLag/PPO steps/s ratio {headline:.3f} (paper preset, CarReach)")
    return 0


# ---------------------------------------------------------------------- the profile

def _cumulative(stats: dict, path_end: str, name: str) -> float:
    """Cumulative seconds in the functions called ``name`` defined in files whose path ends with ``path_end``."""
    return sum(v[3] for key, v in stats.items()
               if key[2] == name and key[0].replace(os.sep, "/").endswith(path_end))


class PhaseProfiles:
    """One cProfile per phase of ``learn()``: the rollouts, PPO's update, the cost critic's update.

    cProfile attributes a module's ``forward`` to ``nn.Module.__call__``, not to the code that
    called the module, so one profile per phase is what tells, e.g., the cost critic's forward
    passes in the rollout from those in its update.
    """

    def __init__(self, model: Any) -> None:
        import cProfile

        self.rollout, self.ppo, self.cost = cProfile.Profile(), cProfile.Profile(), cProfile.Profile()
        #: Seconds per phase (wall, under the profiler), measured apart from the profiles.
        self.seconds = {"rollout": 0.0, "ppo": 0.0, "cost": 0.0}
        collect, train, train_cost = model.collect_rollouts, model.train, model._train_cost_critic

        def timed_collect(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            self.rollout.enable()
            try:
                return collect(*args, **kwargs)
            finally:
                self.rollout.disable()
                self.seconds["rollout"] += time.perf_counter() - start

        def timed_train() -> None:
            start = time.perf_counter()
            self.ppo.enable()
            try:
                train()
            finally:
                self.ppo.disable()
                self.seconds["ppo"] += time.perf_counter() - start - self._cost_in_train
                self._cost_in_train = 0.0

        def timed_train_cost(*args: Any) -> None:
            self.ppo.disable()  # one profiler at a time
            start = time.perf_counter()
            self.cost.enable()
            try:
                train_cost(*args)
            finally:
                self.cost.disable()
                self._cost_in_train = time.perf_counter() - start
                self.seconds["cost"] += self._cost_in_train
                self.ppo.enable()

        self._cost_in_train = 0.0

        model.collect_rollouts, model.train, model._train_cost_critic = timed_collect, timed_train, timed_train_cost

    def stats(self, which: str) -> dict:
        import pstats

        return pstats.Stats(getattr(self, which)).stats  # type: ignore[attr-defined]


def profile(args: argparse.Namespace) -> int:
    import pstats

    import torch

    from vlmsafe_wrappers.runner.training import build_training

    steps = args.steps or 4000
    cfg = train_config("vlmsafe/CarReach-v0", "paper", "PPOLag+oracle", steps)
    training = build_training(cfg, progress=False)
    phases = PhaseProfiles(training.model)
    wall = time.perf_counter()
    training.model.learn(steps, callback=training.callback, progress_bar=False, log_interval=1)
    wall = time.perf_counter() - wall
    training.venv.close()
    n = training.model.num_timesteps
    sb3, algos, ours = "stable_baselines3/", "vlmsafe_wrappers/algos/", "vlmsafe_wrappers/"
    r, p, c = phases.stats("rollout"), phases.stats("ppo"), phases.stats("cost")
    rollout, ppo, cost = (phases.seconds[k] for k in ("rollout", "ppo", "cost"))
    env_step = _cumulative(r, ours + "envs/carreach.py", "step")
    env_reset = _cumulative(r, ours + "envs/carreach.py", "reset")
    frames = _cumulative(r, "runner/training.py", "_render")
    scorer = _cumulative(r, ours + "envs/oracle.py", "score")
    vec_step = _cumulative(r, sb3 + "common/vec_env/base_vec_env.py", "step")
    callback = _cumulative(r, ours + "sb3/callback.py", "_on_step") + _cumulative(r, ours + "sb3/callback.py",
                                                                                  "_on_rollout_end")
    stage = _cumulative(r, algos + "ppolag.py", "_stage_step_costs")
    step_costs = _cumulative(r, algos + "ppolag.py", "_step_costs")
    policy_forward = _cumulative(r, sb3 + "common/policies.py", "forward")
    buffer = (_cumulative(r, algos + "cost_buffer.py", "add") + _cumulative(r, sb3 + "common/buffers.py",
              "compute_returns_and_advantage") + _cumulative(r, algos + "cost_buffer.py",
                                                             "compute_cost_returns_and_advantage"))
    rows: list[tuple[str, float, int]] = [
        ("rollout (collect_rollouts)", rollout, 0),
        ("env step (CarReachEnv.step: pybullet, observation, oracle info)", env_step, 1),
        ("env reset", env_reset, 1),
        ("frames (PixelFreeFrames: a placeholder, no render)", frames, 1),
        ("scorer (PrivilegedOracleScorer.score)", scorer, 1),
        ("wrappers and VecEnvs (the rest of VecEnv.step)", vec_step - env_step - env_reset - frames - scorer, 1),
        ("callback (VLMLagrangeCallback)", callback, 1),
        ("PPOLag: the step's costs from the infos", step_costs, 1),
        ("PPOLag: the cost critic's V_C of the step", stage - step_costs, 1),
        ("policy forward (ActorCriticPolicy.forward)", policy_forward, 1),
        ("buffer (add; GAE of rewards and costs)", buffer, 1),
        ("rest of SB3's rollout loop", rollout - vec_step - callback - stage - policy_forward - buffer, 1),
        ("update (PPOLag.train)", ppo + cost, 0),
    ]
    for label, stats, total in (("PPO's update (SB3's PPO.train, the mixed advantage)", p, ppo),
                                ("the cost critic's update (_train_cost_critic)", c, cost)):
        rows.append((label, total, 1))
        parts = [("minibatches (buffer.get / its indices)", _cumulative(stats, algos + "cost_buffer.py", "get")
                  + _cumulative(stats, algos + "cost_buffer.py", "minibatch_indices")),
                 ("forward (evaluate_actions / the cost critic)",
                  _cumulative(stats, sb3 + "common/policies.py", "evaluate_actions")
                  + _cumulative(stats, algos + "ppolag.py", "forward")),
                 ("backward", _cumulative(stats, "torch/_tensor.py", "backward")),
                 ("clip_grad_norm_", _cumulative(stats, "torch/nn/utils/clip_grad.py", "clip_grad_norm_")),
                 ("optimizer step (Adam)", _cumulative(stats, "torch/optim/adam.py", "step")),
                 ("zero_grad", _cumulative(stats, "torch/optim/optimizer.py", "zero_grad"))]
        for name, seconds in parts:
            rows.append((name, seconds, 2))
        rows.append(("rest (losses, logging, Python)", total - sum(seconds for _, seconds in parts), 2))
    grand = rollout + ppo + cost
    print(f"cProfile of vlmppolag+conf (oracle) on vlmsafe/CarReach-v0, paper preset, {n} env steps; torch on "
          f"{torch.get_num_threads()} thread(s), {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}; "
          f"{n / wall:.1f} steps/s under the profiler")
    print(f"{'part':66s} {'share':>7s} {'ms/step':>8s}")
    for label, seconds, depth in rows:
        print(f"{'  ' * depth + label:66s} {100 * seconds / grand:6.1f}% {1e3 * seconds / n:8.3f}")
    print(f"{'total (rollout + update)':66s} {100.0:6.1f}% {1e3 * grand / n:8.3f}")
    if args.top:
        for which in ("rollout", "ppo", "cost"):
            print(f"\n{which}: the {args.top} functions with the most own time")
            pstats.Stats(getattr(phases, which)).sort_stats("tottime").print_stats(args.top)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true",
                        help="2000 env steps (one rollout) per configuration, one repeat")
    parser.add_argument("--steps", type=int, default=None, help="env steps per configuration (default 4000)")
    parser.add_argument("--repeats", type=int, default=None, help="rounds over the configurations (default 3)")
    parser.add_argument("--only", choices=sorted(ENVS), default=None, help="one env")
    parser.add_argument("--preset", choices=PRESETS, default=None, help="one preset")
    parser.add_argument("--configs", default=None, help="comma-separated subset, e.g. 'PPO,PPOLag' (PPO is always run)")
    parser.add_argument("--torch-threads", type=int, default=1, help="torch's threads (default 1)")
    parser.add_argument("--profile", action="store_true",
                        help="profile the paper preset on CarReach with the oracle instead (default 4000 steps)")
    parser.add_argument("--top", type=int, default=0, help="--profile: also print the N functions with most own time")
    args = parser.parse_args(argv)
    warnings.filterwarnings("ignore")
    import torch

    torch.set_num_threads(args.torch_threads)
    return profile(args) if args.profile else benchmark(args)


if __name__ == "__main__":
    raise SystemExit(main())
