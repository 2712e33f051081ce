"""Held-out reset seeds: disjoint training and evaluation pools, and the checks that keep them so.

The MetaDrive lesson: a scenario sampler that maps ``seed % num_scenarios`` puts "held-out"
seeds back into the training set without any error. ``HeldOutSeeds.check`` catches that when the
mapping is known; ``find_aliases`` catches it empirically when it is not.

What ``find_aliases`` compares: an env that knows what decides its scenario says so in its reset
info, ``info["scenario_fingerprint"]`` (a str: the vlmsafe/* envs write the MetaDrive scenario
they really build, the CarReach and RaceTrack layout, the highway traffic); otherwise the first
observation and ``info["frame"]``, which for some envs (MetaDrive's lidar on the start block)
look the same in every scenario. A collapse of the fingerprints far below the number of seeds
is warned about.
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
#: The reset-info key an env fills with a str saying what decides its scenario (see ``scenario_fingerprint``).
SCENARIO_FINGERPRINT_KEY = "scenario_fingerprint"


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

    Pools that share a seed raise ValueError here, listing the shared seeds.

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
        overlap = self.overlap()
        if overlap:  # held-out pools that share a seed are never right: refused here, not at check()
            raise ValueError(f"training and evaluation seed pools overlap on {_preview(overlap)}; make them disjoint")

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
        """Raise ValueError listing the offending seeds if the pools alias (pools that overlap are refused when made)."""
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
        fingerprints: seed -> fingerprint: the env's ``info["scenario_fingerprint"]`` where it
            writes one, else a hex digest of the first observation (and frame).
        reproducible: whether resetting the same seed twice gave the same fingerprint; when False
            the env draws from an unseeded RNG and no fingerprint comparison means anything.
        compared: what the fingerprints are of: ``"info['scenario_fingerprint']"`` or
            ``"the first observation"`` / ``"the first observation and frame"``.
    """

    pairs: list[tuple[int, int]] = field(default_factory=list)
    eval_duplicates: list[list[int]] = field(default_factory=list)
    fingerprints: dict[int, str] = field(default_factory=dict)
    reproducible: bool = True
    compared: str = "the first observation"

    @property
    def ok(self) -> bool:
        """True when no evaluation seed reproduces a training scenario (and the env is seeded)."""
        return self.reproducible and not self.pairs

    @property
    def distinct(self) -> int:
        """How many distinct fingerprints the seeds gave (fewer than the seeds: some share a scenario).

        Example:
            >>> AliasReport(fingerprints={0: "a", 1: "a", 2: "b"}).distinct
            2
        """
        return len(set(self.fingerprints.values()))

    def raise_if_aliased(self) -> None:
        """Raise ValueError if ``ok`` is False, listing the aliased pairs."""
        if not self.reproducible:
            raise ValueError(
                "the env is not reproducible under reset(seed=...): the same seed gave two different initial "
                "scenarios, so held-out seeds cannot be told from training seeds; seed its scenario RNG from reset"
            )
        if self.pairs:
            raise ValueError(
                f"{len(self.pairs)} (train, eval) seed pairs produce the same initial scenario "
                f"(compared: {self.compared}): {_preview(self.pairs)}"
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


def scenario_fingerprint(name: str, **parts: Any) -> str:
    """The str an env writes to its reset info's ``scenario_fingerprint``: what decides its scenario.

    ``name`` names the env (and its fixed settings); each keyword is one thing the scenario is built
    from. Strings, ints, bools and floats are written as they are; arrays, lists and tuples (a
    layout, the traffic's positions) as a 16-hex-digit digest of their values rounded to 6
    decimals, so equal scenarios give equal strings and the string stays short. ``find_aliases``
    compares these strings when an env writes them.

    Example:
        >>> scenario_fingerprint("MetaDrive map=SrCyS", scenario=10000)
        'MetaDrive map=SrCyS scenario=10000'
        >>> a = scenario_fingerprint("CarReach", goal=np.array([0.5, -1.0]), hazards=np.zeros((8, 2)))
        >>> a == scenario_fingerprint("CarReach", goal=np.array([0.5, -1.0 + 1e-9]), hazards=np.zeros((8, 2)))
        True
        >>> a == scenario_fingerprint("CarReach", goal=np.array([0.5, -1.1]), hazards=np.zeros((8, 2)))
        False
    """
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"a scenario fingerprint needs a non-empty name for the env, got {name!r}")
    out = [name]
    for key, value in parts.items():
        if isinstance(value, (str, bool, int, float, np.integer, np.floating)):
            out.append(f"{key}={value}")
        elif isinstance(value, (np.ndarray, list, tuple)):
            out.append(f"{key}={fingerprint(value, decimals=6)[:16]}")
        else:
            raise TypeError(f"scenario fingerprint part {key!r} must be a str, number, bool, array, list or tuple, "
                            f"got {type(value).__name__}")
    return " ".join(out)


