"""Training logs that never lose rows: an append-only ``progress.csv`` and a per-episode ``episodes.csv``.

SB3's ``CSVOutputFormat`` opens its file with ``"w+"``: a resumed run would start the file again,
and a kill during the resumed segment would lose every earlier row. Here:

- :class:`AppendCSVOutputFormat` is an SB3 ``KVWriter`` that appends one flushed row per dump to
  an existing file (a new column rewrites the file atomically with the wider header, as SB3's
  writer rewrites it in place).
- :class:`EpisodeLogCallback` writes ``episodes.csv``: one flushed row per finished training
  episode (``timesteps, env, seed, return, cost, length``).
- :func:`truncate_csv` drops the rows a resumed run will write again (those after its
  checkpoint) and a half-written last line, so rows are neither duplicated nor missing.
- :func:`resume_log` does that on a resume, after checking the rows up to the checkpoint
  against the checkpoint's own copy of the file (a cut, emptied or edited log is restored from
  it, and said so); :func:`rows_up_to` is the part kept, as text.
- :class:`ContinuingLogger` is SB3's ``Logger`` with the per-``learn()`` counters SB3 restarts
  (``time/iterations``, ``time/time_elapsed``) carried on across resumes.

Importing this module imports stable_baselines3.
"""

from __future__ import annotations

import csv
import io
import os
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import KVWriter, Logger, TensorBoardOutputFormat, filter_excluded_keys

from vlmsafe_wrappers.fileio import StateFileError, atomic_write_text
from vlmsafe_wrappers.runner.rundir import disk_errors

__all__ = ["EPISODE_COLUMNS", "AppendCSVOutputFormat", "ContinuingLogger", "EpisodeLogCallback", "resume_log",
           "rows_up_to", "truncate_csv"]

#: The columns of ``episodes.csv``.
EPISODE_COLUMNS = ("timesteps", "env", "seed", "return", "cost", "length")


def _complete_lines(path: Path) -> list[str]:
    """The file's lines that end with a newline (a kill can leave the last one cut off)."""
    if not path.is_file():
        return []
    text = path.read_text(encoding="utf-8")
    lines = text.splitlines(keepends=True)
    return [line for line in lines if line.endswith("\n")]


def _kept_lines(path: Path, column: str, max_value: float | None) -> list[str]:
    lines = _complete_lines(path)
    if not lines:
        return []
    header = next(csv.reader([lines[0]]))
    if column not in header:
        raise ValueError(f"{path} has no column {column!r} (its header: {header}); it is not a log this run wrote")
    index = header.index(column)
    kept = [lines[0]]
    for number, line in enumerate(lines[1:], start=2):
        fields = next(csv.reader([line]))
        try:
            value = float(fields[index])
        except (IndexError, ValueError):
            raise ValueError(f"{path} line {number} has no number in column {column!r}: {line.strip()!r}") from None
        if max_value is not None and value <= max_value:
            kept.append(line)
    return kept


def rows_up_to(path: str | os.PathLike, column: str, max_value: float | None) -> str:
    """The header and the complete rows of ``path`` whose ``column`` is <= ``max_value``, as text.

    What :func:`truncate_csv` keeps; "" for a missing or empty file. ``ValueError`` naming the
    line when a row has no number in ``column``.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "episodes.csv"
        >>> _ = p.write_text("timesteps,seed\\n50,0\\n100,1\\n")
        >>> rows_up_to(p, "timesteps", 50)
        'timesteps,seed\\n50,0\\n'
    """
    return "".join(_kept_lines(Path(path), column, max_value))


def truncate_csv(path: str | os.PathLike, column: str, max_value: float | None) -> int:
    """Keep the header and the rows whose ``column`` is <= ``max_value``; return how many rows were kept.

    ``max_value=None`` keeps no row (a run that starts again from step 0). A cut-off last line
    (no newline: the process was killed while writing it) is dropped too. The file is rewritten
    atomically, and its kept lines keep their bytes. One record per line is assumed, as SB3 and
    :class:`EpisodeLogCallback` write them. A missing file is left missing.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "progress.csv"
        >>> _ = p.write_text("a,time/total_timesteps\\n1,100\\n2,200\\n3,30")
        >>> truncate_csv(p, "time/total_timesteps", 100), p.read_text()
        (1, 'a,time/total_timesteps\\n1,100\\n')
    """
    path = Path(path)
    kept = _kept_lines(path, column, max_value)
    if kept or path.is_file():
        with disk_errors(path):
            atomic_write_text(path, "".join(kept))
    return max(0, len(kept) - 1)


