"""Held-out reset seeds: disjoint training and evaluation pools, and the checks that keep them so.

The MetaDrive lesson: a scenario sampler that maps ``seed % num_scenarios`` puts "held-out"
seeds back into the training set without any error. ``HeldOutSeeds.check`` catches that when the
mapping is known; ``find_aliases`` catches it empirically when it is not.
"""

from __future__ import annotations

import hashlib
import os
import warnings
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import gymnasium as gym
import numpy as np

from vlmsafe_wrappers.fileio import StateFileError, read_json, write_json
from vlmsafe_wrappers.validation import check_positive_int, check_seed

#: The paper's evaluation seeds: one deterministic episode on each of 10000..10019.
DEFAULT_EVAL_SEEDS: tuple[int, ...] = tuple(range(10000, 10020))
#: Training reset seeds by default, far below the evaluation range.
DEFAULT_TRAIN_SEEDS: tuple[int, ...] = tuple(range(0, 1000))


def _seed_pool(seeds: Iterable[int], name: str) -> tuple[int, ...]:
    pool = tuple(check_seed(s, f"every seed in {name}") for s in seeds)
    if not pool:
        raise ValueError(f"the {name} seed pool is empty")
    repeated = sorted(s for s, n in Counter(pool).items() if n > 1)
    if repeated:
        raise ValueError(f"the {name} seed pool repeats seeds {_preview(repeated)}; give each seed once")
    return pool


def _preview(items: list, limit: int = 20) -> str:
    shown = ", ".join(str(i) for i in items[:limit])
    return f"[{shown}{', ...' if len(items) > limit else ''}] ({len(items)} in all)"


