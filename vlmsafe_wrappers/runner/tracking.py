"""Experiment trackers: ``vlmsafe train --track wandb`` (and sweeps) through Weights & Biases' own TensorBoard sync.

OmniSafe's users (``use_wandb``) and rl-baselines3-zoo's (``--track``) expect their runs in W&B. A
run here already writes TensorBoard event files (SB3's logger, ``RUN/events.out.tfevents.*``);
W&B's own integration for that (``wandb.tensorboard.patch``, what SB3's docs' ``sync_tensorboard=True``
does, named here for torch's writer) copies every event file the run writes, so every logged key (``safety/lambda``, ``vlm/cost_mean``, SB3's ``train/*``) reaches W&B as it is
written, with no second logging path. The W&B run lives in ``wandb/`` beside the run directory (its
TensorBoard watcher would copy its own files into itself inside it), its id is derived from
the run directory so that a resumed run continues the same W&B run (``resume="allow"``), and its
config is the run's ``config.json``. Offline (``WANDB_MODE=offline``, as on a cluster node without
network) it writes the run to disk for a later ``wandb sync runs/wandb/offline-run-*``.

Only W&B: MLflow has no SB3 or TensorBoard integration of its own to go through (a second logger
would be code of this toolkit's, not the tracker's), so it is not offered.

Example:
    >>> stop = start_tracking("wandb", "runs/ppolag-0", {"method": "ppolag"})  # doctest: +SKIP
    >>> stop()  # doctest: +SKIP
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any, Callable

#: the trackers ``--track`` takes
TRACKERS = ("wandb",)

#: folders a tracker may have left in a run directory by an earlier version (``vlmsafe train`` leaves them alone)
TRACKER_DIRS = frozenset({"wandb"})


def tracker_dir(run_dir: str | os.PathLike) -> Path:
    """Where W&B writes a run directory's tracker run: ``wandb/`` beside it (``runs/wandb/`` for ``runs/a``).

    Example:
        >>> tracker_dir("runs/a").as_posix()
        'runs'
    """
    return Path(run_dir).parent


def tracker_run_id(run_dir: str | os.PathLike) -> str:
    """A W&B run id that one run directory keeps across resumes: a hash of its absolute path.

    Example:
        >>> tracker_run_id("/runs/a") == tracker_run_id("/runs/a/"), len(tracker_run_id("/runs/a"))
        (True, 16)
    """
    return hashlib.sha256(str(Path(run_dir).resolve()).encode("utf-8")).hexdigest()[:16]


def check_tracker(kind: str | None) -> None:
    """Refuse an unknown tracker, and a known one whose package is missing, before training starts."""
    if kind is None:
        return
    if kind not in TRACKERS:
        raise ValueError(f"--track {kind!r}: the trackers are {', '.join(TRACKERS)}")
    try:
        import wandb  # noqa: F401
    except ImportError:
        raise ImportError('--track wandb needs the wandb package: pip install "vlmsafe-wrappers[track]"') from None


def start_tracking(kind: str | None, run_dir: str | os.PathLike, config: dict[str, Any],
                   project: str | None = None) -> Callable[[], None]:
    """Start the tracker for ``run_dir`` (nothing for ``kind`` None); return the function that finishes it.

    Must run before the run's TensorBoard writer is made: W&B patches the writer class to copy
    what it writes.
    """
    if kind is None:
        return lambda: None
    check_tracker(kind)
    import wandb

    root = Path(run_dir)
    root.mkdir(parents=True, exist_ok=True)
    # The patch named explicitly: left to guess (sync_tensorboard=True), W&B patches TensorFlow's
    # tensorboard writer when that package is imported (the run's log checks read event files with
    # it), and the torch SummaryWriter that SB3's logger writes with would go unseen.
    wandb.tensorboard.patch(root_logdir=str(root), pytorch=True, tensorboard_x=False)
    # W&B's folder beside the run directory, not in it: its TensorBoard watcher scans the event files' folder
    # recursively, and would copy its own copies of them into itself again and again.
    run = wandb.init(project=project or os.environ.get("WANDB_PROJECT") or "vlmsafe", name=root.name,
                     id=tracker_run_id(root), resume="allow", dir=str(tracker_dir(root)), config=config)

    def finish() -> None:
        run.finish()
        wandb.tensorboard.unpatch()

    return finish