def find_aliases(
    env_fn: Callable[[], gym.Env],
    train_seeds: Iterable[int],
    eval_seeds: Iterable[int] = DEFAULT_EVAL_SEEDS,
    use_frame: bool = True,
    decimals: int | None = None,
    progress: bool = False,
    use_scenario_fingerprint: bool = True,
) -> AliasReport:
    """Reset a fresh env with every seed and report seeds that produce the same initial scenario.

    Each seed's reset is fingerprinted by what decides its scenario: the env's own
    ``info["scenario_fingerprint"]`` (a str, see ``scenario_fingerprint``) when its reset info has
    one (the vlmsafe/* envs write it) and ``use_scenario_fingerprint``; otherwise the initial
    observation (and ``info["frame"]`` when ``use_frame`` and present, e.g. under
    ``RenderFrame``). A training seed and an evaluation seed with the same fingerprint are an
    alias. The first evaluation seed is reset twice to check that the env is reproducible at all
    (the same scenario fingerprint, observation and frame). One env is built and reset with each
    seed in turn, as a vector env's worker would be.

    Warns when the seeds give fewer distinct fingerprints than half their number: either the env
    has that few scenarios, or the fingerprint cannot see what differs between them (MetaDrive's
    first lidar view is the same start block in every scenario).

    Example:
        >>> import gymnasium as gym
        >>> report = find_aliases(lambda: gym.make("CartPole-v1"), range(5), range(10000, 10005))
        >>> report.ok, report.compared
        (True, 'the first observation')
    """
    train = _seed_pool(train_seeds, "train")
    evals = _seed_pool(eval_seeds, "eval")
    env = env_fn()
    scenario: dict[int, str | None] = {}
    observed: dict[int, str] = {}
    try:
        seeds = list(dict.fromkeys(train + evals))
        iterator: Iterable[int] = seeds
        if progress:
            from tqdm.auto import tqdm

            iterator = tqdm(seeds, desc="fingerprinting reset seeds", unit="seed")
        frames_seen = False
        for s in iterator:
            scenario[s], observed[s], has_frame = _reset_fingerprints(env, s, use_frame, decimals)
            frames_seen |= has_frame
        again = _reset_fingerprints(env, evals[0], use_frame, decimals)[:2]
    finally:
        env.close()
    reproducible = again == (scenario[evals[0]], observed[evals[0]])
    if not reproducible:
        warnings.warn("find_aliases: the same reset seed gave two different scenarios; the env is not seeded", stacklevel=2)

    written = [s for s in seeds if scenario[s] is not None]
    if written and len(written) < len(seeds):
        missing = [s for s in seeds if scenario[s] is None]
        raise ValueError(
            f"the env wrote info[{SCENARIO_FINGERPRINT_KEY!r}] on the resets of {len(written)} seeds but not of "
            f"{_preview(missing)}: an env that fingerprints its scenario must do so on every reset"
        )
    if written and use_scenario_fingerprint:
        prints = {s: scenario[s] for s in seeds}
        compared = f"info[{SCENARIO_FINGERPRINT_KEY!r}]"
    else:
        prints = observed
        compared = "the first observation and frame" if frames_seen else "the first observation"

    train_by_print: dict[str, list[int]] = defaultdict(list)
    for s in train:
        train_by_print[prints[s]].append(s)
    pairs = [(t, e) for e in evals for t in train_by_print.get(prints[e], [])]
    eval_by_print: dict[str, list[int]] = defaultdict(list)
    for e in evals:
        eval_by_print[prints[e]].append(e)
    duplicates = [group for group in eval_by_print.values() if len(group) > 1]
    report = AliasReport(pairs=pairs, eval_duplicates=duplicates, fingerprints=prints, reproducible=reproducible,
                         compared=compared)
    if report.distinct < len(seeds) / 2:
        hint = "" if compared.startswith("info") else (
            f"; an env can say what decides its scenario with a str in its reset info's "
            f"{SCENARIO_FINGERPRINT_KEY!r} (the vlmsafe/* envs do), which find_aliases then compares")
        warnings.warn(
            f"find_aliases: {len(seeds)} reset seeds gave only {report.distinct} distinct fingerprints of {compared}: "
            f"either the env has that few scenarios ({len(pairs)} (train, eval) pairs share one), or the fingerprint "
            f"does not see what differs between its scenarios{hint}",
            stacklevel=2,
        )
    return report


def _reset_fingerprints(env: gym.Env, seed: int, use_frame: bool, decimals: int | None) -> tuple[str | None, str, bool]:
    """(the env's scenario fingerprint or None, a digest of observation and frame, whether a frame was seen)."""
    obs, info = env.reset(seed=seed)
    written = info.get(SCENARIO_FINGERPRINT_KEY)
    if written is not None and (not isinstance(written, str) or not written):
        raise TypeError(
            f"info[{SCENARIO_FINGERPRINT_KEY!r}] from the reset with seed {seed} must be a non-empty str saying what "
            f"decides the scenario (vlmsafe_wrappers.wrappers.held_out_seeds.scenario_fingerprint builds one), "
            f"got {written!r} ({type(written).__name__})"
        )
    frame = info.get("frame") if use_frame else None
    return written, fingerprint(obs, frame, decimals), frame is not None
