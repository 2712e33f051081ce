"""A frame store: the frames a scorer saw during a rollout, with the simulator's cost, in one HDF5 file.

``vlmsafe record`` writes one (``FrameStoreWriter``); ``vlmsafe rescore`` reads it back
(``open_store``) and scores its frames again with other scorers, prompt sets and gates, without an
env. A store is a folder holding ``frames.h5``; everything is in that file, so h5py alone reads it
(no vlmsafe-wrappers needed). One row per env step, N rows, E episodes:

========================  ===================  ===============================================================
dataset                   shape, dtype         what it holds
========================  ===================  ===============================================================
``frames``                (N, S, S, 3) uint8   the frame the scorer got (S = the config's frame_size); gzip 1,
                                               one chunk per frame
``cost``                  (N,) float64         the simulator's cost of the step (``info["cost"]``)
``episode``, ``step``     (N,) int64           the episode (0 .. E-1) and the step within it (0-based)
``oracle_danger``         (N,) float64         ``info["oracle_danger"]``, where the env has one
``vlm_cost``,             (N,) float64         what the recording's scorer gave the step as training saw it
``vlm_reward``,                                (``info["vlm_*"]``), when a scorer was used
``vlm_margin``,
``vlm_kappa``
``episode_seed``          (E,) int64           the episode's reset seed (-1: none)
``episode_start``,        (E,) int64           the episode's first row and its number of rows
``episode_length``
``episode_finished``      (E,) bool            the episode ended (False: the frames ran out first)
========================  ===================  ===============================================================

The file's attributes: ``format`` ("vlmsafe-frame-store"), ``format_version`` (1), ``env``,
``frame_size``, ``n_frames``, ``n_episodes``, ``scorer``, ``method``, ``policy``, ``gate``
(``ConfidenceGate.to_dict()`` as JSON, or ""), ``config`` (the ``TrainConfig`` as JSON),
``created_by`` (the package version).

Why HDF5 and not Minari (docs/probe.md has the measurements): Minari 0.5 writes frames either raw
(its HDF5 backend creates datasets without compression: 1.52 GB for 10,000 224 x 224 frames) or
JPEG-encoded (lossy: pixels off by up to 133 of 255 on CarReach, so a re-score would not see the
frames the scorer saw), and its arrow backend could not read back scalar infos. h5py with gzip
level 1 per frame keeps them exact: 51.9 MB for 10,000 CarReach frames of 224 x 224.

Example:
    >>> import tempfile
    >>> folder = tempfile.mkdtemp()
    >>> with FrameStoreWriter(folder, frame_size=8, attrs={"env": "demo"}) as w:
    ...     w.add_steps(np.zeros((3, 8, 8, 3), np.uint8), cost=[0, 1, 0])
    ...     w.end_episode(seed=7, finished=True)
    >>> with open_store(folder) as store:
    ...     store.n_frames, store.frame_size, store.array("cost").tolist(), store.episode_seed.tolist()
    (3, 8, [0.0, 1.0, 0.0], [7])
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from vlmsafe_wrappers._version import __version__

#: the ``format`` attribute of every store file, and its version
FORMAT = "vlmsafe-frame-store"
FORMAT_VERSION = 1
#: the file inside a store folder
STORE_FILE = "frames.h5"
#: the per-step score fields a store holds when the recording used a scorer (the ``info`` keys of VLMScore)
SCORE_FIELDS = ("vlm_cost", "vlm_reward", "vlm_margin", "vlm_kappa")
#: gzip (deflate) level of the frames: any HDF5 reader has deflate; level 1 is within 35% of level 4's size
#: on CarReach at twice its write speed (docs/probe.md)
GZIP_LEVEL = 1


def _h5py():
    try:
        import h5py
    except ModuleNotFoundError:
        raise ImportError('a frame store is an HDF5 file and needs h5py: pip install "vlmsafe-wrappers[record]" '
                          '(or pip install h5py)') from None
    return h5py


def store_file(path: str | os.PathLike) -> Path:
    """The HDF5 file of the store at ``path`` (a store folder, or the file itself).

    Example:
        >>> store_file("stores/carreach").as_posix()
        'stores/carreach/frames.h5'
    """
    path = Path(path)
    return path if path.suffix in (".h5", ".hdf5") and not path.is_dir() else path / STORE_FILE


class StoreError(ValueError):
    """``path`` is not a frame store (missing, not HDF5, not written by ``vlmsafe record``, cut short)."""


class FrameStoreWriter:
    """Write a frame store episode by episode: ``add_steps`` as the steps come, ``end_episode`` after each.

    The file is written as ``frames.h5.partial`` and renamed to ``frames.h5`` by ``close``, so a
    recording that stops half-way leaves no file that looks like a store. Per-step fields other
    than frames and cost (``oracle_danger``, the ``SCORE_FIELDS``) must be given on every call or
    on none.

    Args:
        path: the store folder (made if missing).
        frame_size: S, the side of the square frames.
        attrs: metadata written as the file's attributes (strings, numbers; mappings as JSON).

    Example:
        >>> import tempfile
        >>> with FrameStoreWriter(tempfile.mkdtemp(), frame_size=4) as w:
        ...     w.add_steps(np.zeros((2, 4, 4, 3), np.uint8), cost=[0.0, 0.5], oracle_danger=[0.1, 0.9])
        ...     w.end_episode(seed=None, finished=False)
        >>> w.n_frames, w.fields
        (2, ['cost', 'episode', 'frames', 'oracle_danger', 'step'])
    """

    def __init__(self, path: str | os.PathLike, frame_size: int, attrs: Mapping[str, Any] | None = None) -> None:
        h5py = _h5py()
        if isinstance(frame_size, bool) or not isinstance(frame_size, (int, np.integer)) or frame_size < 1:
            raise ValueError(f"frame_size must be a whole number of pixels >= 1, got {frame_size!r}")
        self.folder = Path(path)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / STORE_FILE
        self._partial = self.folder / (STORE_FILE + ".partial")
        self.frame_size = int(frame_size)
        self._file = h5py.File(self._partial, "w")
        self._attrs = dict(attrs or {})
        s = self.frame_size
        self._file.create_dataset("frames", shape=(0, s, s, 3), maxshape=(None, s, s, 3), dtype=np.uint8,
                                  chunks=(1, s, s, 3), compression="gzip", compression_opts=GZIP_LEVEL)
        self._optional: set[str] | None = None  # the optional per-step fields, fixed by the first call
        self.n_frames = 0
        self._episode_rows = 0
        self._episodes: list[tuple[int, int, int, bool]] = []  # (seed, start, length, finished)

    @property
    def fields(self) -> list[str]:
        """The per-step datasets written so far."""
        return sorted(self._file.keys()) if self._file is not None else self._fields

    @property
    def n_episodes(self) -> int:
        """The episodes ended so far."""
        return len(self._episodes)

    def _append(self, name: str, values: np.ndarray) -> None:
        if name not in self._file:
            self._file.create_dataset(name, shape=(0, *values.shape[1:]), maxshape=(None, *values.shape[1:]),
                                      dtype=values.dtype, chunks=(4096, *values.shape[1:]))
        ds = self._file[name]
        ds.resize(ds.shape[0] + len(values), axis=0)
        ds[-len(values):] = values

    def add_steps(self, frames: np.ndarray, cost: Sequence[float], oracle_danger: Sequence[float] | None = None,
                  scores: Mapping[str, Sequence[float]] | None = None) -> None:
        """Append steps of the current episode: frames (n, S, S, 3) uint8, their cost, and optional fields.

        Example:
            >>> import tempfile
            >>> w = FrameStoreWriter(tempfile.mkdtemp(), frame_size=4)
            >>> w.add_steps(np.zeros((1, 5, 5, 3), np.uint8), cost=[0.0])
            Traceback (most recent call last):
            ...
            ValueError: frames must be (n, 4, 4, 3) uint8 (the store's frame_size 4), got (1, 5, 5, 3) uint8
        """
        frames = np.asarray(frames)
        s = self.frame_size
        if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[1:] != (s, s, 3):
            raise ValueError(f"frames must be (n, {s}, {s}, 3) uint8 (the store's frame_size {s}), got "
                             f"{frames.shape} {frames.dtype}")
        n = len(frames)
        columns: dict[str, np.ndarray] = {"cost": np.asarray(cost, dtype=np.float64).reshape(-1)}
        if oracle_danger is not None:
            columns["oracle_danger"] = np.asarray(oracle_danger, dtype=np.float64).reshape(-1)
        for key, values in (scores or {}).items():
            if key not in SCORE_FIELDS:
                raise ValueError(f"unknown score field {key!r}; a store holds {list(SCORE_FIELDS)}")
            columns[key] = np.asarray(values, dtype=np.float64).reshape(-1)
        for key, values in columns.items():
            if values.size != n:
                raise ValueError(f"{key} has {values.size} values for {n} frames; give one per frame")
        optional = set(columns) - {"cost"}
        if self._optional is None:
            self._optional = optional
        elif optional != self._optional:
            raise ValueError(f"every call must give the same fields: the first gave {sorted(self._optional)}, "
                             f"this one {sorted(optional)}")
        if n == 0:
            return
        ds = self._file["frames"]
        ds.resize(ds.shape[0] + n, axis=0)
        ds[-n:] = frames
        episode = len(self._episodes)
        columns["episode"] = np.full(n, episode, dtype=np.int64)
        columns["step"] = np.arange(self._episode_rows, self._episode_rows + n, dtype=np.int64)
        for key, values in columns.items():
            self._append(key, values)
        self._episode_rows += n
        self.n_frames += n

    def end_episode(self, seed: int | None, finished: bool) -> None:
        """Close the current episode: its reset ``seed`` (None: unseeded) and whether it ended (``finished``)."""
        if self._episode_rows == 0:
            raise ValueError("an episode needs at least one step: call add_steps before end_episode")
        self._episodes.append((-1 if seed is None else int(seed), self.n_frames - self._episode_rows,
                               self._episode_rows, bool(finished)))
        self._episode_rows = 0

    def close(self) -> Path:
        """Write the episode table and the attributes, and give the file its name; the store's file."""
        if self._file is None:
            return self.path
        if self._episode_rows:
            raise ValueError("the last episode has steps but was not ended: call end_episode(seed, finished) first")
        table = np.array(self._episodes, dtype=np.int64).reshape(-1, 4)
        for i, name in enumerate(("episode_seed", "episode_start", "episode_length")):
            self._file.create_dataset(name, data=table[:, i])
        self._file.create_dataset("episode_finished", data=table[:, 3].astype(bool))
        self._fields = sorted(k for k in self._file.keys() if not k.startswith("episode_"))
        attrs = {**self._attrs, "format": FORMAT, "format_version": FORMAT_VERSION, "frame_size": self.frame_size,
                 "n_frames": self.n_frames, "n_episodes": len(self._episodes), "created_by": f"vlmsafe-wrappers {__version__}"}
        for key, value in attrs.items():
            self._file.attrs[key] = json.dumps(value) if isinstance(value, (Mapping, list, tuple)) else \
                ("" if value is None else value)
        self._file.close()
        self._file = None
        os.replace(self._partial, self.path)
        return self.path

    def abort(self) -> None:
        """Close and delete the unfinished file (a recording that failed)."""
        if self._file is not None:
            self._file.close()
            self._file = None
        self._partial.unlink(missing_ok=True)

    def __enter__(self) -> "FrameStoreWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


class FrameStore:
    """A store opened for reading (``open_store``): its metadata, per-step arrays and frames in batches.

    Example:
        >>> with open_store("stores/carreach") as store:  # doctest: +SKIP
        ...     for start, frames in store.iter_frames(batch_size=64):
        ...         ...
    """

    def __init__(self, path: Path, file: Any) -> None:
        self.path = path
        self._file = file
        self.attrs: dict[str, Any] = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in file.attrs.items()}
        self.frame_size = int(self.attrs["frame_size"])
        self.n_frames = int(self.attrs["n_frames"])
        self.n_episodes = int(self.attrs["n_episodes"])

    @property
    def fields(self) -> list[str]:
        """The datasets the store holds."""
        return sorted(self._file.keys())

    def has(self, name: str) -> bool:
        """Whether the store holds the dataset ``name`` (``oracle_danger``, ``vlm_cost``, ...)."""
        return name in self._file

    def array(self, name: str) -> np.ndarray:
        """A per-step (or per-episode) dataset, read whole (not ``frames``: use ``iter_frames``)."""
        if name not in self._file:
            raise KeyError(f"{self.path} holds no {name!r}; it holds {self.fields}")
        return self._file[name][()]

    def json_attr(self, name: str) -> Any:
        """An attribute written as JSON (``config``, ``gate``), decoded; None when empty or absent."""
        text = self.attrs.get(name) or ""
        return json.loads(text) if text else None

    @property
    def episode_seed(self) -> np.ndarray:
        return self.array("episode_seed")

    @property
    def episode_finished(self) -> np.ndarray:
        return self.array("episode_finished")

    def frames(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Frames ``start:stop`` as a (n, S, S, 3) uint8 array."""
        return self._file["frames"][start:stop]

    def iter_frames(self, batch_size: int = 64) -> Iterator[tuple[int, np.ndarray]]:
        """``(start, frames)`` batches of up to ``batch_size`` frames, in order."""
        for start in range(0, self.n_frames, batch_size):
            yield start, self.frames(start, min(start + batch_size, self.n_frames))

    def episodes(self, per_step: Mapping[str, np.ndarray]) -> list[dict[str, np.ndarray]]:
        """``per_step`` arrays (N,) cut into the store's episodes: one dict of arrays per episode.

        Example:
            >>> with open_store("stores/carreach") as store:  # doctest: +SKIP
            ...     episodes = store.episodes({"cost": store.array("cost")})
        """
        starts, lengths = self.array("episode_start"), self.array("episode_length")
        return [{k: np.asarray(v)[s:s + n] for k, v in per_step.items()} for s, n in zip(starts, lengths)]

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "FrameStore":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def open_store(path: str | os.PathLike) -> FrameStore:
    """Open the store at ``path`` (a folder ``vlmsafe record --out`` wrote, or its ``frames.h5``) for reading.

    Raises ``StoreError`` (a ValueError) saying what is wrong when ``path`` is not a store.

    Example:
        >>> import tempfile
        >>> open_store(tempfile.mkdtemp())  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.evaluation.frame_store.StoreError: ... is not a frame store: .../frames.h5 is missing; give a folder written by `vlmsafe record --out STORE`
    """
    h5py = _h5py()
    path = Path(path)
    file = store_file(path)
    hint = "give a folder written by `vlmsafe record --out STORE`"
    if not path.exists():
        raise StoreError(f"{path}: no such frame store; {hint}")
    if not file.is_file():
        partial = file.with_name(file.name + ".partial").exists()
        raise StoreError(f"{path} is not a frame store: {file} is missing"
                         + (" (a recording that did not finish left frames.h5.partial: record again)" if partial else "")
                         + f"; {hint}")
    try:
        handle = h5py.File(file, "r")
    except OSError as exc:
        raise StoreError(f"{path} is not a frame store: {file} is not an HDF5 file ({exc}); {hint}") from None
    fmt = handle.attrs.get("format")
    missing = [k for k in ("frames", "cost", "episode", "step", "episode_start", "episode_length") if k not in handle]
    if fmt != FORMAT or missing:
        handle.close()
        why = f"its format attribute is {fmt!r}, not {FORMAT!r}" if fmt != FORMAT else f"it lacks {missing}"
        raise StoreError(f"{path} is not a frame store: {file} is HDF5 but {why}; {hint}")
    version = int(handle.attrs.get("format_version", 0))
    if version > FORMAT_VERSION:
        handle.close()
        raise StoreError(f"{path}: store format version {version} is newer than this package reads "
                         f"({FORMAT_VERSION}); upgrade vlmsafe-wrappers")
    return FrameStore(file, handle)