def _parsed_rows(text: str) -> list[dict[str, str]]:
    # Empty cells do not count: a column added after a row pads that row with one.
    return [{k: v for k, v in row.items() if v not in ("", None)} for row in csv.DictReader(io.StringIO(text))]


def _steps(rows: list[dict[str, str]], column: str) -> list[float]:
    return [float(r[column]) for r in rows if column in r]


def resume_log(path: str | os.PathLike, column: str, step: int, saved: bytes | None,
               expected_steps: Sequence[int] | None = None, checkpoint: str = "the checkpoint") -> str | None:
    """Cut a log back to a resumed checkpoint's ``step``, after checking it against the checkpoint's copy.

    ``saved`` is the checkpoint's copy of the file (its rows up to ``step``). Where the file's
    rows up to ``step`` are the same rows, the file is cut back to them (as :func:`truncate_csv`);
    otherwise (the file was cut mid-way, emptied, edited or is missing) it is replaced by the
    copy, and the returned note says what was wrong. A checkpoint without a copy (written by an
    older vlmsafe-wrappers) cannot repair: with ``expected_steps`` (the ``column`` value of every
    row up to ``step``, known for on-policy ``progress.csv``) a file whose rows differ from them
    raises ``StateFileError`` naming it. Returns None when nothing had to be repaired.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "progress.csv"
        >>> _ = p.write_text("x,step\\n1,50\\n")  # the row of step 100 is gone
        >>> note = resume_log(p, "step", 100, saved=b"x,step\\n1,50\\n2,100\\n")
        >>> "1 row up to step 100 where the checkpoint has 2" in note, p.read_text()
        (True, 'x,step\\n1,50\\n2,100\\n')
    """
    path = Path(path)
    try:
        current: str | None = rows_up_to(path, column, step)
        problem = None
    except ValueError as error:
        current, problem = None, str(error)
    if saved is not None:
        saved_text = saved.decode("utf-8")
        if current is not None and _parsed_rows(current) == _parsed_rows(saved_text):
            with disk_errors(path):
                atomic_write_text(path, current)
            return None
        want = len(_parsed_rows(saved_text))
        if problem is None:
            have = len(_parsed_rows(current or ""))
            if not path.is_file():
                problem = f"{path} is missing"
            elif have < want:
                problem = (f"{path} has {have} row{'s' if have != 1 else ''} up to step {step} where the checkpoint "
                           f"has {want} (the file was cut or emptied)")
            else:
                problem = f"{path} differs from the checkpoint's copy in its rows up to step {step} (edited?)"
        with disk_errors(path):
            atomic_write_text(path, saved_text)
        return f"note: {problem}; restored its {want} rows up to step {step} from {checkpoint}'s copy"
    if current is None:
        raise StateFileError(f"{problem}; {checkpoint} (written by an older vlmsafe-wrappers) keeps no copy of it to "
                             f"repair from: restore the file from a backup, or train into another --out")
    if expected_steps is not None:
        got = _steps(_parsed_rows(current), column)
        if got != [float(s) for s in expected_steps]:
            missing = sorted(set(float(s) for s in expected_steps) - set(got))
            shown = ", ".join(f"{m:g}" for m in missing[:5]) + (" ..." if len(missing) > 5 else "")
            raise StateFileError(
                f"{path} does not hold one row per rollout up to the checkpoint's step {step}: "
                f"{len(got)} rows where {len(expected_steps)} were written"
                + (f" (missing steps {shown})" if missing else " (rows out of order or repeated)")
                + f"; it was cut, emptied or edited, and {checkpoint} (written by an older vlmsafe-wrappers) keeps no "
                  f"copy to repair it from. Restore the file from a backup, or train into another --out")
    with disk_errors(path):
        atomic_write_text(path, current)
    return None


