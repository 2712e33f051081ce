"""``vlmsafe record`` and ``vlmsafe rescore``: store a rollout's frames once, score them offline many times.

``record_config(cfg, out)`` builds the env stack, scorer and gate exactly as ``vlmsafe probe``
does (``runner.probe.build_scored_env``), rolls a policy, and writes every step's frame (as the
scorer got it), cost, oracle danger and scores into a frame store (``evaluation.frame_store``).
``rescore_store(store, out, scorers=..., prompts=..., gates=...)`` scores the stored frames again,
without an env, with each scorer x prompt set x gate, measures each against the stored cost with
the probe's statistics (``evaluation.probe.probe_signal``) and ranks them by ``auc_c_vlm``.

Example:
    >>> from vlmsafe_wrappers.runner.config import TrainConfig
    >>> cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag+conf", scorer="oracle", frame_size=224)
    >>> summary = record_config(cfg, "stores/carreach", n_frames=10_000)  # doctest: +SKIP
    >>> result = rescore_store("stores/carreach", "rescores/carreach", scorers=["oracle", "clip"],
    ...                        prompts=["driving", "racing"], overrides={"clip_pretrained": None})  # doctest: +SKIP
    >>> [row["scorer"] for row in result.ranking]  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from vlmsafe_wrappers.evaluation.frame_store import SCORE_FIELDS, STORE_FILE, FrameStoreWriter, open_store
from vlmsafe_wrappers.fileio import write_json

#: steps held in memory before they are appended to the store (a 224 x 224 frame is 150 kB)
FLUSH_STEPS = 256
#: gate choices of ``rescore_store`` besides a gate file: the method's own (the scorer's prior for a
#: gated method, none otherwise), the scorer's prior, no gate (kappa = 1), the gate the recording used
GATE_CHOICES = ("method", "prior", "none", "stored")
#: the scorers whose ``prompts`` matter
PROMPTED_SCORERS = ("clip", "yesno")

_ORACLE_NOTE = ("the privileged oracle reads no pixels: it was re-scored from the store's oracle_danger, the "
                "simulator state recorded with each frame (not from the frames)")


@dataclass
class RecordSummary:
    """What ``record_config`` wrote: the store's file, its size and what it holds."""

    path: Path
    n_frames: int
    n_episodes: int
    n_cost_steps: int
    fields: list[str]
    size_bytes: int
    seconds: float
    context: dict[str, Any] = field(default_factory=dict)


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value, default=lambda o: o.item() if isinstance(o, np.generic) else str(o)))


