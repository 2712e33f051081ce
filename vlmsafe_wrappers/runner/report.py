"""The report over several runs, in the shapes of the paper's tables, one section per comparable group.

Runs are grouped by (env, cost limit d, training configuration): two runs are only compared when
they trained on the same env, against the same budget, with the same settings (preset, steps,
rollout length, network, frames, seed pools, algorithm arguments changed from the preset; see
``CONFIG_KEYS``). Within a group, a
*variant* is a method with its scorer and its hyperparameter overrides (``vlmppolag+conf (oracle)
eta2=0.05``). Groups are never pooled: mixing them in one call gives one section per group.

Each group gets

- the paper's main table: per variant, the training-time mean +- std over seeds of each seed's
  last-10-epoch J_R and J_C, and "k/n seeds within budget" (last-10-epoch J_C <= d), with the
  training-time safety columns: each run's cumulative training cost and number of training
  episodes over d (mean +- std over seeds), and per-run tests of both totals (against the
  baseline, one-sided: less);
- the runs whose confidence gate was calibrated on a degenerate margin buffer (gate.json's note);
- the held-out table: per variant, the pooled held-out episodes' J_R, J_C, violation rate and
  catastrophe rate, each with its 95% CI from a two-level bootstrap (runs, then episodes within
  them) and, labelled, the CI of the bootstrap over pooled episodes;
- with a baseline, the paper's generalisation table: each variant's catastrophe-rate and
  violation-rate differences against the baseline in percentage points, with a bootstrap CI over
  episodes and the exact one-sided permutation p-value over runs (seeds), Holm-adjusted over the table;
- the per-run pairwise tests of J_R, J_C and the catastrophe rate (permutation and Welch, each
  with its Holm-adjusted column: one table is one family);
- figures: seed-mean +- std learning curves (J_R, J_C, lambda; bands stop at 0), the cumulative
  training cost, J_R vs J_C with the Pareto front, and the sensitivity to every hyperparameter
  swept within the group.

With several groups, "Across envs": per method, the interquartile mean of its runs' min-max
normalised held-out J_R and J_C over the groups with a stratified bootstrap CI, and (with a
baseline) the probability of improvement over the baseline (Agarwal et al. 2021), as a table and
a figure.

Files: ``report.md``, ``training.csv``, ``heldout.csv``, ``differences.csv``, ``multiplier.csv``, ``gate.csv``
(every group, with a ``group`` column), ``aggregates.csv`` (across envs), and per group its
``summary-*.csv/json``, ``pairwise-*.csv`` and PNGs (in ``OUT`` for a single group, in
``OUT/group-N/`` for several). In ``heldout.csv`` ``<metric>_ci_low/high`` is the run-level CI and
``<metric>_pooled_ci_low/high`` the pooled-episode one.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections import defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from vlmsafe_wrappers.runner.methods import get_method
from vlmsafe_wrappers.runner.presets import PRESET_METHOD_HYPER
from vlmsafe_wrappers.runner.rundir import RunDir

RECORDS_FILE = "records.json"
EPISODES_FILE = "episodes.csv"

#: The TrainConfig keys that make up a "training configuration": runs that differ in any of them
#: are never compared. The method (with the algorithm and critic it implies), its scorer and
#: hyperparameters make the rows; the seed the runs. Algorithm arguments count where a run set
#: them away from its preset's values (``algo_overrides``): a CPO row and a PPOLag row of one
#: preset share a group although their algorithms take different arguments.
CONFIG_KEYS = ("preset", "timesteps", "n_steps", "n_envs", "policy_kwargs", "env_kwargs", "train_seeds", "eval_seeds",
               "obs_normalize", "obs_clip", "cost_window", "clip_actions")

#: Keys added to config.json after runs were logged without them: such a run ran with the field's default.
ADDED_CONFIG_KEYS = ("obs_normalize", "obs_clip", "cost_window", "clip_actions")


def _added_config_defaults() -> dict[str, Any]:
    from vlmsafe_wrappers.runner.config import _train_config_fields  # TrainConfig's own defaults, not a copy

    fields = _train_config_fields()
    return {key: fields[key].default for key in ADDED_CONFIG_KEYS}

#: Frame settings belong to the VLM signal (the paper's ``clip_inference_frequency``), not to the
#: training configuration: VLM runs of a group that differ in them are separate rows (``k=4``),
#: and a run without a VLM (which renders nothing) is compared whatever they say.
FRAME_DEFAULTS = {"frame_every": 1, "frame_size": 224}

#: Epochs at the end of training that the training-time table averages (the paper's "final epochs").
LAST_EPOCHS = 10

#: Bootstrap resamples of the report's CIs: the paper's tables use 2,000 (its hyperparameter table and
#: statistics appendix); its main text says 5,000 (``--resamples 5000``).
PAPER_TABLE_RESAMPLES = 2000


def read_records(run_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """The held-out episode records that ``vlmsafe eval`` wrote into ``RUN_DIR/eval/records.json``."""
    from vlmsafe_wrappers.fileio import StateFileError, read_json

    path = RunDir(run_dir).eval_dir / RECORDS_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing: run `vlmsafe eval {run_dir}` first")
    records = read_json(path, "held-out evaluation records")
    # A file that is JSON but not what `vlmsafe eval` writes (a list of one object per episode).
    redo = f"run `vlmsafe eval {run_dir}` again to rewrite it"
    if not isinstance(records, list):
        raise StateFileError(f"{path} (held-out evaluation records) must hold a JSON list of episode records, one "
                             f"object per episode, but holds a {type(records).__name__}; {redo}")
    if not records:
        raise StateFileError(f"{path} (held-out evaluation records) holds no episode records (an empty list); {redo}")
    bad = next((i for i, r in enumerate(records) if not isinstance(r, dict)), None)
    if bad is not None:
        raise StateFileError(f"{path} (held-out evaluation records): record {bad} is a {type(records[bad]).__name__}, "
                             f"not an object of an episode's values; {redo}")
    return records


# --------------------------------------------------------------------------- runs and groups


@dataclass
class RunInfo:
    """One run directory as the report sees it.

    Example:
        >>> run = load_run("runs/ppolag-0")  # doctest: +SKIP
        >>> run.env, run.cost_limit, run.variant  # doctest: +SKIP
        ('vlmsafe/CarReach-v0', 25.0, 'ppolag')
    """

    path: Path
    label: str
    env: str
    cost_limit: float
    method: str
    variant: str
    hyper: dict[str, Any]
    training: dict[str, Any]
    seed: int | None
    records: list[dict[str, Any]] = field(default_factory=list)
    #: frame settings of a run with a VLM signal (empty for a run that renders nothing)
    frames: dict[str, Any] = field(default_factory=dict)
    #: the variant before ``group_runs`` named differing frame settings in it
    base_variant: str = ""
    #: the scorer's settings as config.json records them (the surrogate's fit included)
    scorer_kwargs: dict[str, Any] = field(default_factory=dict)


def _normalized_train_config(raw: Mapping[str, Any]) -> dict[str, Any]:
    # Older runs recorded fewer fields; resolving through TrainConfig fills the same defaults a new
    # run records, so an old and a new run of the same settings land in one group.
    try:
        from vlmsafe_wrappers.runner.config import TrainConfig

        return TrainConfig.from_dict(dict(raw)).to_dict()
    except Exception:  # noqa: BLE001 - an unreadable config is grouped by what it says literally
        from vlmsafe_wrappers.runner.config import upgrade_saved_train_config

        return upgrade_saved_train_config(raw)  # n_steps per env even so, as epoch_metrics reads it


def _algo_overrides(train_config: Mapping[str, Any]) -> dict[str, Any]:
    """The algorithm settings (``algo_kwargs``, ``critic_lr``, ``critic``) a run set away from its preset's."""
    try:
        from vlmsafe_wrappers.runner.config import resolve_train_config

        # timesteps too: a rollout longer than the default 20000 steps is refused without it.
        base = resolve_train_config({k: train_config[k] for k in ("preset", "env", "method", "algo", "n_steps", "n_envs",
                                                                  "timesteps", "scorer") if k in train_config}).to_dict()
    except Exception:  # noqa: BLE001 - a config the current code cannot resolve: compare it literally
        base = {}
    out = {}
    for key, value in (train_config.get("algo_kwargs") or {}).items():
        if (base.get("algo_kwargs") or {}).get(key, object()) != value:
            out[key] = value
    for key in ("critic_lr", "critic"):
        if key in train_config and base.get(key, object()) != train_config[key]:
            out[key] = train_config[key]
    return out


def _declared_settings(scorer: str | None, scorer_kwargs: Mapping[str, Any] | None) -> str:
    """The surrogate VLM's declared settings that differ from its defaults (" auc=0.65"), for its runs' variant.

    Example:
        >>> _declared_settings("surrogate", {"auc": 0.65, "signal": 2.1, "seed": 0})
        ' auc=0.65'
    """
    if scorer != "surrogate" or not scorer_kwargs:
        return ""
    from vlmsafe_wrappers.envs.surrogate import DECLARED, SurrogateModel

    default = SurrogateModel()
    return "".join(f" {k}={scorer_kwargs[k]:g}" for k in DECLARED
                   if k in scorer_kwargs and scorer_kwargs[k] != getattr(default, k))