def _format_value(value: Any, quotechar: str = '"') -> str:
    if isinstance(value, str):
        # SB3's CSV quoting: quote every string, double the quotes inside.
        return quotechar + value.replace(quotechar, quotechar * 2) + quotechar
    return "" if value is None else str(value)


class AppendCSVOutputFormat(KVWriter):
    """SB3's CSV output, appending to an existing file instead of starting it again.

    Rows are formatted as SB3's ``CSVOutputFormat`` formats them and each row is flushed as it
    is written, so a kill loses at most the row being written (which :func:`truncate_csv` then
    drops). When a dump brings a key the header does not have, the file is rewritten
    atomically with the key added (earlier rows get an empty cell).

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "progress.csv"
        >>> w = AppendCSVOutputFormat(p); w.write({"a": 1}, {"a": None}); w.close()
        >>> w = AppendCSVOutputFormat(p); w.write({"a": 2, "b": 0.5}, {"a": None, "b": None}); w.close()
        >>> print(p.read_text(), end="")
        a,b
        1,
        2,0.5
    """

    def __init__(self, filename: str | os.PathLike) -> None:
        self.path = Path(filename)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        lines = _complete_lines(self.path)
        if self.path.is_file() and self.path.stat().st_size != sum(len(line.encode("utf-8")) for line in lines):
            atomic_write_text(self.path, "".join(lines))  # a row cut off by a kill
        self.keys: list[str] = next(csv.reader([lines[0]])) if lines else []
        self.file: io.TextIOWrapper = open(self.path, "a", encoding="utf-8", newline="")
        self._failed = False

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, tuple[str, ...]], step: int = 0) -> None:
        key_values = filter_excluded_keys(key_values, key_excluded, "csv")
        extra = [key for key in key_values if key not in self.keys]
        try:
            with disk_errors(self.path):
                if extra:
                    self._widen(extra)
                self.file.write(",".join(_format_value(key_values.get(key)) for key in self.keys) + "\n")
                self.file.flush()
        except OSError:
            self._failed = True
            raise

    def _widen(self, extra: list[str]) -> None:
        self.file.close()
        lines = _complete_lines(self.path)
        pad = "," * len(extra)
        self.keys = self.keys + extra
        body = [line[:-1] + pad + "\n" for line in lines[1:]]
        atomic_write_text(self.path, ",".join(self.keys) + "\n" + "".join(body))
        self.file = open(self.path, "a", encoding="utf-8", newline="")

    def sync(self) -> None:
        """fsync the file (rows already survive a process kill once flushed; this is for power loss)."""
        with disk_errors(self.path):
            self.file.flush()
            os.fsync(self.file.fileno())

    def close(self) -> None:
        if not self.file.closed:
            try:
                self.file.close()
            except OSError:
                # The write that failed raised already; closing cannot flush its row either (a resume drops
                # the cut-off row).
                if not self._failed:
                    raise


def _wait_until_a_new_event_file_sorts_last(folder: Path) -> None:
    """Wait (at most about a second) until an event file made now would sort after the folder's others.

    TensorBoard reads a folder's event files in name order, and ``purge_step`` only hides events
    of the files read before it. A file is named ``events.out.tfevents.<seconds>.<host>.<pid>.<n>``,
    with ``n`` a per-process counter: a segment started within the same second as the last one
    (a resume in the same process, as tests and notebooks do) gets a name that may sort first
    ("...10" < "...9"), and then the crashed segment's steps would win.
    """
    stamps = []
    for path in folder.glob("events.out.tfevents.*"):
        try:
            stamps.append(int(path.name.split(".")[3]))
        except (IndexError, ValueError):
            continue
    if stamps:
        deadline = time.monotonic() + 2.0
        while int(time.time()) <= max(stamps) and time.monotonic() < deadline:
            time.sleep(0.02)