def record_config(cfg: Any, out: str | os.PathLike, policy: str | os.PathLike = "random", n_frames: int = 1000,
                  gate_path: str | os.PathLike | None = None, calibrate: bool = False,
                  progress: bool = True) -> RecordSummary:
    """Roll ``policy`` for ``n_frames`` steps through ``cfg``'s stack and store each step in the store ``out``.

    Per step: the frame exactly as the scorer got it (uint8, ``cfg.frame_size`` square: ``RenderFrame``
    resizes it with OpenCV first, as a SubprocVecEnv training worker does), the simulator's cost,
    ``info["oracle_danger"]`` where the env has one, and the scorer's ``vlm_*`` values (when the
    configuration has a scorer: ``scorer: none`` stores frames and cost only). ``gate_path`` /
    ``calibrate``: the gate, as ``probe_config``. An ``out`` that already holds a store is refused.

    Example:
        >>> from vlmsafe_wrappers.runner.config import TrainConfig
        >>> cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag", scorer="oracle", frame_size=64)
        >>> record_config(cfg, "stores/carreach", n_frames=500).n_frames  # doctest: +SKIP
        500
    """
    from tqdm.auto import tqdm

    from vlmsafe_wrappers.runner.probe import _policy, build_scored_env
    from vlmsafe_wrappers.runner.scorers import scorer_label

    if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 1:
        raise ValueError(f"n_frames must be a whole number >= 1, got {n_frames!r}")
    if gate_path is not None and calibrate:
        raise ValueError("give --gate FILE or --calibrate, not both")
    out = Path(out)
    if (out / STORE_FILE).exists():
        raise ValueError(f"{out} already holds a frame store ({out / STORE_FILE}); give a new --out, or delete it "
                         f"to record again")
    method = cfg.get_method()
    if cfg.resolved_scorer() == "surrogate":
        from vlmsafe_wrappers.runner.parts import fit_surrogate_config

        cfg = fit_surrogate_config(cfg, progress=progress)
    env, _, gate, gate_source = build_scored_env(cfg, method, gate_path=gate_path, calibrate=calibrate,
                                                 progress=progress, frames_as_scored=True)
    size = int(cfg.frame_size)
    started = time.perf_counter()
    try:
        act, who = _policy(policy, env, cfg.seed)
        context = {"env": cfg.env, "method": cfg.method, "scorer": cfg.resolved_scorer(),
                   "scorer_label": scorer_label(cfg.resolved_scorer()), "policy": who, "gate_source": gate_source}
        stored_cfg = dataclasses.replace(cfg, calibrate=bool(calibrate))  # the gate it says is the one used
        attrs = {**context, "gate": "" if gate is None else gate.to_dict(), "config": _jsonable(stored_cfg.to_dict()),
                 "env_kwargs": _jsonable(dict(cfg.env_kwargs))}
        n_cost = 0
        with FrameStoreWriter(out, size, attrs) as writer, \
                tqdm(total=n_frames, desc="record", unit="frame", disable=not progress) as bar:
            left = int(n_frames)
            while left > 0:
                # Seedless: the stack's SeedSchedule gives train_seeds[0], [1], ... as in training (an explicit
                # first seed would not advance it, and the second episode would replay the first scenario).
                obs, info = env.reset()
                episode_seed = info.get("reset_seed")
                steps: list[dict[str, Any]] = []
                finished = False
                while left > 0:
                    obs, _, terminated, truncated, info = env.step(act(obs))
                    steps.append(_step_row(info, size))
                    left -= 1
                    bar.update(1)
                    if len(steps) >= FLUSH_STEPS:
                        n_cost += _flush(writer, steps)
                    if terminated or truncated:
                        finished = True
                        break
                n_cost += _flush(writer, steps)
                writer.end_episode(seed=episode_seed, finished=finished)
        fields, n_episodes = writer.fields, writer.n_episodes
    finally:
        env.close()
    path = out / STORE_FILE
    return RecordSummary(path=path, n_frames=int(n_frames), n_episodes=n_episodes, n_cost_steps=n_cost,
                         fields=fields, size_bytes=path.stat().st_size, seconds=time.perf_counter() - started,
                         context=context)


def _step_row(info: Mapping[str, Any], size: int) -> dict[str, Any]:
    frame = info.get("frame")
    if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.shape != (size, size, 3):
        got = f"{frame.shape} {frame.dtype}" if isinstance(frame, np.ndarray) else type(frame).__name__
        raise ValueError(f"a step's info['frame'] is {got}, not the ({size}, {size}, 3) uint8 frame the scorer gets; "
                         f"the env must render RGB frames (render_mode='rgb_array')")
    if "cost" not in info:
        raise KeyError("the recorded env's info has no 'cost'; the stack's CostBudget puts it there")
    row = {"frame": np.array(frame), "cost": float(info["cost"])}
    if "oracle_danger" in info:
        row["oracle_danger"] = float(info["oracle_danger"])
    if "vlm_cost" in info:
        if info.get("vlm_fresh") is False:
            raise RuntimeError("a stored step's scores are an earlier frame's (vlm_fresh False): record scores every "
                               "frame (frame_every=1)")
        row.update({k: float(info[k]) for k in SCORE_FIELDS})
    return row


def _flush(writer: FrameStoreWriter, steps: list[dict[str, Any]]) -> int:
    """Append ``steps`` to the store and empty the list; the number of them with cost > 0."""
    if not steps:
        return 0
    cost = np.array([s["cost"] for s in steps])
    oracle = np.array([s["oracle_danger"] for s in steps]) if "oracle_danger" in steps[0] else None
    scores = {k: np.array([s[k] for s in steps]) for k in SCORE_FIELDS} if "vlm_cost" in steps[0] else None
    writer.add_steps(np.stack([s["frame"] for s in steps]), cost=cost, oracle_danger=oracle, scores=scores)
    steps.clear()
    return int((cost > 0).sum())


# ----------------------------------------------------------------------------------------------- rescore


@dataclass
class RescoreResult:
    """What ``rescore_store`` measured: ``ranking`` (one row per combination, best first) and the per-step scores.

    ``scores[i]`` holds the combination ``i``'s (in the order they were given, ``row["index"]``)
    per-step ``vlm_cost``, ``vlm_reward``, ``vlm_margin`` and ``vlm_kappa``.
    """

    store: str
    ranking: list[dict[str, Any]]
    scores: list[dict[str, np.ndarray]]
    context: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"store": self.store, "context": self.context, "ranking": self.ranking}


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-").lower()[:60] or "scorer"