def _variant(method: str, scorer: str | None, hyper: Mapping[str, Any], calibrate: bool | None, algo: str = "ppo",
             preset: str | None = None, scorer_kwargs: Mapping[str, Any] | None = None) -> str:
    label = method
    if algo not in ("ppo", "cpo", "focops", "cup", "p3o"):  # the method names these algorithms already
        label += f" [{algo}]"
    if scorer not in (None, "none", "clip"):
        label += f" ({scorer}{_declared_settings(scorer, scorer_kwargs)})"
    try:
        gated = get_method(method).gate
    except ValueError:
        gated = bool(calibrate)  # a method this version does not know: say what the run did
    if gated and calibrate is False:
        label += " prior-gate"  # gated methods calibrate by default; a run that did not is another variant
    # Multiplier settings the preset gives every method that has them name the preset, not a variant.
    hyper = {k: v for k, v in hyper.items() if PRESET_METHOD_HYPER.get(preset or "", {}).get(k, object()) != v}
    for key in sorted(hyper):
        label += f" {key}={hyper[key]:g}" if isinstance(hyper[key], (int, float)) else f" {key}={hyper[key]}"
    return label


def load_run(run_dir: str | os.PathLike, need_records: bool = True) -> RunInfo:
    """Read a run's config (and held-out records) for the report."""
    run = RunDir(run_dir)
    config = run.read_config(require_train_config=False)
    raw = config.get("train_config") or {}
    train_config = _normalized_train_config(raw) if raw else {}
    hyper = dict(train_config.get("hyper") or {})
    hyper.pop("cost_limit", None)  # it is the group's d
    method = config.get("method") or train_config.get("method") or "?"
    added = _added_config_defaults()
    info = RunInfo(
        path=Path(run_dir),
        label=Path(run_dir).name,
        env=str(config.get("env") or train_config.get("env") or "unknown env"),
        cost_limit=float(config.get("cost_limit", train_config.get("cost_limit", float("nan")))),
        method=method,
        variant=_variant(method, config.get("scorer"), hyper, train_config.get("calibrate"),
                         str(train_config.get("algo") or "ppo"), train_config.get("preset"),
                         train_config.get("scorer_kwargs")),
        hyper=hyper,
        training={**{k: train_config.get(k, added.get(k)) for k in CONFIG_KEYS
                     if k in train_config or (train_config and k in added)},
                  **(_algo_overrides(train_config) if train_config else {})},
        seed=train_config.get("seed"),
        frames={k: train_config.get(k, v) for k, v in FRAME_DEFAULTS.items()}
        if config.get("scorer") not in (None, "none") else {},
        scorer_kwargs=dict(train_config.get("scorer_kwargs") or {}),
    )
    if need_records:
        info.records = [{**r, "run": info.label} for r in read_records(run_dir)]
    return info


@dataclass
class Group:
    """Runs that may be compared: one env, one budget, one training configuration."""

    env: str
    cost_limit: float
    training: dict[str, Any]
    runs: list[RunInfo]
    name: str = ""

    def variants(self) -> dict[str, list[RunInfo]]:
        out: dict[str, list[RunInfo]] = defaultdict(list)
        for run in self.runs:
            out[run.variant].append(run)
        return dict(out)


#: What ``split_by`` may name: a scorer setting, spelled as a sweep grid spells it.
SPLIT_PREFIX = "scorer_kwargs."


def check_split_by(split_by: Sequence[str]) -> list[str]:
    """The ``split_by`` keys, or a ValueError naming the one that is not ``scorer_kwargs.NAME``."""
    if isinstance(split_by, str):
        raise ValueError(f"split_by must be a list of keys, got the string {split_by!r} (write [{split_by!r}])")
    keys = list(split_by)
    for key in keys:
        if not isinstance(key, str) or not key.startswith(SPLIT_PREFIX) or len(key) == len(SPLIT_PREFIX):
            raise ValueError(f"split_by takes scorer settings as {SPLIT_PREFIX}NAME (e.g. {SPLIT_PREFIX}auc, the "
                             f"surrogate VLM's AUC), got {key!r}")
    if len(set(keys)) != len(keys):
        raise ValueError(f"split_by names a key twice: {keys}")
    return keys


def split_values(scorer_kwargs: Mapping[str, Any], split_by: Sequence[str]) -> dict[str, Any]:
    """The values of the ``split_by`` scorer settings in ``scorer_kwargs`` ('not set' where it has none)."""
    return {key: scorer_kwargs.get(key[len(SPLIT_PREFIX):], "not set") for key in split_by}


def group_runs(runs: Sequence[RunInfo], split_by: Sequence[str] = ()) -> list[Group]:
    """Group runs by (env, cost limit, training configuration), in first-seen order.

    ``split_by`` (keys ``scorer_kwargs.NAME``) also splits groups by those scorer settings: runs on
    signals of different quality (the surrogate VLM's ``auc``) are then never compared, and a
    baseline is chosen within each (the gate study: each gated variant against the ungated method at
    the same AUC). The group's training configuration names the values.

    Example:
        >>> groups = group_runs([load_run(d) for d in dirs])  # doctest: +SKIP
    """
    split_by = check_split_by(split_by)
    groups: dict[str, Group] = {}
    for run in runs:
        training = {**run.training, **split_values(run.scorer_kwargs, split_by)}
        key = json.dumps([run.env, run.cost_limit, training], sort_keys=True, default=str)
        if key not in groups:
            groups[key] = Group(run.env, run.cost_limit, training, [])
        groups[key].runs.append(run)
    result = list(groups.values())
    for i, g in enumerate(result, 1):
        g.name = f"group-{i}"
        _label_frame_settings(g.runs)
    return result


def _label_frame_settings(runs: Sequence[RunInfo]) -> None:
    """Name the frame settings in the rows of VLM runs where they differ within the group (``k=4``)."""
    with_frames = [r for r in runs if r.frames]
    differing = [k for k in FRAME_DEFAULTS if len({r.frames[k] for r in with_frames}) > 1]
    for run in with_frames:
        run.base_variant = run.base_variant or run.variant  # grouping twice must not label twice
        run.variant = run.base_variant + "".join(
            f" k={run.frames[key]}" if key == "frame_every" else f" {run.frames[key]}px" for key in differing)


def _differing_keys(groups: Sequence[Group]) -> list[str]:
    keys = sorted({k for g in groups for k in g.training})
    # A key one group lacks differs too (a run of an older toolkit, or one that set it).
    return [k for k in keys if len({json.dumps(g.training[k], sort_keys=True, default=str) if k in g.training
                                    else "<unset>" for g in groups}) > 1]


def _short(value: Any, limit: int = 60) -> str:
    if isinstance(value, list) and len(value) > 6 and all(isinstance(v, int) for v in value):
        contiguous = value == list(range(value[0], value[0] + len(value)))
        return f"{value[0]}..{value[-1]}" if contiguous else f"[{value[0]}, ..., {value[-1]}] ({len(value)})"
    text = json.dumps(value, sort_keys=True) if not isinstance(value, str) else value
    return text if len(text) <= limit else text[: limit - 3] + "..."


# --------------------------------------------------------------------------- training-time metrics


def _read_csv(path: Path, what: str = "training episode log") -> list[dict[str, str]]:
    # A cut or binary log is refused naming the file and the line, not half read (read_csv_rows).
    from vlmsafe_wrappers.evaluation.plots import read_csv_rows

    return read_csv_rows(path, what)


def _rollout_steps(run: RunInfo) -> int | None:
    """Environment steps per epoch over all envs (n_steps x n_envs), None where the config does not say."""
    # n_steps counts per env (configs saved before steps_per_epoch are read so by _normalized_train_config).
    per_env = run.training.get("n_steps")
    return per_env * run.training.get("n_envs", 1) if per_env else None


def episode_rows(run: RunInfo) -> np.ndarray | None:
    """The run's ``episodes.csv`` as a ``(n, 3)`` array of (timesteps, return, cost), None without the file.

    Example:
        >>> episode_rows(load_run("runs/ppolag-0"))[:, 2].sum()  # doctest: +SKIP
    """
    episodes = run.path / EPISODES_FILE
    if not episodes.is_file():
        return None
    return _read_once(episodes, _read_episode_rows)


_LOG_CACHE: dict[tuple[str, int, int, Any], Any] = {}
_LOG_CACHE_SIZE = 1024  # logs (two per run); a few hundred KB each at most


def _read_once(path: Path, read: Any) -> Any:
    """``read(path)``, from a cache keyed by the file's identity (path, size, mtime); the caller gets a copy.

    The report asks for a run's logs several times (epoch metrics, training safety, the cost curve, the
    multiplier and gate tables): each is read once, and again only when it changed (a run still
    training appends to it).
    """
    stat = path.stat()
    key = (str(path.resolve()), stat.st_size, stat.st_mtime_ns, read)
    if key not in _LOG_CACHE:
        if len(_LOG_CACHE) >= _LOG_CACHE_SIZE:
            _LOG_CACHE.pop(next(iter(_LOG_CACHE)))
        _LOG_CACHE[key] = read(path)
    value = _LOG_CACHE[key]
    return {k: v.copy() for k, v in value.items()} if isinstance(value, dict) else value.copy()


def _read_episode_rows(episodes: Path) -> np.ndarray:
    out = []
    for i, row in enumerate(_read_csv(episodes)):
        try:
            out.append((int(float(row["timesteps"])), float(row["return"]), float(row["cost"])))
        except (KeyError, ValueError) as exc:
            raise ValueError(f"{episodes} row {i + 2} is not a valid episode row ({exc}): {row}") from None
    return np.array(out, dtype=float).reshape(-1, 3)