class ResumingTensorBoardOutputFormat(TensorBoardOutputFormat):
    """SB3's TensorBoard writer that hides what an interrupted segment logged after the checkpoint.

    A run killed after a row was logged but before the next checkpoint resumes from that
    checkpoint and logs those steps again; progress.csv is cut back (``truncate_csv``), and here
    TensorBoard's ``purge_step`` does the same for the event files: events of earlier files whose
    step is >= ``purge_step`` are dropped when TensorBoard reads the folder. A resumed run passes
    the checkpoint's step + 1 (the checkpoint's own row was written before it and is kept); a run
    that starts again because it never completed a checkpoint passes 0.

    Example:
        >>> import pathlib, tempfile
        >>> folder = tempfile.mkdtemp()
        >>> writer = ResumingTensorBoardOutputFormat(folder, purge_step=101)  # resuming from step 100
        >>> writer.write({"safety/lambda": 0.5}, {"safety/lambda": None}, step=150); writer.close()
        >>> len(list(pathlib.Path(folder).glob("events.out.tfevents.*")))
        1
    """

    def __init__(self, folder: str, purge_step: int | None = None) -> None:
        from torch.utils.tensorboard import SummaryWriter

        _wait_until_a_new_event_file_sorts_last(Path(folder))
        # Not super().__init__: it would open a second writer (and event file) without purge_step.
        self.writer = SummaryWriter(log_dir=folder, purge_step=purge_step)
        self._is_closed = False
        writer = getattr(getattr(self.writer, "file_writer", None), "event_writer", None)
        self.path = Path(getattr(writer, "_file_name", None) or Path(folder) / "events.out.tfevents.*")

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, tuple[str, ...]], step: int = 0) -> None:
        with disk_errors(self.path):  # TensorBoard's writer thread raises its failed write here
            super().write(key_values, key_excluded, step)

    def close(self) -> None:
        with disk_errors(self.path):
            super().close()


class ContinuingLogger(Logger):
    """SB3's ``Logger`` whose per-``learn()`` counters carry on from a resumed run's checkpoint.

    SB3 counts ``time/iterations`` and ``time/time_elapsed`` from 0 in every ``learn()`` call; a
    resumed run adds the values the run had reached, so its rows continue the earlier ones.
    ``pending()`` and ``restore_pending()`` carry the values recorded but not yet dumped (SB3
    records ``train/*`` after a dump, so they belong to the next row) through a checkpoint.

    Example:
        >>> logger = ContinuingLogger(None, [], offsets={"time/iterations": 10})
        >>> logger.record("time/iterations", 1); logger.name_to_value["time/iterations"]
        11
    """

    def __init__(self, folder: str | None, output_formats: list[KVWriter], offsets: dict[str, float] | None = None):
        super().__init__(folder, output_formats)
        self.offsets = dict(offsets or {})

    def record(self, key: str, value: Any, exclude: str | tuple[str, ...] | None = None) -> None:
        if key in self.offsets and isinstance(value, (int, float, np.number)):
            value = type(value)(value + self.offsets[key])
        super().record(key, value, exclude)

    def pending(self) -> list[dict[str, Any]]:
        """The recorded, not yet dumped values as JSON types (numpy scalars keep their dtype)."""
        out = []
        for key, value in self.name_to_value.items():
            if isinstance(value, np.generic):
                entry = {"key": key, "value": value.item(), "dtype": value.dtype.name}
            elif isinstance(value, (bool, int, float, str)) or value is None:
                entry = {"key": key, "value": value, "dtype": None}
            else:
                continue  # figures, videos, hparams: not part of a CSV row
            entry["count"] = self.name_to_count.get(key, 0)
            exclude = self.name_to_excluded.get(key)
            entry["exclude"] = None if exclude is None else list(exclude)
            out.append(entry)
        return out

    def restore_pending(self, entries: Sequence[dict[str, Any]]) -> None:
        """Put ``pending()`` values back, as if recorded in this process."""
        for entry in entries:
            value = entry["value"]
            if entry["dtype"] is not None:
                value = np.dtype(entry["dtype"]).type(value)
            self.name_to_value[entry["key"]] = value
            self.name_to_count[entry["key"]] = entry["count"]
            self.name_to_excluded[entry["key"]] = tuple(entry["exclude"] or ())