class HeldOutSeeds:
    """Disjoint reset-seed pools for training and evaluation.

    Args:
        train: training reset seeds (default 0..999).
        eval: evaluation reset seeds (default the paper's 10000..10019).
        num_scenarios: when the env maps a seed to ``seed % num_scenarios`` scenarios (MetaDrive,
            procedurally generated maps), give it so ``check`` can catch aliasing.

    Example:
        >>> seeds = HeldOutSeeds(train=range(0, 100), eval=range(10000, 10020))
        >>> seeds.check()  # passes: disjoint, no scenario count given
        >>> HeldOutSeeds(range(0, 100), range(10000, 10020), num_scenarios=1000).check()
        Traceback (most recent call last):
        ...
        ValueError: 20 evaluation seeds alias a training seed's scenario under seed % 1000: ...
    """

    def __init__(
        self,
        train: Iterable[int] = DEFAULT_TRAIN_SEEDS,
        eval: Iterable[int] = DEFAULT_EVAL_SEEDS,
        num_scenarios: int | None = None,
    ) -> None:
        self.train = _seed_pool(train, "train")
        self.eval = _seed_pool(eval, "eval")
        self.num_scenarios = None if num_scenarios is None else check_positive_int(num_scenarios, "num_scenarios")

    def overlap(self) -> list[int]:
        """Seeds in both pools, sorted."""
        return sorted(set(self.train) & set(self.eval))

    def aliased(self) -> dict[int, int]:
        """Evaluation seeds whose ``seed % num_scenarios`` scenario a training seed also reaches.

        Returns ``{eval_seed: train_seed}`` (one training seed per entry); empty without
        ``num_scenarios``.
        """
        if self.num_scenarios is None:
            return {}
        train_by_scenario: dict[int, int] = {}
        for s in self.train:
            train_by_scenario.setdefault(s % self.num_scenarios, s)
        return {
            s: train_by_scenario[s % self.num_scenarios]
            for s in self.eval
            if s % self.num_scenarios in train_by_scenario
        }

    def check(self) -> None:
        """Raise ValueError listing the offending seeds if the pools overlap or alias."""
        overlap = self.overlap()
        if overlap:
            raise ValueError(f"training and evaluation seed pools overlap on {_preview(overlap)}; make them disjoint")
        aliased = self.aliased()
        if aliased:
            pairs = [f"{e}->{t} (scenario {e % self.num_scenarios})" for e, t in sorted(aliased.items())]
            raise ValueError(
                f"{len(aliased)} evaluation seeds alias a training seed's scenario under seed % {self.num_scenarios}: "
                f"eval->train {_preview(pairs)}; pick evaluation seeds whose scenarios no training seed reaches"
            )

    def train_env(self, env: gym.Env) -> gym.Env:
        """Wrap ``env`` so every reset draws from the training pool (strict: no eval seed gets in)."""
        from vlmsafe_wrappers.wrappers.seed_schedule import SeedSchedule

        self.check()
        return SeedSchedule(env, self.train, cycle=True, strict=True)

    def eval_env(self, env: gym.Env) -> gym.Env:
        """Wrap ``env`` so its resets walk the evaluation pool once, in order."""
        from vlmsafe_wrappers.wrappers.seed_schedule import SeedSchedule

        self.check()
        return SeedSchedule(env, self.eval, cycle=False, strict=True)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form: ``{"train": [...], "eval": [...], "num_scenarios": n or None}``.

        Example:
            >>> HeldOutSeeds([0, 1], [10000]).to_dict()
            {'train': [0, 1], 'eval': [10000], 'num_scenarios': None}
        """
        return {"train": list(self.train), "eval": list(self.eval), "num_scenarios": self.num_scenarios}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "HeldOutSeeds":
        """Rebuild from ``to_dict``'s output; wrong keys or types raise, naming the key.

        Example:
            >>> HeldOutSeeds.from_dict({"train": [0, 1], "eval": [10000], "num_scenarios": None}).eval
            (10000,)
        """
        if not isinstance(data, dict):
            raise TypeError(f"seed-pool data must be a JSON object with keys train, eval, num_scenarios; "
                            f"got {type(data).__name__}")
        missing = {"train", "eval"} - set(data)
        if missing:
            raise ValueError(f"seed-pool data lacks {sorted(missing)}; expected keys train, eval, num_scenarios")
        unexpected = set(data) - {"train", "eval", "num_scenarios"}
        if unexpected:
            raise ValueError(f"seed-pool data has unexpected keys {sorted(unexpected)}; expected train, eval, num_scenarios")
        for key in ("train", "eval"):
            if not isinstance(data[key], list):
                raise TypeError(f"seed-pool {key!r} must be a list of seeds, got {type(data[key]).__name__}")
        return cls(data["train"], data["eval"], data.get("num_scenarios"))

    def save(self, path: str | os.PathLike) -> None:
        """Write the pools as JSON (atomically), so a run's evaluation can prove it never trained on them.

        Example:
            >>> import tempfile, pathlib
            >>> path = pathlib.Path(tempfile.mkdtemp()) / "seeds.json"
            >>> HeldOutSeeds([0, 1], [10000]).save(path)
            >>> HeldOutSeeds.load(path) == HeldOutSeeds([0, 1], [10000])
            True
        """
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | os.PathLike) -> "HeldOutSeeds":
        """Read pools written by ``save``; a missing, empty, truncated or malformed file names itself.

        Raises ``vlmsafe_wrappers.fileio.StateFileError`` (a ValueError) with the path and what is wrong.

        Example:
            >>> import tempfile, pathlib
            >>> path = pathlib.Path(tempfile.mkdtemp()) / "seeds.json"
            >>> _ = path.write_text('{"train": [], "eval": [10000]}')
            >>> HeldOutSeeds.load(path)  # doctest: +ELLIPSIS
            Traceback (most recent call last):
            ...
            vlmsafe_wrappers.fileio.StateFileError: ...seeds.json holds no usable seed pools: the train seed pool is empty
        """
        data = read_json(path, "the held-out seed pools")
        try:
            return cls.from_dict(data)
        except (TypeError, ValueError) as error:
            raise StateFileError(f"{os.fspath(path)} holds no usable seed pools: {error}") from None

    def __eq__(self, other: object) -> bool:
        return isinstance(other, HeldOutSeeds) and self.to_dict() == other.to_dict()

    def __repr__(self) -> str:
        return (
            f"HeldOutSeeds(train={len(self.train)} seeds {min(self.train)}..{max(self.train)}, "
            f"eval={len(self.eval)} seeds {min(self.eval)}..{max(self.eval)}, num_scenarios={self.num_scenarios})"
        )


#: the file a run directory keeps its ``HeldOutSeeds`` in (``vlmsafe_wrappers.runner.rundir``)
SEEDS_FILE = "seeds.json"


def training_seeds_of_run(run_dir: str | os.PathLike) -> frozenset[int]:
    """The reset seeds a run trained on, from its ``seeds.json``.

    Example:
        >>> training_seeds_of_run("runs/ppolag-0")  # doctest: +SKIP
        frozenset({0, 1, ...})
    """
    path = Path(run_dir) / SEEDS_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing: the run does not record its training seeds")
    return frozenset(HeldOutSeeds.load(path).train)


def refuse_training_seeds(seeds: Iterable[int], run_dir: str | os.PathLike) -> None:
    """Raise ValueError if any of ``seeds`` is one the run in ``run_dir`` trained on (held-out means unseen).

    Example:
        >>> refuse_training_seeds(range(10000, 10020), "runs/ppolag-0")  # doctest: +SKIP
    """
    leaked = sorted(set(seeds) & training_seeds_of_run(run_dir))
    if leaked:
        raise ValueError(
            f"evaluation seeds {leaked[:20]}{' ...' if len(leaked) > 20 else ''} are training seeds of "
            f"{Path(run_dir)} (its {SEEDS_FILE}): held-out numbers need seeds the run never trained on"
        )


@dataclass
class AliasReport:
    """What ``find_aliases`` saw: which seeds produced the same initial scenario.

    Attributes:
        pairs: (train_seed, eval_seed) pairs with identical fingerprints.
        eval_duplicates: groups of evaluation seeds that share a scenario with each other (they
            shrink the effective number of evaluation episodes).
        fingerprints: seed -> fingerprint (hex digest).
        reproducible: whether resetting the same seed twice gave the same fingerprint; when False
            the env draws from an unseeded RNG and no fingerprint comparison means anything.
    """

    pairs: list[tuple[int, int]] = field(default_factory=list)
    eval_duplicates: list[list[int]] = field(default_factory=list)
    fingerprints: dict[int, str] = field(default_factory=dict)
    reproducible: bool = True

    @property
    def ok(self) -> bool:
        """True when no evaluation seed reproduces a training scenario (and the env is seeded)."""
        return self.reproducible and not self.pairs

    def raise_if_aliased(self) -> None:
        """Raise ValueError if ``ok`` is False, listing the aliased pairs."""
        if not self.reproducible:
            raise ValueError(
                "the env is not reproducible under reset(seed=...): the same seed gave two different initial "
                "scenarios, so held-out seeds cannot be told from training seeds; seed its scenario RNG from reset"
            )
        if self.pairs:
            raise ValueError(
                f"{len(self.pairs)} (train, eval) seed pairs produce the same initial scenario: {_preview(self.pairs)}"
            )


def fingerprint(obs: Any, frame: np.ndarray | None = None, decimals: int | None = None) -> str:
    """A hex digest of an observation (any Gymnasium space's sample: arrays, dicts, tuples) and frame.

    ``decimals`` rounds float arrays first, for envs whose equal scenarios differ by float noise.

    Example:
        >>> fingerprint(np.zeros(3)) == fingerprint(np.zeros(3)), fingerprint(np.zeros(3)) == fingerprint(np.ones(3))
        (True, False)
    """
    digest = hashlib.sha256()

    def feed(x: Any) -> None:
        if isinstance(x, dict):
            for key in sorted(x):
                digest.update(repr(key).encode())
                feed(x[key])
        elif isinstance(x, (tuple, list)):
            for item in x:
                feed(item)
        else:
            arr = np.asarray(x)
            if decimals is not None and np.issubdtype(arr.dtype, np.floating):
                # +0.0 folds -0.0 into 0.0 so rounding noise around zero does not split a scenario.
                arr = np.round(arr, decimals) + 0.0
            digest.update(str(arr.dtype).encode() + str(arr.shape).encode())
            digest.update(np.ascontiguousarray(arr).tobytes())

    feed(obs)
    if frame is not None:
        feed(frame)
    return digest.hexdigest()


def find_aliases(
    env_fn: Callable[[], gym.Env],
    train_seeds: Iterable[int],
    eval_seeds: Iterable[int] = DEFAULT_EVAL_SEEDS,
    use_frame: bool = True,
    decimals: int | None = None,
    progress: bool = False,
) -> AliasReport:
    """Reset a fresh env with every seed and report seeds that produce the same initial scenario.

    Each seed's initial observation (and ``info["frame"]`` when ``use_frame`` and present, e.g.
    under ``RenderFrame``) is fingerprinted; a training seed and an evaluation seed with the same
    fingerprint are an alias. The first evaluation seed is reset twice to check that the env is
    reproducible at all. One env is built and reset with each seed in turn, as a vector env's
    worker would be.

    Example:
        >>> import gymnasium as gym
        >>> report = find_aliases(lambda: gym.make("CartPole-v1"), range(5), range(10000, 10005))
        >>> report.ok
        True
    """
    train = _seed_pool(train_seeds, "train")
    evals = _seed_pool(eval_seeds, "eval")
    env = env_fn()
    prints: dict[int, str] = {}
    try:
        seeds = list(dict.fromkeys(train + evals))
        iterator: Iterable[int] = seeds
        if progress:
            from tqdm.auto import tqdm

            iterator = tqdm(seeds, desc="fingerprinting reset seeds", unit="seed")
        for s in iterator:
            prints[s] = _reset_fingerprint(env, s, use_frame, decimals)
        reproducible = _reset_fingerprint(env, evals[0], use_frame, decimals) == prints[evals[0]]
    finally:
        env.close()
    if not reproducible:
        warnings.warn("find_aliases: the same reset seed gave two different scenarios; the env is not seeded", stacklevel=2)

    train_by_print: dict[str, list[int]] = defaultdict(list)
    for s in train:
        train_by_print[prints[s]].append(s)
    pairs = [(t, e) for e in evals for t in train_by_print.get(prints[e], [])]
    eval_by_print: dict[str, list[int]] = defaultdict(list)
    for e in evals:
        eval_by_print[prints[e]].append(e)
    duplicates = [group for group in eval_by_print.values() if len(group) > 1]
    return AliasReport(pairs=pairs, eval_duplicates=duplicates, fingerprints=prints, reproducible=reproducible)


def _reset_fingerprint(env: gym.Env, seed: int, use_frame: bool, decimals: int | None) -> str:
    obs, info = env.reset(seed=seed)
    frame = info.get("frame") if use_frame else None
    return fingerprint(obs, frame, decimals)