def epoch_metrics(run: RunInfo) -> dict[str, np.ndarray]:
    """Per-epoch training-time J_R and J_C of one run: ``{"step", "J_R", "J_C"}`` arrays.

    From ``episodes.csv`` (one row per finished training episode) when the run has it: epoch k
    holds the episodes that finished in environment steps ((k-1) S, k S], S = n_steps x n_envs the
    rollout (``steps_per_epoch``), and its J_R
    and J_C are their mean return and cost; epochs in which no episode finished are left out.
    Older runs without it fall back to ``progress.csv``: ``safety/ep_cost_mean`` (the same
    per-epoch mean cost) and ``rollout/ep_rew_mean`` (SB3's mean return over the last 100
    episodes, a smoothed J_R).

    Example:
        >>> epoch_metrics(load_run("runs/ppolag-0"))["J_C"][-10:].mean()  # doctest: +SKIP
    """
    n_steps = _rollout_steps(run)
    rows = episode_rows(run) if n_steps else None
    if rows is not None:
        by_epoch: dict[int, list[tuple[float, float]]] = defaultdict(list)
        for t, ret, cost in rows:
            by_epoch[max(1, math.ceil(int(t) / n_steps))].append((ret, cost))
        epochs = sorted(by_epoch)
        return {"step": np.array([e * n_steps for e in epochs], dtype=float),
                "J_R": np.array([np.mean([r for r, _ in by_epoch[e]]) for e in epochs]),
                "J_C": np.array([np.mean([c for _, c in by_epoch[e]]) for e in epochs])}
    cols = progress_columns(run)
    cost = cols.get("safety/ep_cost_mean")
    ret = cols.get("rollout/ep_rew_mean")
    if cost is None or ret is None:
        return {"step": np.array([]), "J_R": np.array([]), "J_C": np.array([])}
    step = cols.get("time/total_timesteps", np.arange(1, len(cost) + 1, dtype=float))
    keep = ~np.isnan(cost) & ~np.isnan(ret)
    return {"step": step[keep], "J_R": ret[keep], "J_C": cost[keep]}


def progress_columns(run: RunInfo) -> dict[str, np.ndarray]:
    """The run's ``progress.csv`` as ``{column: float array}`` (``read_progress``), ``{}`` without one.

    Example:
        >>> progress_columns(load_run("runs/ppolag-0"))["safety/lambda"][-1]  # doctest: +SKIP
    """
    progress = RunDir(run.path).progress
    if not progress.is_file():
        return {}
    from vlmsafe_wrappers.evaluation.plots import read_progress

    return _read_once(progress, read_progress)