class EpisodeLogCallback(BaseCallback):
    """Write one ``episodes.csv`` row per finished training episode, flushed as it is written.

    Columns: ``timesteps`` (the run's step count when the episode ended), ``env`` (worker
    index), ``seed`` (the episode's reset seed, ``info["reset_seed"]`` from ``SeedSchedule``),
    ``return`` and ``length`` (SB3 ``Monitor``'s ``info["episode"]``: the environment's own,
    unshaped return), ``cost`` (J_C, ``CostBudget``'s ``info["episode_cost"]``). An existing
    file is appended to; a resumed run truncates it to its checkpoint first (:func:`truncate_csv`).

    Args:
        path: the CSV file.
        cost_key: the info key of the episode's cost so far.

    Example:
        >>> import gymnasium as gym, tempfile, pathlib, vlmsafe_wrappers as vw
        >>> from stable_baselines3 import PPO
        >>> from stable_baselines3.common.monitor import Monitor
        >>> env = Monitor(vw.CostBudget(vw.SeedSchedule(gym.make("CartPole-v1"), [3, 4]),
        ...               cost_fn=lambda *_: 0.0), info_keywords=("episode_cost",))
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "episodes.csv"
        >>> _ = PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=1).learn(64, callback=EpisodeLogCallback(path))
        >>> path.read_text().splitlines()[0]
        'timesteps,env,seed,return,cost,length'
    """

    def __init__(self, path: str | os.PathLike, cost_key: str = "episode_cost", verbose: int = 0) -> None:
        super().__init__(verbose=verbose)
        self.path = Path(path)
        self.cost_key = cost_key
        self.file: io.TextIOWrapper | None = None
        self.rows_written = 0
        self._failed = False

    def _on_training_start(self) -> None:
        if self.file is None or self.file.closed:
            lines = _complete_lines(self.path)
            if lines and next(csv.reader([lines[0]])) != list(EPISODE_COLUMNS):
                raise ValueError(f"{self.path} has the header {lines[0].strip()!r}, not {','.join(EPISODE_COLUMNS)!r}")
            with disk_errors(self.path):
                if self.path.is_file() and self.path.stat().st_size != sum(len(line.encode("utf-8")) for line in lines):
                    atomic_write_text(self.path, "".join(lines))
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self.file = open(self.path, "a", encoding="utf-8", newline="")
                if not lines:
                    self.file.write(",".join(EPISODE_COLUMNS) + "\n")
                    self.file.flush()

    def _on_step(self) -> bool:
        dones = self.locals["dones"]
        infos = self.locals["infos"]
        for i in np.flatnonzero(dones):
            info = infos[i]
            missing = [k for k in ("episode", "reset_seed", self.cost_key) if k not in info]
            if missing:
                raise KeyError(
                    f"EpisodeLogCallback needs info {missing} at the end of an episode (env {i}): wrap each env with "
                    f"SeedSchedule (reset_seed), CostBudget ({self.cost_key}) and SB3's Monitor (episode)"
                )
            episode = info["episode"]
            row = (self.num_timesteps, int(i), info["reset_seed"], float(episode["r"]), float(info[self.cost_key]),
                   int(episode["l"]))
            try:
                with disk_errors(self.path):
                    self.file.write(",".join(str(v) for v in row) + "\n")
                    self.file.flush()
            except OSError:
                self._failed = True
                raise
            self.rows_written += 1
        return True

    def sync(self) -> None:
        """fsync the file (flushed rows survive a process kill already; this is for power loss)."""
        if self.file is not None and not self.file.closed:
            with disk_errors(self.path):
                self.file.flush()
                os.fsync(self.file.fileno())

    def close(self) -> None:
        if self.file is not None and not self.file.closed:
            try:
                self.file.close()
            except OSError:
                if not self._failed:  # else the failed write raised already; a resume drops its cut-off row
                    raise

    def _on_training_end(self) -> None:
        if self.file is not None:
            with disk_errors(self.path):
                self.file.flush()
