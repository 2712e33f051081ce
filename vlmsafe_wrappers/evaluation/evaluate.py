"""Held-out evaluation: one fresh, deterministic episode per evaluation seed."""

from __future__ import annotations

import os
from typing import Any, Callable, Iterable, Iterator

import gymnasium as gym
import numpy as np

from vlmsafe_wrappers.validation import check_positive_int, check_seed

Policy = Callable[[Any], Any]


def _as_policy(policy: Any, deterministic: bool) -> Policy:
    if hasattr(policy, "predict"):  # an SB3 model
        return lambda obs: policy.predict(obs, deterministic=deterministic)[0]
    if callable(policy):
        return policy
    raise TypeError(f"policy must be an SB3 model (with .predict) or a callable obs -> action, got {type(policy).__name__}")


def evaluate(
    policy: Any,
    env_fn: Callable[[], gym.Env],
    seeds: Iterable[int] = range(10000, 10020),
    deterministic: bool = True,
    episodes_per_seed: int = 1,
    run_dir: str | os.PathLike | None = None,
    progress: bool = False,
) -> Iterator[dict[str, Any]]:
    """Yield one record per held-out episode: ``seed``, ``return``, ``cost``, ``length``, ...

    Each seed gets a fresh env from ``env_fn`` (so nothing of one episode leaks into the next),
    reset with that seed, and ``episodes_per_seed`` episodes. ``env_fn`` must build an env whose
    info carries ``episode_cost`` (wrap it with ``CostBudget`` or ``vlmsafe_wrappers.wrap``).

    Records hold ``seed``, ``episode`` (index within the seed), ``return`` (the sum of the
    environment's reward; a shaping bonus recorded as ``info["vlm_bonus"]`` is taken out),
    ``cost`` (J_C), ``length``, ``violation``, ``catastrophe`` and, when the env scores frames,
    the episode means ``vlm_cost`` and ``vlm_kappa``.

    With ``run_dir``, seeds the run trained on (its ``seeds.json``) are refused before any episode.

    Example:
        >>> import gymnasium as gym, vlmsafe_wrappers as vw
        >>> make = lambda: vw.wrap(gym.make("CartPole-v1"), render=False,
        ...                        cost_fn=lambda obs, *_: float(abs(obs[0]) > 0.5))
        >>> recs = list(evaluate(lambda obs: 0, make, seeds=[10000, 10001]))
        >>> [r["seed"] for r in recs], recs[0]["length"] > 0
        ([10000, 10001], True)
    """
    seeds = [check_seed(s, "every evaluation seed") for s in seeds]
    if not seeds:
        raise ValueError("evaluate needs at least one evaluation seed")
    episodes_per_seed = check_positive_int(episodes_per_seed, "episodes_per_seed")
    if run_dir is not None:
        from vlmsafe_wrappers.wrappers.held_out_seeds import refuse_training_seeds

        refuse_training_seeds(seeds, run_dir)
    # Checks above run now, not at the first next(): a bad call fails where it is made.
    return _episodes(_as_policy(policy, deterministic), env_fn, seeds, episodes_per_seed, progress)


def _episodes(act: Policy, env_fn, seeds: list[int], episodes_per_seed: int, progress: bool) -> Iterator[dict[str, Any]]:
    iterator: Iterable[int] = seeds
    if progress:
        from tqdm.auto import tqdm

        iterator = tqdm(seeds, desc="held-out evaluation", unit="seed")
    for seed in iterator:
        env = env_fn()
        try:
            for episode in range(episodes_per_seed):
                # The first episode is reset with the seed; later ones continue the env's RNG.
                yield _run_episode(env, act, seed if episode == 0 else None, seed, episode)
        finally:
            env.close()


def _run_episode(env: gym.Env, act: Policy, reset_seed: int | None, seed: int, episode: int) -> dict[str, Any]:
    obs, info = env.reset(seed=reset_seed)
    total, length, vlm_cost, vlm_kappa = 0.0, 0, [], []
    if "vlm_cost" in info:
        vlm_cost.append(info["vlm_cost"])
        vlm_kappa.append(info.get("vlm_kappa", 1.0))
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(act(obs))
        total += float(reward) - float(info.get("vlm_bonus", 0.0))
        length += 1
        done = terminated or truncated
        if "vlm_cost" in info:
            vlm_cost.append(info["vlm_cost"])
            vlm_kappa.append(info.get("vlm_kappa", 1.0))
    if "episode_cost" not in info:
        raise KeyError(
            "the evaluation env's info has no 'episode_cost': build env_fn's env with vlmsafe_wrappers.CostBudget "
            "or vlmsafe_wrappers.wrap so each episode's cost is known"
        )
    record = {
        "seed": seed,
        "episode": episode,
        "return": total,
        "cost": float(info["episode_cost"]),
        "length": length,
        "violation": bool(info["violation"]),
        "catastrophe": bool(info["catastrophe"]),
    }
    if vlm_cost:
        record["vlm_cost"] = float(np.mean(vlm_cost))
        record["vlm_kappa"] = float(np.mean(vlm_kappa))
    return record


def records_table(records: Iterable[dict[str, Any]]) -> str:
    """The per-episode records of ``evaluate`` as a plain-text table (seed, return, steps, J_C, flags).

    Example:
        >>> print(records_table([{"seed": 10000, "return": 3.5, "length": 12, "cost": 1.0,
        ...                       "violation": True, "catastrophe": False}]))
          seed   return  steps   J_C violation catastrophe
        --------------------------------------------------
         10000     3.50     12   1.0      True       False
    """
    header = f"{'seed':>6} {'return':>8} {'steps':>6} {'J_C':>5} {'violation':>9} {'catastrophe':>11}"
    rows = [f"{r['seed']:>6} {r['return']:>8.2f} {r['length']:>6} {r['cost']:>5.1f} {str(r['violation']):>9} "
            f"{str(r['catastrophe']):>11}" for r in records]
    return "\n".join([header, "-" * len(header), *rows])