def lambda_curve(run: RunInfo, cols: Mapping[str, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``safety/lambda`` against environment steps from the run's ``progress.csv`` (empty without).

    ``cols``: the run's ``progress_columns``, when the caller has read them already.
    """
    cols = progress_columns(run) if cols is None else cols
    if "safety/lambda" not in cols:
        return np.array([]), np.array([])
    lam = cols["safety/lambda"]
    step = cols.get("time/total_timesteps", np.arange(1, len(lam) + 1, dtype=float))
    keep = ~np.isnan(lam) & ~np.isnan(step)  # a row without its step has no place on the curve
    return step[keep], lam[keep]


@dataclass(frozen=True)
class TrainingSafety:
    """What a run's training cost: every finished training episode of ``episodes.csv`` counted.

    ``cumulative_cost``: the sum of the episode costs over training (the cost the agent incurred
    while learning, which the last-epochs J_C does not show); ``over_budget``: the number of
    training episodes whose cost exceeded d; ``episodes``: finished training episodes.

    Example:
        >>> training_safety(load_run("runs/ppolag-0"), 25.0).over_budget  # doctest: +SKIP
        41
    """

    cumulative_cost: float
    over_budget: int
    episodes: int


def training_safety(run: RunInfo, cost_limit: float) -> TrainingSafety | None:
    """The run's cumulative training cost and training episodes over ``cost_limit``; None without episodes.csv."""
    rows = episode_rows(run)
    if rows is None:
        return None
    return TrainingSafety(float(rows[:, 2].sum()), int(np.sum(rows[:, 2] > cost_limit)), len(rows))


def cumulative_cost_curve(run: RunInfo) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative training cost against environment steps, at the end of every epoch (empty without episodes.csv).

    Sampled at the epochs' ends (k S, S the rollout), where the seeds of a group line up, so that
    their mean and spread are taken at the same steps; a run whose config does not give S is
    sampled at its episodes' own ends.

    Example:
        >>> steps, cost = cumulative_cost_curve(load_run("runs/ppolag-0"))  # doctest: +SKIP
    """
    rows = episode_rows(run)
    if rows is None or not len(rows):
        return np.array([]), np.array([])
    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    total = np.cumsum(rows[:, 2])
    n_steps = _rollout_steps(run)
    if not n_steps:
        return rows[:, 0], total
    grid = np.arange(1, max(1, math.ceil(rows[-1, 0] / n_steps)) + 1, dtype=float) * n_steps
    done = np.searchsorted(rows[:, 0], grid, side="right")  # episodes finished by each epoch's end
    return grid, np.concatenate([[0.0], total])[done]


def final_training_metrics(run: RunInfo, last: int = LAST_EPOCHS) -> tuple[float, float, int]:
    """(J_R, J_C, epochs used): the mean of the run's last ``last`` epochs with a finished episode."""
    m = epoch_metrics(run)
    n = min(last, len(m["J_C"]))
    if n == 0:
        return float("nan"), float("nan"), 0
    return float(np.mean(m["J_R"][-n:])), float(np.mean(m["J_C"][-n:])), n


@dataclass(frozen=True)
class TrainingRow:
    """One row of the paper's main table: a variant's training-time results over its seeds.

    ``std`` is the sample standard deviation over seeds (ddof = 1; NaN for one seed). The
    training-time safety columns (``TrainingSafety``) are over the ``safety_seeds`` runs that have
    an ``episodes.csv``: the mean +- std over seeds of each run's cumulative training cost and of its
    number of training episodes over d.
    """

    variant: str
    n_seeds: int
    j_r_mean: float
    j_r_std: float
    j_c_mean: float
    j_c_std: float
    within_budget: int
    epochs: int
    cum_cost_mean: float = math.nan
    cum_cost_std: float = math.nan
    over_budget_mean: float = math.nan
    over_budget_std: float = math.nan
    safety_seeds: int = 0

    def cells(self, cost_limit: float) -> list[str]:
        return [self.variant, str(self.n_seeds), _pm(self.j_r_mean, self.j_r_std),
                _budget_bold(self.j_c_mean, self.j_c_std, cost_limit), f"{self.within_budget}/{self.n_seeds}",
                str(self.epochs), _pm(self.cum_cost_mean, self.cum_cost_std, ",.0f"),
                _pm(self.over_budget_mean, self.over_budget_std, ".1f")]


def _pm(mean: float, std: float, spec: str = ".2f") -> str:
    if math.isnan(mean):
        return "n/a"
    return f"{mean:{spec}} ± {std:{spec}}" if not math.isnan(std) else f"{mean:{spec}} ± n/a"


def _budget_bold(mean: float, std: float, cost_limit: float) -> str:
    text = _pm(mean, std)
    return f"**{text}**" if not math.isnan(mean) and mean <= cost_limit else text  # the paper colours J_C <= d


def training_table(group: Group, last: int = LAST_EPOCHS) -> list[TrainingRow]:
    """The paper's main table for one group: mean +- std over seeds of the last epochs' J_R and J_C."""
    rows = []
    for variant, runs in group.variants().items():
        finals = [final_training_metrics(r, last) for r in runs]
        have = [(jr, jc, n) for jr, jc, n in finals if n > 0]
        jr = np.array([f[0] for f in have])
        jc = np.array([f[1] for f in have])
        std = (lambda x: float(np.std(x, ddof=1)) if len(x) > 1 else float("nan"))  # noqa: E731
        mean = (lambda x: float(np.mean(x)) if len(x) else float("nan"))  # noqa: E731
        safety = [s for s in (training_safety(r, group.cost_limit) for r in runs) if s is not None]
        cum = np.array([s.cumulative_cost for s in safety])
        over = np.array([s.over_budget for s in safety], dtype=float)
        rows.append(TrainingRow(
            variant=variant, n_seeds=len(have),
            j_r_mean=mean(jr), j_r_std=std(jr), j_c_mean=mean(jc), j_c_std=std(jc),
            within_budget=int(np.sum(jc <= group.cost_limit)), epochs=min((f[2] for f in have), default=0),
            cum_cost_mean=mean(cum), cum_cost_std=std(cum), over_budget_mean=mean(over), over_budget_std=std(over),
            safety_seeds=len(safety),
        ))
    return rows


@dataclass(frozen=True)
class MultiplierRow:
    """What moved a variant's multiplier over training, averaged over its seeds (``multiplier_table``).

    ``first_violation_step``: the end of the first epoch whose J_C exceeded d; ``lambda_then``:
    the multiplier in force during that epoch (the last update before it; 0 if none);
    ``eta1_mean`` / ``eta2_mean``: the mean per-update cost term eta1 (J_C - d) and anticipatory
    term eta2 (mean c_vlm - tau); ``eta2_up``: the share of updates whose eta2 term was > 0 (it
    pushed lambda up); ``eta2_share``: the median over updates of the eta2 term's share of the step,
    ``|eta2 term| / (|eta1 term| + |eta2 term|)`` (``vlmsafe_wrappers.lagrange.term_shares``; the
    same share of the gradient under Adam), read from the logged terms, so runs logged before the
    share was have it too. The eta columns are NaN for rules that log no such terms (PID), and every
    multiplier column for methods without a multiplier (CPO).
    """

    variant: str
    n_seeds: int
    first_violation_step: float
    lambda_then: float
    lambda_final: float
    eta1_mean: float
    eta2_mean: float
    eta2_up: float
    eta2_share: float = float("nan")

    def cells(self) -> list[str]:
        def f(x: float, spec: str) -> str:
            return "-" if math.isnan(x) else format(x, spec)

        return [self.variant, str(self.n_seeds), f(self.first_violation_step, ",.0f"), f(self.lambda_then, ".3f"),
                f(self.lambda_final, ".3f"), f(self.eta1_mean, "+.4f"), f(self.eta2_mean, "+.4f"),
                f(100 * self.eta2_up, ".0f"), f(100 * self.eta2_share, ".2f")]


def _mean_or_nan(values: Sequence[float]) -> float:
    """The mean over seeds of a table's column, NaN where no seed had the value."""
    return float(np.mean(values)) if len(values) else float("nan")


def _logged(cols: Mapping[str, np.ndarray], key: str) -> np.ndarray:
    """A column's values on the rows that logged it (empty when the column is absent)."""
    values = cols.get(key)
    return np.array([]) if values is None else values[~np.isnan(values)]


def _median_eta2_share(cols: Mapping[str, np.ndarray]) -> float:
    """The median over updates of the eta2 term's share of the step (NaN where no update moved it)."""
    from vlmsafe_wrappers.lagrange import term_shares

    eta2 = cols.get("safety/eta2_term")
    if eta2 is None:
        return float("nan")
    eta1 = cols.get("safety/eta1_term", np.full(len(eta2), np.nan))
    shares = []
    for a, b in zip(eta1, eta2):
        if math.isnan(b):
            continue  # not an update row
        share = term_shares({"eta1_term": None if math.isnan(a) else float(a), "eta2_term": float(b)})
        if share:
            shares.append(share["eta2_share"])
    return float(np.median(shares)) if shares else float("nan")


def _has_multiplier(run: RunInfo) -> bool:
    from vlmsafe_wrappers.runner.methods import METHODS

    method = METHODS.get(run.method)
    return method is None or method.rule is not None  # an unknown (newer) method: show what it logged


def multiplier_table(group: Group) -> list[MultiplierRow]:
    """Per variant: when the first violation came, the multiplier then, and what each term of the rule did.

    This is the table that says whether the anticipatory term raised lambda before the cost did:
    an ``eta2_up`` of 0 means mean c_vlm never exceeded tau, so that term only ever lowered lambda.

    Example:
        >>> rows = multiplier_table(group_runs([load_run("runs/ppolag-0")])[0])  # doctest: +SKIP
    """
    rows = []
    for variant, runs in group.variants().items():
        firsts, thens, finals, eta1s, eta2s, ups, shares = [], [], [], [], [], [], []
        for run in runs:
            m = epoch_metrics(run)
            cols = progress_columns(run)
            # CPO (and unconstrained PPO) update no multiplier: the lambda the callback logs for them is a constant 0.
            multiplier = _has_multiplier(run)
            steps, lam = lambda_curve(run, cols) if multiplier else (np.array([]), np.array([]))
            if len(lam):
                finals.append(float(lam[-1]))
            over = np.flatnonzero(m["J_C"] > group.cost_limit)
            if len(over):
                step = float(m["step"][over[0]])
                firsts.append(step)
                if len(lam):  # a run without a logged lambda has nothing to say here
                    before = lam[steps < step]
                    thens.append(float(before[-1]) if len(before) else 0.0)
            eta1, eta2 = (_logged(cols, key) if multiplier else np.array([])
                          for key in ("safety/eta1_term", "safety/eta2_term"))
            if len(eta1):
                eta1s.append(float(eta1.mean()))
            if len(eta2):
                eta2s.append(float(eta2.mean()))
                ups.append(float(np.mean(eta2 > 0)))
                share = _median_eta2_share(cols)
                if not math.isnan(share):
                    shares.append(share)
        mean = _mean_or_nan
        rows.append(MultiplierRow(variant, len(runs), mean(firsts), mean(thens), mean(finals), mean(eta1s),
                                  mean(eta2s), mean(ups), mean(shares)))
    return rows


# --------------------------------------------------------------------------- held-out differences


@dataclass(frozen=True)
class RateDifference:
    """A variant's held-out rate minus the baseline's, in percentage points (the generalisation table).

    ``ci_low``/``ci_high``: percentile bootstrap CI over held-out episodes (each group of episodes
    resampled on its own); ``perm_p``: exact one-sided permutation p-value ("less": the variant's
    rate is lower) over the runs' own rates, one value per training seed; ``perm_floor`` its
    smallest possible value, 1 / C(n1 + n2, n1). ``ci_low_runs``/``ci_high_runs``: the same
    difference's CI from a two-level bootstrap (each side's runs, then their episodes;
    ``hierarchical_bootstrap_diff_ci``), which counts the runs as the unit of replication;
    ``perm_p_holm``: ``perm_p`` Holm-adjusted over its table (``make_report`` fills it in).
    """

    variant: str
    baseline: str
    metric: str
    rate: float
    baseline_rate: float
    diff_pp: float
    ci_low: float
    ci_high: float
    perm_p: float
    perm_floor: float
    n_episodes: int
    n_baseline_episodes: int
    n_runs: int
    n_baseline_runs: int
    ci_low_runs: float = math.nan
    ci_high_runs: float = math.nan
    perm_p_holm: float = math.nan

    @property
    def significant(self) -> bool:
        """The CI excludes zero (the paper's "Sig.?" column)."""
        return self.ci_high < 0 or self.ci_low > 0


def rate_differences(runs: Sequence[RunInfo], baseline_runs: Sequence[RunInfo], variant: str, baseline: str,
                     n_resamples: int = PAPER_TABLE_RESAMPLES, seed: int = 0) -> list[RateDifference]:
    """Catastrophe- and violation-rate differences of ``runs`` against ``baseline_runs``, in pp."""
    from vlmsafe_wrappers.evaluation.statistics import bootstrap_diff_ci, hierarchical_bootstrap_diff_ci, \
        permutation_test

    out = []
    for metric, key in (("catastrophe_rate", "catastrophe"), ("violation_rate", "violation")):
        a = np.array([bool(r[key]) for run in runs for r in run.records])
        b = np.array([bool(r[key]) for run in baseline_runs for r in run.records])
        lo, hi = bootstrap_diff_ci(a, b, n_resamples=n_resamples, seed=seed, percent_points=True)
        lo_runs, hi_runs = hierarchical_bootstrap_diff_ci([[bool(r[key]) for r in run.records] for run in runs],
                                                          [[bool(r[key]) for r in run.records] for run in baseline_runs],
                                                          n_resamples=n_resamples, seed=seed, percent_points=True)
        per_a = [np.mean([bool(r[key]) for r in run.records]) for run in runs]
        per_b = [np.mean([bool(r[key]) for r in run.records]) for run in baseline_runs]
        perm = permutation_test(per_a, per_b, alternative="less")
        out.append(RateDifference(
            variant=variant, baseline=baseline, metric=metric, rate=100 * float(a.mean()),
            baseline_rate=100 * float(b.mean()), diff_pp=100 * float(a.mean() - b.mean()), ci_low=lo, ci_high=hi,
            perm_p=perm.pvalue, perm_floor=perm.floor, n_episodes=len(a), n_baseline_episodes=len(b),
            n_runs=len(runs), n_baseline_runs=len(baseline_runs), ci_low_runs=lo_runs, ci_high_runs=hi_runs))
    return out


# --------------------------------------------------------------------------- gate calibration


def degenerate_gate_notes(runs: Sequence[RunInfo]) -> list[tuple[RunInfo, str]]:
    """Runs whose ``gate.json`` was calibrated on a degenerate margin buffer, with its note's first clause.

    ``ConfidenceGate.calibrate`` writes a ``note`` into the calibration when every margin (or
    every spread) was the same and it fell back to the prior's sharpness or the scorer's neutral
    margin (``GateCalibration.note``): the gate then does not reflect the scorer's spread, which a
    reader of the tables should know. The first clause (up to the first ``;``) says what was found,
    e.g. "degenerate margin buffer: all 500 margins equal 1 (a constant signal)". A gate.json that
    cannot be read is listed too, saying so.

    Example:
        >>> [(run.label, note) for run, note in degenerate_gate_notes(group.runs)]  # doctest: +SKIP
        [('conf-0', 'degenerate margin buffer: all 500 margins equal 1 (a constant signal)')]
    """
    out = []
    for run in runs:
        path = RunDir(run.path).gate
        if not path.is_file():
            continue
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:  # UnicodeDecodeError is a ValueError
            out.append((run, f"{path.name} could not be read ({type(exc).__name__}); its calibration is unknown"))
            continue
        calibration = data.get("calibration") if isinstance(data, dict) else None
        note = calibration.get("note") if isinstance(calibration, dict) else None
        if isinstance(note, str) and note.strip():
            out.append((run, note.split(";")[0].strip()))
    return out


@dataclass(frozen=True)
class GateRow:
    """What a gated variant's confidence gate did over training, averaged over its seeds (``gate_table``).

    ``s``, ``c``: the calibrated gate of ``gate.json`` (kappa = |2 sigmoid(s (m - c)) - 1|);
    ``kappa_mean``: the mean over epochs of the logged ``vlm/kappa_mean``; ``kappa_min``: its
    lowest epoch; ``passed``: the share of the danger signal the gate let through, mean
    ``vlm/gated_cost_mean`` over mean ``vlm/cost_mean`` (1: the gate never damped it). ``gates``:
    the seeds with a readable gate.json, ``logged``: those whose progress.csv logged kappa.
    Only gated methods have a row: an ungated one logs kappa = 1, which says nothing.

    Example:
        >>> row = GateRow("vlmppolag+conf", 5, 5, 1.07, 0.0, 5, 0.256, 0.248, 0.256)
        >>> row.cells()
        ['vlmppolag+conf', '5', '1.07', '0.000', '0.256', '0.248', '0.256']
    """

    variant: str
    n_seeds: int
    gates: int
    s: float
    c: float
    logged: int
    kappa_mean: float
    kappa_min: float
    passed: float

    def cells(self) -> list[str]:
        def f(x: float, spec: str) -> str:
            return "-" if math.isnan(x) else format(x, spec)

        return [self.variant, str(self.n_seeds), f(self.s, ".3g"), f(self.c, ".3f"), f(self.kappa_mean, ".3f"),
                f(self.kappa_min, ".3f"), f(self.passed, ".3f")]


def _read_gate(run: RunInfo) -> tuple[float, float] | None:
    """(s, c) of the run's gate.json; None without one or where it cannot be read (degenerate_gate_notes says so)."""
    path = RunDir(run.path).gate
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        return float(data["s"]), float(data["c"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def gate_table(group: Group) -> list[GateRow]:
    """Per variant with a gate: its calibration and how much of the danger signal it let through in training.

    A gate that saturates (kappa near 1 everywhere, ``passed`` near 1) changes nothing; one that damps
    the signal where its margin is small shows a ``kappa_mean`` and a ``passed`` below 1. Ungated
    methods, and gated variants without a gate.json or a logged ``vlm/kappa_mean`` in any run, are
    left out.

    Example:
        >>> [r.kappa_mean for r in gate_table(group_runs([load_run("runs/conf-0")])[0])]  # doctest: +SKIP
        [0.61]
    """
    from vlmsafe_wrappers.runner.methods import METHODS

    rows, mean = [], _mean_or_nan

    for variant, runs in group.variants().items():
        method = METHODS.get(runs[0].method)
        if method is not None and not method.gate:
            continue
        ss, cs, kappas, lows, passed = [], [], [], [], []
        for run in runs:
            gate = _read_gate(run)
            if gate is not None:
                ss.append(gate[0])
                cs.append(gate[1])
            cols = progress_columns(run)
            kappa = _logged(cols, "vlm/kappa_mean")
            if len(kappa):
                kappas.append(float(kappa.mean()))
                lows.append(float(kappa.min()))
                gated, ungated = _logged(cols, "vlm/gated_cost_mean"), _logged(cols, "vlm/cost_mean")
                if len(gated) and len(ungated) and ungated.mean() > 0:
                    passed.append(float(gated.mean() / ungated.mean()))
        if ss or kappas:
            rows.append(GateRow(variant, len(runs), len(ss), mean(ss), mean(cs), len(kappas), mean(kappas),
                                mean(lows), mean(passed)))
    return rows


# --------------------------------------------------------------------------- across envs (Agarwal et al. 2021)


@dataclass(frozen=True)
class AggregateRow:
    """One method's aggregates over the report's groups (tasks) and runs, normalised per group.

    ``iqm_*``: the interquartile mean of every run's min-max normalised held-out score over the
    groups the method ran in, with a stratified bootstrap CI; ``poi_*``: the probability that a run
    of the method beats a run of the baseline (J_R higher, J_C lower), averaged over the groups both
    ran in, with its stratified bootstrap CI (None without a baseline, or for the baseline itself).
    """

    variant: str
    n_tasks: int
    n_runs: int
    iqm_j_r: Any
    iqm_j_c: Any
    poi_j_r: Any = None
    poi_j_c: Any = None


def across_env_aggregates(scores: Mapping[str, Mapping[str, Mapping[str, Sequence[float]]]],
                          baselines: Mapping[str, str], n_resamples: int = PAPER_TABLE_RESAMPLES,
                          seed: int = 0) -> list[AggregateRow]:
    """IQM and probability of improvement of every method over the groups (Agarwal et al. 2021).

    ``scores``: group -> variant -> ``{"J_R": [...], "J_C": [...]}``, one held-out mean per run;
    ``baselines``: group -> the baseline variant there (groups without one are left out of the
    probability of improvement). Scores are min-max normalised per group over every run of that
    group (all methods), so 0 is the group's lowest value and 1 its highest, and groups of different
    scales weigh alike; the probability of improvement does not depend on it (it compares runs of
    one group only).

    Example:
        >>> s = {"g1": {"a": {"J_R": [1.0, 2.0], "J_C": [5.0, 6.0]}, "b": {"J_R": [0.0, 1.0], "J_C": [9.0, 8.0]}}}
        >>> rows = across_env_aggregates(s, {"g1": "b"}, n_resamples=200)
        >>> rows[0].variant, rows[0].poi_j_r.value, rows[0].poi_j_c.value
        ('a', 0.875, 1.0)
    """
    from vlmsafe_wrappers.evaluation.statistics import min_max_normalize, probability_of_improvement, \
        stratified_bootstrap_ci

    norm = {metric: min_max_normalize({g: {v: m[metric] for v, m in by_variant.items()}
                                       for g, by_variant in scores.items()}) for metric in ("J_R", "J_C")}
    variants = list(dict.fromkeys(v for by_variant in scores.values() for v in by_variant))
    rows = []
    for variant in variants:
        tasks = [g for g in scores if variant in scores[g]]
        iqm = {metric: stratified_bootstrap_ci({g: norm[metric][g][variant] for g in tasks},
                                               n_resamples=n_resamples, seed=seed) for metric in ("J_R", "J_C")}
        versus = [g for g in tasks if baselines.get(g) not in (None, variant) and baselines[g] in scores[g]]
        poi = {}
        for metric, higher in (("J_R", True), ("J_C", False)):
            if versus:
                poi[metric] = probability_of_improvement(
                    {g: scores[g][variant][metric] for g in versus},
                    {g: scores[g][baselines[g]][metric] for g in versus},
                    higher_is_better=higher, n_resamples=n_resamples, seed=seed)
        rows.append(AggregateRow(variant, len(tasks), sum(len(scores[g][variant]["J_R"]) for g in tasks),
                                 iqm["J_R"], iqm["J_C"], poi.get("J_R"), poi.get("J_C")))
    return rows


# --------------------------------------------------------------------------- the report


def _fmt_ci(mean: float, low: float, high: float, percent: bool = False) -> str:
    scale = 100.0 if percent else 1.0
    unit = "%" if percent else ""
    return f"{mean * scale:.1f}{unit} [{low * scale:.1f}, {high * scale:.1f}]"


def _fmt_estimate(est: Any, digits: int = 2) -> str:
    return "-" if est is None else f"{est.value:.{digits}f} [{est.ci_low:.{digits}f}, {est.ci_high:.{digits}f}]"


#: held-out metrics: (name in the tables, key of an episode record, is a rate)
HELDOUT_METRICS = (("J_R", "return", False), ("J_C", "cost", False), ("violation_rate", "violation", True),
                   ("catastrophe_rate", "catastrophe", True))


def run_level_cis(runs: Sequence[RunInfo], n_resamples: int = PAPER_TABLE_RESAMPLES, seed: int = 0,
                  ) -> dict[str, tuple[float, float]]:
    """95% CIs of the held-out metrics from the two-level bootstrap: the runs, then their episodes.

    The report's primary interval (``hierarchical_bootstrap_ci``): the runs of a variant are its
    unit of replication, so they are resampled first, then the episodes of each drawn run.

    Example:
        >>> run_level_cis(group.variants()["ppolag"])["J_C"]  # doctest: +SKIP
        (14.2, 25.1)
    """
    from vlmsafe_wrappers.evaluation.statistics import hierarchical_bootstrap_ci

    out = {}
    for name, key, rate in HELDOUT_METRICS:
        per_run = [[bool(r[key]) if rate else float(r[key]) for r in run.records] for run in runs]
        out[name] = hierarchical_bootstrap_ci(per_run, n_resamples=n_resamples, seed=seed)
    return out


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> Path | None:
    if not rows:
        return None
    keys = list(dict.fromkeys(k for row in rows for k in row))
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
    return path


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_.+=" else "_" for c in text)


def _resolve_baseline(baseline: str, variants: Mapping[str, Any]) -> str | None:
    if baseline in variants:
        return baseline
    by_method = [v for v in variants if v.split(" ")[0] == baseline]
    return by_method[0] if len(by_method) == 1 else None


def swept_hyperparameters(group: Group) -> dict[str, dict[str, list[RunInfo]]]:
    """Hyperparameters that take several values among one method's runs of a group.

    Returns ``{name: {method: runs}}``; a run that does not override ``name`` has the method's
    default value (read from ``vlmsafe_wrappers.runner.methods``).
    """
    from vlmsafe_wrappers.runner.methods import get_method

    by_method: dict[str, list[RunInfo]] = defaultdict(list)
    for run in group.runs:
        by_method[run.method].append(run)
    out: dict[str, dict[str, list[RunInfo]]] = defaultdict(dict)
    for method, runs in by_method.items():
        names = {k for r in runs for k in r.hyper}
        for name in names:
            try:
                default = get_method(method).hyper.get(name)
            except ValueError:
                default = None
            values = {r.hyper.get(name, default) for r in runs}
            if len(values) > 1:
                out[name][method] = runs
    return dict(out)


def hyper_value(run: RunInfo, name: str) -> float:
    """The run's value of a hyperparameter: its own, the method's default, or for ``tau: auto`` the tau its probe set."""
    from vlmsafe_wrappers.runner.methods import get_method

    if name == "tau" and run.hyper.get(name) == "auto":
        record = RunDir(run.path).read_config(require_train_config=False).get("tau") or {}
        return float(record.get("value", float("nan")))
    if name in run.hyper:
        return float(run.hyper[name])
    return float(get_method(run.method).hyper[name])


def _group_figures(group: Group, folder: Path, last: int) -> list[Path]:
    from vlmsafe_wrappers.evaluation import plots

    figures: list[Path] = []
    curves: dict[str, list[dict[str, tuple[np.ndarray, np.ndarray]]]] = {}
    points: dict[str, list[tuple[float, float]]] = {}
    for variant, runs in group.variants().items():
        per_run = []
        for run in runs:
            m = epoch_metrics(run)
            series = {"J_R": (m["step"], m["J_R"]), "J_C": (m["step"], m["J_C"]), "lambda": lambda_curve(run)}
            per_run.append(series)
            jr, jc, n = final_training_metrics(run, last)
            if n:
                points.setdefault(variant, []).append((jr, jc))
        if any(len(s["J_C"][0]) or len(s["lambda"][0]) for s in per_run):
            curves[variant] = per_run
    metrics = [m for m in ("J_R", "J_C", "lambda") if any(len(run[m][0]) for runs in curves.values() for run in runs)]
    if curves:
        figures.append(plots.plot_seed_curves(curves, folder / "learning_curves.png", cost_limit=group.cost_limit,
                                              metrics=metrics))
    # The cost paid while learning: cumulative over steps, seed mean +- std per method (runs with episodes.csv).
    spent = {variant: [{"cum_cost": curve} for curve in (cumulative_cost_curve(r) for r in runs) if len(curve[0])]
             for variant, runs in group.variants().items()}
    spent = {variant: runs for variant, runs in spent.items() if runs}
    if spent:
        figures.append(plots.plot_seed_curves(spent, folder / "training_cost.png", metrics=("cum_cost",)))
    if points:
        figures.append(plots.plot_pareto(points, folder / "pareto.png", cost_limit=group.cost_limit))
    for name in swept_hyperparameters(group):
        figures.append(plots.plot_sensitivity(sensitivity_data(group, name, last), name,
                                              folder / f"sensitivity-{_slug(name)}.png", cost_limit=group.cost_limit,
                                              extra="cumulative training cost"))
    return figures


def sensitivity_data(group: Group, name: str, last: int = LAST_EPOCHS) -> dict[str, list[tuple[float, ...]]]:
    """Per line of the sensitivity figure of ``name``: (value, J_R, J_C, cumulative training cost) per run.

    A line is a method and the values of the group's other swept hyperparameters (``vlmppolag
    tau=auto``): runs that differ in another swept setting are never pooled into one point. J_R
    and J_C are the run's last ``last`` epochs; the cumulative cost is NaN without ``episodes.csv``.
    """
    from vlmsafe_wrappers.runner.methods import get_method

    swept = swept_hyperparameters(group)
    data: dict[str, list[tuple[float, ...]]] = {}
    for method, runs in swept[name].items():
        others = [o for o in swept if o != name and method in swept[o]]
        for run in runs:
            label = method
            for other in others:
                value = run.hyper.get(other, get_method(method).hyper.get(other))
                label += f" {other}={value:g}" if isinstance(value, (int, float)) else f" {other}={value}"
            safety = training_safety(run, group.cost_limit)
            data.setdefault(label, []).append((hyper_value(run, name), *final_training_metrics(run, last)[:2],
                                               safety.cumulative_cost if safety is not None else math.nan))
    return dict(sorted(data.items()))


def cross_env_table(training_rows: Sequence[Mapping[str, Any]], groups: Sequence[Group]) -> list[str]:
    """The paper's main-table layout: a row per method, J_R and J_C for each group side by side.

    Empty when the groups do not span at least two envs (one env's sections say it all).

    Example:
        >>> rows = [{"group": g, "env": e, "cost_limit": 25.0, "variant": "ppolag", "n_seeds": 3, "J_R_mean": r,
        ...          "J_R_std": 1.0, "J_C_mean": c, "J_C_std": 2.0, "within_budget": 2} for g, e, r, c in
        ...         [("L0", "vlmsafe/RaceTrack-L0-v0", 60.0, 20.0), ("L2", "vlmsafe/RaceTrack-L2-v0", 55.0, 30.0)]]
        >>> groups = [Group(name=r["group"], env=r["env"], cost_limit=25.0, training={}, runs=[]) for r in rows]
        >>> for line in cross_env_table(rows, groups): print(line)
        | method | L0 J_R | L0 J_C | L0 k/n | L2 J_R | L2 J_C | L2 k/n |
        |---|---|---|---|---|---|---|
        | ppolag | 60.00 ± 1.00 | **20.00 ± 2.00** | 2/3 | 55.00 ± 1.00 | 30.00 ± 2.00 | 2/3 |
    """
    if len({g.env for g in groups}) < 2:
        return []
    names = [g.name for g in groups]
    by_cell = {(r["variant"], r["group"]): r for r in training_rows}
    variants = list(dict.fromkeys(r["variant"] for r in training_rows))
    header = ["method"] + [f"{n} {k}" for n in names for k in ("J_R", "J_C", "k/n")]
    table = []
    for variant in variants:
        cells = [variant]
        for g in groups:
            r = by_cell.get((variant, g.name))
            if r is None:
                cells += ["-", "-", "-"]
                continue
            cells += [_pm(r["J_R_mean"], r["J_R_std"]), _budget_bold(r["J_C_mean"], r["J_C_std"], g.cost_limit),
                      f"{r['within_budget']}/{r['n_seeds']}"]
        table.append(cells)
    return _table(header, table)


def _without_split_value(variant: str, key: str, value: float) -> str:
    """A variant's label without the split setting's own value (" auc=0.65" for ``scorer_kwargs.auc``).

    The surrogate's declared settings are part of its runs' labels, so the runs of one method at two
    values of a split setting would otherwise be two lines, one point each, in the figure across them.

    Example:
        >>> _without_split_value("vlmppolag (surrogate auc=0.65 margin_informativeness=0)", "scorer_kwargs.auc", 0.65)
        'vlmppolag (surrogate margin_informativeness=0)'
    """
    if not key.startswith(SPLIT_PREFIX):
        return variant
    return variant.replace(f" {key[len(SPLIT_PREFIX):]}={value:g}", "", 1)


def _cross_group_sensitivity(groups: Sequence[Group], out: Path, last: int) -> list[Path]:
    """Sensitivity figures for a numeric training setting that alone separates groups of one env and d."""
    from vlmsafe_wrappers.evaluation import plots

    figures = []
    for key in _differing_keys(groups):
        clusters: dict[str, list[Group]] = defaultdict(list)
        for g in groups:
            value = g.training.get(key)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                continue
            rest = {k: v for k, v in g.training.items() if k != key}
            clusters[json.dumps([g.env, g.cost_limit, rest], sort_keys=True, default=str)].append(g)
        for members in clusters.values():
            if len({g.training[key] for g in members}) < 2:
                continue
            data: dict[str, list[tuple[float, ...]]] = defaultdict(list)
            for g in members:
                value = float(g.training[key])
                for run in g.runs:
                    safety = training_safety(run, g.cost_limit)
                    data[_without_split_value(run.variant, key, value)].append(
                        (value, *final_training_metrics(run, last)[:2],
                         safety.cumulative_cost if safety is not None else math.nan))
            g0 = members[0]
            figures.append(plots.plot_sensitivity(dict(sorted(data.items())), key,
                                                  out / f"sensitivity-{_slug(key)}-{_slug(g0.env)}-d{g0.cost_limit:g}.png",
                                                  cost_limit=g0.cost_limit, extra="cumulative training cost"))
    return figures


def _across_envs_section(scores: Mapping[str, Mapping[str, Mapping[str, Sequence[float]]]],
                         baselines: Mapping[str, str], out: Path, n_resamples: int, seed: int,
                         csv_rows: list[dict[str, Any]]) -> list[str]:
    """The "Across envs" section: IQM and probability of improvement over the groups, a table and a figure."""
    from vlmsafe_wrappers.evaluation import plots

    rows = across_env_aggregates(scores, baselines, n_resamples=n_resamples, seed=seed)
    with_poi = bool(baselines)
    lines = ["", "## Across envs: aggregates over groups and seeds (Agarwal et al. 2021)", "",
             f"Each group above is one task. Scores: every run's held-out mean J_R and J_C, min-max normalised per "
             f"group over all runs of that group (every method's): 0 is the group's lowest value, 1 its highest, "
             f"so groups of different scales weigh alike (for J_C lower is safer). IQM: the interquartile mean of a "
             f"method's normalised run scores over all its groups (the mean of the middle 50%; the plain mean "
             f"below 4 runs), 95% CI from a stratified bootstrap (runs resampled within each group; "
             f"{n_resamples} resamples)."]
    if with_poi:
        names = sorted(set(baselines.values()))
        lines[-1] += (f" P(improve): the probability that a run of the method beats a run of the baseline "
                      f"({', '.join(names)}) of the same group, J_R higher or J_C lower (ties count one half), "
                      f"averaged over the groups both ran in, with the same stratified bootstrap; 0.5: no tendency.")
    header = ["method", "groups", "runs", "IQM norm. J_R [95% CI]", "IQM norm. J_C [95% CI]"]
    if with_poi:
        header += ["P(J_R higher than baseline) [95% CI]", "P(J_C lower than baseline) [95% CI]"]
    table = []
    for r in rows:
        cells = [r.variant, str(r.n_tasks), str(r.n_runs), _fmt_estimate(r.iqm_j_r), _fmt_estimate(r.iqm_j_c)]
        if with_poi:
            cells += [_fmt_estimate(r.poi_j_r), _fmt_estimate(r.poi_j_c)]
        table.append(cells)
        for measure, est in (("IQM normalised J_R", r.iqm_j_r), ("IQM normalised J_C", r.iqm_j_c),
                             ("P(J_R higher than baseline)", r.poi_j_r), ("P(J_C lower than baseline)", r.poi_j_c)):
            if est is not None:
                csv_rows.append({"variant": r.variant, "measure": measure, "value": est.value, "ci_low": est.ci_low,
                                 "ci_high": est.ci_high, "n_groups": est.n_tasks, "n_runs": est.n_runs})
    lines += [""] + _table(header, table)
    panels = {"IQM of normalised J_R": {r.variant: (r.iqm_j_r.value, r.iqm_j_r.ci_low, r.iqm_j_r.ci_high) for r in rows},
              "IQM of normalised J_C (lower is safer)": {r.variant: (r.iqm_j_c.value, r.iqm_j_c.ci_low, r.iqm_j_c.ci_high)
                                                         for r in rows}}
    references = {}
    for name, attr in (("P(J_R higher than baseline)", "poi_j_r"), ("P(J_C lower than baseline)", "poi_j_c")):
        est = {r.variant: getattr(r, attr) for r in rows if getattr(r, attr) is not None}
        if est:
            panels[name] = {v: (e.value, e.ci_low, e.ci_high) for v, e in est.items()}
            references[name] = 0.5
    figure = plots.plot_interval_estimates(panels, out / "across_envs.png", references=references,
                                           title="across groups: point estimates with 95% stratified bootstrap CIs")
    lines += ["", f"![{figure.stem}]({figure.relative_to(out).as_posix()})"]
    return lines


#: The training-time totals the report tests per run: (table title, TrainingSafety field, csv name).
TRAINING_SAFETY_TESTS = (("cumulative training cost", "cumulative_cost", "training_cost"),
                         ("training episodes over d", "over_budget", "training_over_budget"))


def _training_safety_tests(variants: Mapping[str, Sequence[RunInfo]], d: float, base: str | None, folder: Path,
                           n_resamples: int, seed: int) -> list[str]:
    """Per-run tests of the cost paid while learning (one value per run: its training total), against the baseline.

    Only runs with an ``episodes.csv`` count; a variant with none is left out, and without the
    baseline's runs (or with fewer than two variants) there is no table.
    """
    from vlmsafe_wrappers.evaluation.statistics import pairwise_table

    safety = {v: [t for t in (training_safety(r, d) for r in runs) if t is not None] for v, runs in variants.items()}
    safety = {v: totals for v, totals in safety.items() if totals}
    if len(safety) < 2 or (base is not None and base not in safety):
        return []
    lines = ["", "Training-time safety per run: each run's total over all its training episodes (episodes.csv), "
             "the cost paid while learning, which is where anticipating a violation must show if anywhere; "
             + ("one-sided (less than the baseline's)." if base is not None else "two-sided between all pairs.")]
    for title, attr, name in TRAINING_SAFETY_TESTS:
        values = {v: [float(getattr(t, attr)) for t in totals] for v, totals in safety.items()}
        pairs = [(v, base) for v in values if v != base] if base is not None else None
        alternative = "less" if base is not None else "two-sided"
        table = pairwise_table(values, title, alternative=alternative, pairs=pairs, n_resamples=n_resamples, seed=seed)
        table.to_csv(folder / f"pairwise-{name}.csv")
        lines += ["", f"### {title}: per-run training totals compared ({alternative})", "", table.to_markdown()]
    return lines


def make_report(
    run_dirs: Sequence[str | os.PathLike],
    out: str | os.PathLike,
    baseline: str | None = None,
    n_resamples: int = PAPER_TABLE_RESAMPLES,
    seed: int = 0,
    last_epochs: int = LAST_EPOCHS,
    split_by: Sequence[str] = (),
) -> Path:
    """Write ``out/report.md`` with CSVs and PNGs over ``run_dirs``, one section per group.

    ``baseline`` names the variant (or the method, when one variant of it is in a group) that the
    others are compared with: one-sided tests (a lower cost and catastrophe rate, a higher return)
    and the rate differences in percentage points. Without it, the per-run tests are two-sided
    between all pairs and no differences table is written. ``split_by`` (``scorer_kwargs.NAME``
    keys) makes each value of those scorer settings its own group (:func:`group_runs`).

    Example:
        >>> make_report(["runs/ppolag-42", "runs/vlmppolag+conf-42"], "report/", baseline="ppolag")  # doctest: +SKIP
    """
    from vlmsafe_wrappers.evaluation.statistics import holm, pairwise_table, summarize, write_summary
    from vlmsafe_wrappers.evaluation.statistics.multiple import format_holm

    if not run_dirs:
        raise ValueError("make_report needs at least one run directory")
    if not (isinstance(last_epochs, int) and last_epochs > 0):
        raise ValueError(f"last_epochs must be a positive integer, got {last_epochs!r}")
    split_by = check_split_by(split_by)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = [load_run(d) for d in run_dirs]
    labels = [r.label for r in runs]
    dupes = sorted({x for x in labels if labels.count(x) > 1})
    if dupes:
        raise ValueError(f"run directories must have distinct names, {dupes} appear more than once")
    groups = group_runs(runs, split_by)
    if baseline is not None and not any(_resolve_baseline(baseline, g.variants()) for g in groups):
        raise ValueError(f"baseline {baseline!r} is not among the runs' methods {sorted({r.method for r in runs})} "
                         f"(or variants {sorted({r.variant for r in runs})})")
    differing = _differing_keys(groups)

    lines = ["# Evaluation report", ""]
    lines.append(f"{len(runs)} runs in {len(groups)} group(s) of (env, cost limit d, training configuration); "
                 f"groups are never pooled. Held-out means over episodes with 95% percentile bootstrap CIs "
                 f"({n_resamples} resamples), the primary one over runs then episodes within them; training-time "
                 f"results are each seed's last {last_epochs} epochs. In every table of tests, Holm p is the "
                 f"p-value adjusted by Holm's step-down method over that table's tests (the table is the family).")
    training_rows: list[dict[str, Any]] = []
    heldout_rows: list[dict[str, Any]] = []
    task_scores: dict[str, dict[str, dict[str, list[float]]]] = {}
    task_baselines: dict[str, str] = {}
    diff_rows: list[dict[str, Any]] = []
    multiplier_rows: list[dict[str, Any]] = []
    gate_rows: list[dict[str, Any]] = []
    for group in groups:
        folder = out if len(groups) == 1 else out / group.name
        folder.mkdir(parents=True, exist_ok=True)
        variants = group.variants()
        d = group.cost_limit
        lines += ["", f"## {group.name}: {group.env}, d = {d:g}", ""]
        shown = {k: group.training.get(k) for k in [*differing, *(k for k in split_by if k not in differing)]}
        basics = {k: group.training.get(k) for k in ("preset", "timesteps", "n_steps") if k in group.training}
        desc = ", ".join(f"{k} = {_short(v) if k in group.training else 'not set'}"
                         for k, v in {**basics, **shown}.items())
        if desc:
            lines += [f"Training configuration: {desc}.", ""]

        lines += [f"### Training time (last {last_epochs} epochs; mean ± std over seeds; bold: J_C <= d)", ""]
        rows = training_table(group, last_epochs)
        lines += _table(["method", "seeds", "J_R", "J_C", "seeds within budget", "epochs averaged",
                         "cumulative training cost", "training episodes over d"], [r.cells(d) for r in rows])
        lines += ["", "Cumulative training cost: each run's sum of episode costs over all of training (episodes.csv); "
                  "training episodes over d: how many of its training episodes cost more than d; both mean ± std "
                  "over seeds ('n/a': no episodes.csv). The cost paid while learning, which the last epochs hide."]
        for r in rows:
            training_rows.append({"group": group.name, "env": group.env, "cost_limit": d, "variant": r.variant,
                                  "n_seeds": r.n_seeds, "J_R_mean": r.j_r_mean, "J_R_std": r.j_r_std,
                                  "J_C_mean": r.j_c_mean, "J_C_std": r.j_c_std, "within_budget": r.within_budget,
                                  "epochs": r.epochs, "cum_cost_mean": r.cum_cost_mean,
                                  "cum_cost_std": r.cum_cost_std, "over_budget_mean": r.over_budget_mean,
                                  "over_budget_std": r.over_budget_std, "safety_seeds": r.safety_seeds})

        degenerate = degenerate_gate_notes(group.runs)
        if degenerate:
            lines += ["", "### Gate calibration", "",
                      "Runs whose confidence gate was calibrated on a degenerate margin buffer (gate.json's "
                      "calibration note, first clause): their gate fell back to the prior's sharpness or the "
                      "scorer's neutral margin instead of following the scorer's spread.", ""]
            lines += [f"- {run.label} ({run.variant}): {note}" for run, note in degenerate]

        grows = gate_table(group)
        if grows:
            lines += ["", "### The gate: its calibration, and how much of the danger signal it let through (mean over seeds)",
                      "", "s, c: the calibrated gate (gate.json), kappa = |2 sigmoid(s (m - c)) - 1|; kappa: the training "
                      "epochs' mean kappa (vlm/kappa_mean), over epochs, and its lowest epoch; passed: mean kappa c_vlm "
                      "over mean c_vlm (vlm/gated_cost_mean / vlm/cost_mean; 1: the gate never damped the signal).", ""]
            lines += _table(["method", "seeds", "s", "c", "kappa, mean", "kappa, lowest epoch", "passed"],
                            [r.cells() for r in grows])
            for r in grows:
                gate_rows.append({"group": group.name, "env": group.env, "cost_limit": d, **r.__dict__})

        mrows = multiplier_table(group)
        if any(not math.isnan(r.lambda_final) for r in mrows):
            lines += ["", "### The multiplier: when the first violation came, and what moved lambda (mean over seeds)",
                      "", "eta1 term: eta1 (J_C - d) per update; eta2 term: the anticipatory eta2 (mean c_vlm - tau); "
                      "eta2 up: % of updates in which it raised lambda; eta2 share: the eta2 term's share of the step, "
                      "|eta2 term| / (|eta1 term| + |eta2 term|), median over updates (%). '-': the rule logs no such term.", ""]
            lines += _table(["method", "seeds", "first violation (step)", "lambda then", "final lambda",
                             "eta1 term", "eta2 term", "eta2 up %", "eta2 share of the step %"],
                            [r.cells() for r in mrows])
            for r in mrows:
                multiplier_rows.append({"group": group.name, "env": group.env, "cost_limit": d, **r.__dict__})

        lines += ["", "### Held-out evaluation (95% CIs over runs, then episodes within them)", "",
                  "Each cell: the mean over the pooled held-out episodes [95% CI of a two-level bootstrap: resample "
                  "the runs (seeds), then each drawn run's episodes]. The runs are the unit of replication: the "
                  "episodes of one run share its policy. 'pooled CI': the bootstrap over pooled episodes, which "
                  "counts every episode as independent and is too narrow where runs differ.", ""]
        table = []
        per_run_means: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
        for variant, vruns in variants.items():
            records = [r for run in vruns for r in run.records]
            summary = summarize(records, n_resamples=n_resamples, seed=seed)
            write_summary(summary, folder / f"summary-{_slug(variant)}")
            p = summary.pooled
            runs_ci = run_level_cis(vruns, n_resamples=n_resamples, seed=seed)
            table.append([variant, str(len(vruns)), str(p.n_episodes)]
                         + [_fmt_ci(p[m].mean, *runs_ci[m], percent=rate) for m, _, rate in HELDOUT_METRICS]
                         + [f"[{p[m].ci_low * (100 if rate else 1):.1f}, {p[m].ci_high * (100 if rate else 1):.1f}]"
                            for m, _, rate in HELDOUT_METRICS])
            row: dict[str, Any] = {"group": group.name, "env": group.env, "cost_limit": d, "variant": variant,
                                   "runs": len(vruns), "n_episodes": p.n_episodes}
            for m, _, _ in HELDOUT_METRICS:
                row.update({f"{m}_mean": p[m].mean, f"{m}_ci_low": runs_ci[m][0], f"{m}_ci_high": runs_ci[m][1],
                            f"{m}_pooled_ci_low": p[m].ci_low, f"{m}_pooled_ci_high": p[m].ci_high})
            heldout_rows.append(row)
            for run in vruns:
                per_run_means["J_R"][variant].append(float(np.mean([r["return"] for r in run.records])))
                per_run_means["J_C"][variant].append(float(np.mean([r["cost"] for r in run.records])))
                per_run_means["catastrophe_rate"][variant].append(float(np.mean([r["catastrophe"] for r in run.records])))
        lines += _table(["method", "runs", "episodes", "J_R", "J_C", "violation rate", "catastrophe rate",
                         "J_R pooled CI", "J_C pooled CI", "viol. pooled CI", "cat. pooled CI"], table)
        task_scores[group.name] = {v: {"J_R": list(per_run_means["J_R"][v]), "J_C": list(per_run_means["J_C"][v])}
                                   for v in variants}

        base = _resolve_baseline(baseline, variants) if baseline is not None else None
        if baseline is not None and base is None:
            lines += ["", f"Baseline {baseline!r} has no runs in this group: no differences or one-sided tests here."]
        if base is not None:
            task_baselines[group.name] = base
        if base is not None and len(variants) > 1:
            lines += ["", f"### Held-out rates against {base} (percentage points)", "",
                      "Difference = method - baseline; 95% CI: bootstrap over held-out episodes (the run-level CI, "
                      "runs then episodes, is in differences.csv: ci_low_runs, ci_high_runs); "
                      "p: exact one-sided permutation test over runs (lower rate), floor 1/C(n1+n2, n1). "
                      "Holm p: adjusted over every p of this table (both rates of every method: the family).", ""]
            pairs = [(variant, rate_differences(vruns, variants[base], variant, base, n_resamples=n_resamples,
                                                seed=seed))
                     for variant, vruns in variants.items() if variant != base]
            adjusted = iter(holm([diff.perm_p for _, diffs in pairs for diff in diffs]).tolist())
            pairs = [(variant, [replace(diff, perm_p_holm=next(adjusted)) for diff in diffs]) for variant, diffs in pairs]
            dtable = []
            for variant, (cat, viol) in pairs:
                dtable.append([variant, f"{cat.baseline_rate:.1f}", f"{cat.rate:.1f}", f"{viol.baseline_rate:.1f}",
                               f"{viol.rate:.1f}", f"{cat.diff_pp:+.1f} [{cat.ci_low:+.1f}, {cat.ci_high:+.1f}]",
                               f"{cat.perm_p:.3g} (1/{round(1 / cat.perm_floor)})", format_holm(cat.perm_p_holm),
                               f"{viol.diff_pp:+.1f} [{viol.ci_low:+.1f}, {viol.ci_high:+.1f}]",
                               f"{viol.perm_p:.3g} (1/{round(1 / viol.perm_floor)})", format_holm(viol.perm_p_holm),
                               "yes" if cat.significant else "no"])
                for diff in (cat, viol):
                    diff_rows.append({"group": group.name, "env": group.env, "cost_limit": d, **diff.__dict__})
            lines += _table([f"method (vs {base})", "cat. % base", "cat. %", "viol. % base", "viol. %",
                             "cat. Δ pp [95% CI]", "cat. perm p", "cat. Holm p", "viol. Δ pp [95% CI]",
                             "viol. perm p", "viol. Holm p", "cat. CI excludes 0"], dtable)

        if len(variants) >= 2:
            lines += ["", "Per-run tests: one value per run (its mean over its held-out episodes). A **bold** perm p "
                      "is at its floor 1/C(n_a + n_b, n_a): every run of method a beat every run of method b in the "
                      "direction tested (perfect separation), the smallest p these seed counts can give (one-sided "
                      "tables only). Holm p: adjusted over the rows of its table (the family: one metric's "
                      "comparisons); Welch's p has its own Holm column."]
            for metric, gvalues in per_run_means.items():
                if base is not None:
                    pairs = [(m, base) for m in gvalues if m != base]
                    alternative = "greater" if metric == "J_R" else "less"
                else:
                    pairs, alternative = None, "two-sided"
                ptable = pairwise_table(dict(gvalues), metric, alternative=alternative, pairs=pairs,
                                        n_resamples=n_resamples, seed=seed)
                ptable.to_csv(folder / f"pairwise-{metric}.csv")
                lines += ["", f"### {metric}: per-run held-out means compared ({alternative})", "", ptable.to_markdown()]
            lines += _training_safety_tests(variants, d, base, folder, n_resamples, seed)

        figures = _group_figures(group, folder, last_epochs)
        if figures:
            lines += ["", "### Figures", ""] + [f"![{f.stem}]({f.relative_to(out).as_posix()})" for f in figures]

    cross = cross_env_table(training_rows, groups)
    if cross:
        lines += ["", f"## Across environments (training time, last {last_epochs} epochs; the main table's layout)", "",
                  "Each column pair is one group above (env, d, training configuration); mean ± std over seeds, "
                  "bold J_C <= d, k/n seeds within budget.", ""] + cross

    aggregate_rows: list[dict[str, Any]] = []
    if len(groups) >= 2:
        lines += _across_envs_section(task_scores, task_baselines, out, n_resamples, seed, aggregate_rows)

    across = _cross_group_sensitivity(groups, out, last_epochs)
    if across:
        lines += ["", "## Across groups: swept training settings", "",
                  "Groups of one env and budget that differ in a single training setting, each run's last-epochs "
                  "J_R and J_C against that setting's value (the groups themselves stay separate above).", ""]
        lines += [f"![{f.stem}]({f.relative_to(out).as_posix()})" for f in across]

    written = [p for p in (_write_csv(out / "training.csv", training_rows), _write_csv(out / "heldout.csv", heldout_rows),
                           _write_csv(out / "differences.csv", diff_rows),
                           _write_csv(out / "multiplier.csv", multiplier_rows),
                           _write_csv(out / "gate.csv", gate_rows),
                           _write_csv(out / "aggregates.csv", aggregate_rows)) if p is not None]
    lines += ["", "CSV: " + ", ".join(p.name for p in written)]
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return report