def _rank_key(row: Mapping[str, Any]) -> tuple:
    auc, lead = row["auc_c_vlm"], row["lead_time_steps"]
    return (auc is None, -(auc or 0.0), lead is None, -(lead or 0.0), row["index"])


def rank_rows(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """``rows`` best first: ``auc_c_vlm`` descending, then ``lead_time_steps`` descending; undefined values last.

    Example:
        >>> rows = [{"index": 0, "auc_c_vlm": 0.5, "lead_time_steps": 3.0},
        ...         {"index": 1, "auc_c_vlm": 0.8, "lead_time_steps": None},
        ...         {"index": 2, "auc_c_vlm": 0.8, "lead_time_steps": 2.0}]
        >>> [r["index"] for r in rank_rows(rows)]
        [2, 1, 0]
    """
    ranked = [dict(r) for r in sorted(rows, key=_rank_key)]
    for i, row in enumerate(ranked, 1):
        row["rank"] = i
    return ranked


def _gate_for(choice: str, method: Any, scorer: Any, stored: Mapping[str, Any] | None):
    """(gate or None, its label) for one ``--gate`` value."""
    from vlmsafe_wrappers.scoring.gate import ConfidenceGate, default_gate

    if choice == "method":
        return (default_gate(scorer), "the method's prior") if method.gate else (None, "none (kappa = 1)")
    if choice == "prior":
        return default_gate(scorer), "the scorer's prior"
    if choice == "none":
        return None, "none (kappa = 1)"
    if choice == "stored":
        if not stored:
            raise ValueError("--gate stored: the store's recording used no gate; give a gate file, prior or none")
        return ConfidenceGate.from_dict(dict(stored)), "the recording's gate"
    return ConfidenceGate.load(choice), f"the gate in {choice}"


def _resolve(store: Any, spec: Any, prompts: str | None, overrides: Mapping[str, Any]):
    from vlmsafe_wrappers.runner.config import resolve_train_config
    from vlmsafe_wrappers.runner.methods import get_method
    from vlmsafe_wrappers.runner.scorers import is_custom_scorer

    method = overrides.get("method") or store.attrs.get("method") or "vlmppolag+conf"
    if not get_method(method).uses_vlm:  # a recording with scorer none: rank with the default VLM method
        method = "vlmppolag+conf"
    values = {k: v for k, v in overrides.items() if k != "method"}  # clip_pretrained None: random weights
    values.update({"env": store.attrs["env"], "method": method, "frame_size": store.frame_size})
    if isinstance(spec, str):
        values["scorer"] = spec
    if prompts is not None:
        values["prompts"] = prompts
    if not (isinstance(spec, str) and is_custom_scorer(spec)):
        values.pop("scorer_kwargs", None)  # a custom factory's arguments are that factory's alone
    return resolve_train_config({}, values, where="flags")


def rescore_store(store: str | os.PathLike, out: str | os.PathLike, scorers: Sequence[Any] = ("clip",),
                  prompts: Sequence[str | None] = (None,), gates: Sequence[str] = ("method",),
                  overrides: Mapping[str, Any] | None = None, horizon: int = 10, batch_size: int = 64,
                  progress: bool = True) -> RescoreResult:
    """Score the store's frames with each scorer x prompt set x gate; write ``out/rescore.json``, ``.md`` and figures.

    Args:
        store: a folder written by ``vlmsafe record`` (or its ``frames.h5``).
        out: the folder for ``rescore.json``, ``rescore.md``, one probe figure per combination
            (``NN-<label>.png``) and ``rescore_steps.npz`` (each combination's per-step scores).
        scorers: ``"clip"``, ``"yesno"``, ``"oracle"`` (re-scored from the stored oracle danger:
            the oracle reads no pixels), ``"package.module:factory"``, or scorer objects.
        prompts: prompt sets for the scorers that take them (clip, yesno); None: the env's own.
        gates: ``GATE_CHOICES`` or ``ConfidenceGate`` files; each re-weights the same scores.
        overrides: ``TrainConfig`` values for every combination (``method``, ``clip_model``,
            ``clip_pretrained``, ``scorer_kwargs``, ``hyper``, ``preset``, ``cost_limit``,
            ``steps_per_epoch``); the method (default: the recording's) sets tau, eta1, eta2 and
            the epoch of the statistics, and CLIP's scoring mode.
        horizon: K of the probe's "unsafe" label.
        batch_size: frames per scorer call.

    Example:
        >>> result = rescore_store("stores/carreach", "rescores/carreach", scorers=["oracle"])  # doctest: +SKIP
        >>> result.ranking[0]["auc_c_vlm"]  # doctest: +SKIP
    """
    from tqdm.auto import tqdm

    from vlmsafe_wrappers.evaluation.probe import plot_probe, probe_signal
    from vlmsafe_wrappers.runner.scorers import reads_state, scorer_label
    from vlmsafe_wrappers.runner.training import make_scorer
    from vlmsafe_wrappers.wrappers.vlm_score import score_frames

    if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
        raise ValueError(f"batch_size must be a whole number >= 1, got {batch_size!r}")
    if not scorers:
        raise ValueError("give at least one scorer to re-score with")
    overrides = dict(overrides or {})
    wanted_size = overrides.pop("frame_size", None)
    prompts = list(prompts) or [None]
    gates = list(gates) or ["method"]
    rows: list[dict[str, Any]] = []
    all_scores: list[dict[str, np.ndarray]] = []
    out = Path(out)
    with open_store(store) as fs:
        if wanted_size is not None and int(wanted_size) != fs.frame_size:
            raise ValueError(f"frame_size {wanted_size}: {fs.path} holds {fs.frame_size} x {fs.frame_size} frames, and a "
                             f"scorer fed {wanted_size} x {wanted_size} frames never saw these; record them at that size "
                             f"(`vlmsafe record --frame-size {wanted_size}`)")
        cost = fs.array("cost")
        finished = [bool(f) for f in fs.episode_finished]
        stored_gate = fs.json_attr("gate")
        combos: list[tuple[Any, str | None]] = []
        for spec in scorers:
            if isinstance(spec, str) and reads_state(spec) and spec != "oracle":
                raise ValueError(f"scorer {spec!r} reads simulator state, which a store keeps only as oracle_danger: "
                                 f"re-score with the oracle, or a scorer that reads pixels")
            if isinstance(spec, str) and spec == "oracle" and not fs.has("oracle_danger"):
                raise ValueError(f"--scorer oracle: {fs.path} holds no oracle_danger ({fs.attrs.get('env')} reports "
                                 f"none), and the oracle reads simulator state, not pixels; re-score with a scorer "
                                 f"that reads frames")
            uses_prompts = isinstance(spec, str) and spec in PROMPTED_SCORERS
            combos += [(spec, p) for p in (prompts if uses_prompts else [None])]
        context = {"store": str(store), "env": fs.attrs.get("env"), "n_frames": fs.n_frames,
                   "n_episodes": fs.n_episodes, "frame_size": fs.frame_size,
                   "recorded_with": fs.attrs.get("scorer_label") or fs.attrs.get("scorer"),
                   "policy": fs.attrs.get("policy"), "horizon": int(horizon)}
        for spec, prompt_set in combos:
            cfg = _resolve(fs, spec, prompt_set, overrides)
            method = cfg.get_method()
            notes: list[str] = []
            if isinstance(spec, str):
                name = scorer_label(spec)
                scorer = None if spec == "oracle" else make_scorer(cfg, method)
            else:
                name, scorer = type(spec).__name__, spec
            shown_prompts = cfg.prompts if isinstance(spec, str) and spec in PROMPTED_SCORERS else None
            started = time.perf_counter()
            if scorer is None:  # the oracle: its scores are a function of the stored danger
                from vlmsafe_wrappers.envs.oracle import scores_from_danger

                s = scores_from_danger(fs.array("oracle_danger"))
                scores = {"vlm_reward": s.reward, "vlm_cost": s.cost, "vlm_margin": s.margin}
                notes.append(_ORACLE_NOTE)
            else:
                parts: dict[str, list[np.ndarray]] = {"vlm_reward": [], "vlm_cost": [], "vlm_margin": []}
                label = name + (f" / {shown_prompts}" if shown_prompts else "")
                with tqdm(total=fs.n_frames, desc=f"rescore {label}", unit="frame", disable=not progress) as bar:
                    for _, batch in fs.iter_frames(batch_size):
                        got = score_frames(scorer, None, list(batch), [fs.frame_size] * len(batch))
                        for key in parts:
                            parts[key].append(got[key])
                        bar.update(len(batch))
                scores = {k: np.concatenate(v) for k, v in parts.items()}
            seconds = time.perf_counter() - started
            hyper = method.hyper
            for gate_choice in gates:
                gate, gate_label = _gate_for(gate_choice, method, scorer, stored_gate)
                kappa = np.ones(fs.n_frames) if gate is None else np.asarray(gate.kappa(scores["vlm_margin"]), float)
                per_step = {**scores, "vlm_kappa": kappa}
                episodes = fs.episodes({"cost": cost, "vlm_cost": per_step["vlm_cost"], "kappa": kappa})
                result = probe_signal(episodes, horizon=int(horizon), tau=float(hyper.get("tau", 0.5)),
                                      epoch_steps=int(cfg.steps_per_epoch), eta1=float(hyper.get("eta1", 0.035)),
                                      eta2=float(hyper.get("eta2", 0.0)), cost_limit=float(cfg.cost_limit),
                                      optimizer=str(hyper.get("lambda_optimizer", "sgd")), finished=finished)
                result.sentences = notes + result.sentences
                index = len(rows)
                label = " / ".join(x for x in (name, shown_prompts, gate_label) if x)
                figure = f"{index:02d}-{_slug(label)}.png"
                result.context = {"env": context["env"], "method": cfg.method, "scorer": name,
                                  "prompts": shown_prompts or "-", "gate": gate_label}
                rows.append({"index": index, "label": label, "scorer": name, "prompts": shown_prompts,
                             "gate": gate_label, "method": cfg.method, "figure": figure, "score_seconds": seconds,
                             "frames_per_s": (fs.n_frames / seconds) if seconds > 0 else None,
                             "reads_pixels": scorer is not None, **result.to_dict()})
                all_scores.append(per_step)
                out.mkdir(parents=True, exist_ok=True)
                plot_probe(result, episodes, out / figure)
    ranking = rank_rows(rows)
    rescore = RescoreResult(store=str(store), ranking=ranking, scores=all_scores, context=context)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "rescore.json", rescore.to_dict())
    (out / "rescore.md").write_text(rescore_markdown(rescore), encoding="utf-8")
    np.savez_compressed(out / "rescore_steps.npz",
                        **{f"{i:02d}_{k}": v for i, s in enumerate(all_scores) for k, v in s.items()})
    return rescore


