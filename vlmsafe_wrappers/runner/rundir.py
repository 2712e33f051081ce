"""The layout of a run directory, shared by ``vlmsafe train``, ``evaluate`` and ``vlmsafe report``.

A run directory holds everything needed to resume or audit a run::

    RUN_DIR/config.json    the resolved configuration (method, env, hyperparameters, versions)
    RUN_DIR/seeds.json     HeldOutSeeds: the training and evaluation reset-seed pools (written once)
    RUN_DIR/model.zip      the SB3 model of the newest complete checkpoint
    RUN_DIR/lagrange.json  the multiplier rule's state (lambda, integrators, ...) of that checkpoint
    RUN_DIR/gate.json      the confidence gate's calibration
    RUN_DIR/progress.csv   SB3's logger output (safety/lambda, vlm/cost_mean, ...), one row per
                           rollout, append-only across resumes
    RUN_DIR/episodes.csv   one row per finished training episode: timesteps, env, seed, return,
                           cost, length
    RUN_DIR/checkpoints/step-<12 digits>/   complete checkpoints (model and optimizer, multiplier,
                           gate, seed-schedule positions, RNG states, config; manifest.json last),
                           the newest few kept (``vlmsafe_wrappers.runner.checkpoint``)
    RUN_DIR/events.out.*   the same as TensorBoard events (tensorboard --logdir RUN_DIR)
    RUN_DIR/eval/          evaluation records and summaries
    RUN_DIR/.lock          held by the process training the run (``vlmsafe_wrappers.runner.lock``)

Every file is written atomically (``vlmsafe_wrappers.fileio``): a kill at any instant leaves
the previous version readable. The top-level model and multiplier files are copies of the
newest complete checkpoint; ``progress.csv`` and ``episodes.csv`` may run ahead of it until a
resume truncates them back to it (so resumed rows are neither duplicated nor missing).

A write that fails for want of space (ENOSPC), quota (EDQUOT) or the file size limit (EFBIG)
raises ``DiskFullError`` naming the file (``disk_errors``).
"""

from __future__ import annotations

import contextlib
import errno
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from vlmsafe_wrappers.fileio import StateFileError, read_json, write_json  # noqa: F401  (write_json is re-exported)
from vlmsafe_wrappers.runner.methods import upgrade_run_config
from vlmsafe_wrappers.validation import UserFacingError
from vlmsafe_wrappers.wrappers.held_out_seeds import SEEDS_FILE, refuse_training_seeds, training_seeds_of_run


#: errno values of a write that cannot go on until the user frees space or raises a limit.
DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})


class DiskFullError(UserFacingError, OSError):
    """A write failed for want of disk space, quota or file size limit; ``path`` names the file.

    ``errno`` is the system's (ENOSPC, EDQUOT or EFBIG); ``str()`` is the whole message.

    Example:
        >>> e = DiskFullError(errno.ENOSPC, "runs/a/progress.csv")
        >>> e.errno == errno.ENOSPC, str(e)
        (True, 'no space left on the device writing runs/a/progress.csv')
    """

    def __init__(self, code: int, path: str | os.PathLike, message: str | None = None) -> None:
        self.path = Path(path)
        if message is None:
            why = {errno.EFBIG: "the file size limit (ulimit -f) stopped", errno.EDQUOT: "the disk quota is used up"
                   " while"}.get(code, "no space left on the device")
            message = f"{why} writing {self.path}"
        super().__init__(message)
        self.errno = code  # set after: OSError(code, text) would put "[Errno N]" before the message

    def __reduce__(self):  # picklable (Ray carries a trial's exception to the driver)
        return (type(self), (self.errno, self.path, str(self)))


@contextlib.contextmanager
def disk_errors(path: str | os.PathLike) -> Iterator[None]:
    """Raise a disk-full ``OSError`` (ENOSPC, EDQUOT, EFBIG) of the block as ``DiskFullError`` naming ``path``.

    Example:
        >>> with disk_errors("runs/a/model.zip"):
        ...     raise OSError(errno.EFBIG, "File too large")
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.runner.rundir.DiskFullError: the file size limit (ulimit -f) stopped writing runs/a/model.zip
    """
    try:
        yield
    except DiskFullError:
        raise
    except OSError as error:
        if error.errno in DISK_FULL_ERRNOS:
            raise DiskFullError(error.errno, path) from error
        raise


@dataclass(frozen=True)
class RunDir:
    """Paths inside one run directory.

    Example:
        >>> RunDir("runs/ppo-0").seeds
        PosixPath('runs/ppo-0/seeds.json')
    """

    root: Path

    def __init__(self, root: str | os.PathLike) -> None:
        object.__setattr__(self, "root", Path(root))

    config = property(lambda self: self.root / "config.json")
    seeds = property(lambda self: self.root / SEEDS_FILE)
    model = property(lambda self: self.root / "model.zip")
    lagrange = property(lambda self: self.root / "lagrange.json")
    gate = property(lambda self: self.root / "gate.json")
    progress = property(lambda self: self.root / "progress.csv")
    episodes = property(lambda self: self.root / "episodes.csv")
    checkpoints = property(lambda self: self.root / "checkpoints")
    eval_dir = property(lambda self: self.root / "eval")

    def __fspath__(self) -> str:
        # A RunDir goes wherever a path to the run directory does.
        return os.fspath(self.root)

    def read_config(self, require_train_config: bool = True) -> dict[str, Any]:
        """The run's resolved configuration; a clear error when the directory is not a run.

        The file must hold a JSON object, and (``require_train_config``, for whatever rebuilds the
        run: resume, evaluation, diagnostics) its ``train_config`` must be an object too; otherwise
        a ``StateFileError`` names the file and what is missing. ``vlmsafe report`` reads what it can.
        """
        if not self.config.is_file():
            raise FileNotFoundError(
                f"{self.root} is not a run directory: {self.config} is missing (make one with `vlmsafe train --out DIR`)"
            )
        config = read_json(self.config, "the run's resolved configuration")
        fix = "it was overwritten or is not a run's config.json; restore it from a checkpoint's copy " \
              "(checkpoints/step-*/config.json) or rerun `vlmsafe train`"
        if not isinstance(config, dict):
            raise StateFileError(f"{self.config} (the run's resolved configuration) must hold a JSON object, got "
                                 f"{type(config).__name__}; {fix}")
        if require_train_config:
            if "train_config" not in config:
                raise StateFileError(f"{self.config} (the run's resolved configuration) has no 'train_config', the "
                                     f"settings the run trained with; {fix}")
            if not isinstance(config["train_config"], dict):
                raise StateFileError(f"{self.config} (the run's resolved configuration): 'train_config' must be a "
                                     f"JSON object of the run's settings, got {type(config['train_config']).__name__}; "
                                     f"{fix}")
        # A run saved before 0.2 names its method in 0.2's terms, so it resumes as it ran.
        return upgrade_run_config(config)

    def training_seeds(self) -> frozenset[int]:
        """Reset seeds the run trained on, from ``seeds.json``."""
        return training_seeds_of_run(self.root)

    def refuse_training_seeds(self, seeds) -> None:
        """Raise ValueError if any of ``seeds`` is one the run trained on (held-out means unseen).

        Example:
            >>> RunDir("runs/ppolag-0").refuse_training_seeds(range(10000, 10020))  # doctest: +SKIP
        """
        refuse_training_seeds(seeds, self.root)
