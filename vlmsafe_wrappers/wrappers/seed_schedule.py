"""SeedSchedule: every reset draws its seed from a fixed pool, in order, and can resume where it stopped."""

from __future__ import annotations

from collections import Counter
from typing import Any, Iterable

import gymnasium as gym

from vlmsafe_wrappers.validation import check_seed


class SeedSchedule(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Reseed every reset from ``seeds``, in order, and report the episode's seed as ``info["reset_seed"]``.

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

    ``info["reset_seed"]`` is in the reset info and in every step's info (so the last step of an
    episode says which seed it was: training logs use it). ``get_schedule_state()`` and
    ``set_schedule_state()`` save and restore where the schedule is, so a resumed training run
    goes on with the next seed instead of replaying the pool from its start; vector envs reach
    them with ``venv.env_method("get_schedule_state")``.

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
        #: the reset seed of the current episode (None before the first reset).
        self.episode_seed: int | None = None
        # A seed the next seedless reset uses before the schedule goes on (set by set_schedule_state).
        self._restart_seed: int | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is None:
            if self._restart_seed is not None:
                seed, self._restart_seed = self._restart_seed, None
            else:
                seed = self._next_seed()
        else:
            seed = check_seed(seed)
            if self.strict and seed not in self._pool:
                raise ValueError(
                    f"reset(seed={seed}) is outside this SeedSchedule's pool ({len(self.seeds)} seeds from "
                    f"{min(self.seeds)} to {max(self.seeds)}) and strict=True; reset without a seed to use the pool"
                )
        obs, info = self.env.reset(seed=seed, options=options)
        self.episode_seed = seed
        info["reset_seed"] = seed
        return obs, info

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["reset_seed"] = self.episode_seed
        return obs, reward, terminated, truncated, info

    def get_schedule_state(self) -> dict[str, Any]:
        """Where the schedule is, as JSON types: the next seed's index and the current episode's seed.

        Example:
            >>> import gymnasium as gym
            >>> env = SeedSchedule(gym.make("CartPole-v1"), seeds=[5, 6, 7])
            >>> _ = env.reset(); _ = env.reset()
            >>> env.get_schedule_state()
            {'position': 2, 'episode_seed': 6, 'n_seeds': 3, 'first_seed': 5, 'last_seed': 7}
        """
        return {"position": self.position, "episode_seed": self.episode_seed, "n_seeds": len(self.seeds),
                "first_seed": self.seeds[0], "last_seed": self.seeds[-1]}

    def set_schedule_state(self, state: dict[str, Any], restart_episode: bool = True) -> None:
        """Continue from a ``get_schedule_state()`` of a schedule over the same pool.

        With ``restart_episode`` (what a resumed training run wants) the next seedless reset starts
        the saved state's current episode again from its own seed, and the schedule goes on after it
        as it would have: the environment's mid-episode state cannot be restored, and the episode
        was not finished, so its seed is not skipped. Without it, the next reset takes the next
        scheduled seed. A state from another pool is refused.

        Example:
            >>> import gymnasium as gym
            >>> a = SeedSchedule(gym.make("CartPole-v1"), seeds=[5, 6, 7])
            >>> _ = a.reset(); _ = a.reset()
            >>> b = SeedSchedule(gym.make("CartPole-v1"), seeds=[5, 6, 7])
            >>> b.set_schedule_state(a.get_schedule_state())
            >>> [b.reset()[1]["reset_seed"] for _ in range(3)]
            [6, 7, 5]
        """
        if not isinstance(state, dict):
            raise TypeError(f"state must be a dict from get_schedule_state(), got {type(state).__name__}")
        mine = self.get_schedule_state()
        missing = sorted(set(mine) - set(state))
        if missing:
            raise ValueError(f"schedule state {state!r} lacks {missing}; it was not made by get_schedule_state()")
        pool = {k: state[k] for k in ("n_seeds", "first_seed", "last_seed")}
        if pool != {k: mine[k] for k in pool}:
            raise ValueError(
                f"schedule state is of a pool of {state['n_seeds']} seeds from {state['first_seed']} to "
                f"{state['last_seed']}, this SeedSchedule has {len(self.seeds)} seeds from {self.seeds[0]} to "
                f"{self.seeds[-1]}: resume with the same training seeds and number of envs"
            )
        position = state["position"]
        if isinstance(position, bool) or not isinstance(position, int) or not 0 <= position <= len(self.seeds):
            raise ValueError(f"schedule state position must be an integer in [0, {len(self.seeds)}], got {position!r}")
        episode_seed = state["episode_seed"]
        if episode_seed is not None:
            episode_seed = check_seed(episode_seed, "schedule state episode_seed")
            if self.strict and episode_seed not in self._pool:
                raise ValueError(f"schedule state episode_seed {episode_seed} is not in this strict SeedSchedule's pool")
        self.position = position
        self._restart_seed = episode_seed if restart_episode else None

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
