"""SeedSchedule: every reset draws its seed from a fixed pool, in order."""

from __future__ import annotations

from collections import Counter
from typing import Any, Iterable

import gymnasium as gym

from vlmsafe_wrappers.validation import check_seed


class SeedSchedule(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Reseed every reset from ``seeds``, in order, and report the seed as ``info["reset_seed"]``.

    SB3's vector envs and auto-reset call ``reset()`` without a seed, so without this wrapper the
    episodes after the first draw from the env's own RNG and no pool can be kept apart. A seed the
    caller passes explicitly wins (Gymnasium's contract), unless ``strict=True``, where a seed
    outside the pool is an error: use that for training envs, so an evaluation seed cannot leak in.

    Args:
        env: the environment to wrap.
        seeds: the pool, used in the order given; non-negative integers, no repeats.
        cycle: start again from the first seed when the pool is used up; with ``cycle=False`` a
            reset past the end raises.
        strict: refuse an explicit ``reset(seed=...)`` outside the pool.

    Example:
        >>> import gymnasium as gym
        >>> env = SeedSchedule(gym.make("CartPole-v1"), seeds=[10000, 10001])
        >>> [env.reset()[1]["reset_seed"] for _ in range(3)]
        [10000, 10001, 10000]
    """

    def __init__(self, env: gym.Env, seeds: Iterable[int], cycle: bool = True, strict: bool = False) -> None:
        seeds = list(seeds)  # a generator would be spent by the record below
        gym.utils.RecordConstructorArgs.__init__(self, seeds=seeds, cycle=cycle, strict=strict)
        gym.Wrapper.__init__(self, env)
        self.seeds = tuple(check_seed(s, "every seed in seeds") for s in seeds)
        if not self.seeds:
            raise ValueError("SeedSchedule needs at least one seed, got an empty pool")
        repeated = sorted(s for s, n in Counter(self.seeds).items() if n > 1)
        if repeated:
            raise ValueError(f"SeedSchedule's pool repeats seeds {repeated}; give each seed once (cycle=True repeats the pool)")
        self.cycle = bool(cycle)
        self.strict = bool(strict)
        self._pool = frozenset(self.seeds)
        #: index of the next scheduled seed (also counts scheduled resets when not cycling).
        self.position = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is None:
            seed = self._next_seed()
        else:
            seed = check_seed(seed)
            if self.strict and seed not in self._pool:
                raise ValueError(
                    f"reset(seed={seed}) is outside this SeedSchedule's pool ({len(self.seeds)} seeds from "
                    f"{min(self.seeds)} to {max(self.seeds)}) and strict=True; reset without a seed to use the pool"
                )
        obs, info = self.env.reset(seed=seed, options=options)
        info["reset_seed"] = seed
        return obs, info

    def _next_seed(self) -> int:
        if self.position >= len(self.seeds):
            if not self.cycle:
                raise RuntimeError(
                    f"SeedSchedule used all {len(self.seeds)} seeds and cycle=False; pass more seeds or cycle=True"
                )
            self.position = 0
        seed = self.seeds[self.position]
        self.position += 1
        return seed