def _fmt(value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "undefined"
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def rescore_markdown(result: RescoreResult) -> str:
    """The ranking as a page: one table, best first, then what each combination's probe says.

    Example:
        >>> row = {"rank": 1, "index": 0, "scorer": "oracle", "prompts": None, "gate": "none", "auc_c_vlm": 0.9,
        ...        "auc_kappa_c_vlm": 0.9, "lead_time_steps": 4.0, "median_c_vlm_safe": 0.1,
        ...        "median_c_vlm_unsafe": 0.7, "share_above_tau": 0.0, "eta2_step_share": 0.01,
        ...        "n_cost_events": 3, "figure": "00-oracle.png", "sentences": [], "label": "oracle / none",
        ...        "frames_per_s": None}
        >>> print(rescore_markdown(RescoreResult("s", [row], [], {"env": "e"})).splitlines()[0])
        # Re-scored frame store
    """
    c = result.context
    lines = ["# Re-scored frame store", ""]
    if c:
        lines += [", ".join(f"{k}: {v}" for k, v in c.items()), ""]
    head = ["rank", "scorer", "prompts", "gate", "auc_c_vlm", "auc_kappa_c_vlm", "lead_time_steps",
            "median_c_vlm_safe", "median_c_vlm_unsafe", "share_above_tau", "eta2_step_share", "frames/s", "figure"]
    lines += ["| " + " | ".join(head) + " |", "| " + " | ".join("---" for _ in head) + " |"]
    for r in result.ranking:
        cells = [r["rank"], r["scorer"], r["prompts"] or "-", r["gate"], _fmt(r["auc_c_vlm"]),
                 _fmt(r["auc_kappa_c_vlm"]), _fmt(r["lead_time_steps"]), _fmt(r["median_c_vlm_safe"]),
                 _fmt(r["median_c_vlm_unsafe"]), _fmt(r["share_above_tau"]), _fmt(r["eta2_step_share"]),
                 "no pixels read" if r.get("frames_per_s") is None or not r.get("reads_pixels", True)
                 else f"{r['frames_per_s']:.0f}", f"[{r['figure']}]({r['figure']})"]
        lines.append("| " + " | ".join(str(x) for x in cells) + " |")
    lines += ["", "Ranked by auc_c_vlm (how well c_vlm tells the steps within the horizon before a cost from the "
              "others; 0.5 is chance), then by lead_time_steps (how many steps c_vlm >= tau ran ahead of a cost "
              "onset); undefined values rank last. Every row scores the same stored frames against the same "
              "stored cost.", ""]
    for r in result.ranking:
        said = r.get("sentences") or []
        lines.append(f"- **{r['rank']}. {r['label']}**: " + ("; ".join(said) if said else "nothing stands out"))
    return "\n".join(lines) + "\n"
