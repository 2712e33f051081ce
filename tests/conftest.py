"""Test-wide settings: headless MuJoCo, one torch thread per test process, and how xdist shares the work.

``make test`` runs the suite on pytest-xdist workers, one per core (``-n auto --dist loadgroup``),
after the tests marked ``serial`` (process kills and timings that must have the machine to
themselves) have run alone. Each worker (and each process a test starts, which inherits the
environment) gets one torch / OpenMP thread: two workers with torch's default of one thread per
core oversubscribe the machine, and on these 2 cores two threads made a CLIP frame 8x slower than
one under load.

Two rules below keep the parallel run correct and short:

- the tests of a module that share a module- or session-scoped fixture of that module (a trained
  tiny run, a built MetaDrive env, a Ray cluster) go to one worker (an ``xdist_group`` per
  module), so the fixture is built once, as in a serial run, and never twice at the same time;
- tests marked ``slow`` are handed out first, so the minute-long ones do not start last and leave
  one worker running alone at the end.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

import pytest

# MuJoCo renders headless only through EGL on this machine; set before any mujoco import.
os.environ.setdefault("MUJOCO_GL", "egl")
# Read by torch (and OpenBLAS / MKL) when it is first imported, so before any test imports it.
os.environ.setdefault("OMP_NUM_THREADS", "1")
# SB3's learn() without a logger folder makes a new /tmp/SB3-<date> for each run (1,714 of them after one
# day of test runs); the tests' and their subprocesses' runs share one folder, removed at the end.
if "SB3_LOGDIR" not in os.environ:
    os.environ["SB3_LOGDIR"] = tempfile.mkdtemp(prefix="vlmsafe-tests-sb3-")
    atexit.register(shutil.rmtree, os.environ["SB3_LOGDIR"], True)


def _shares_a_module_fixture(item: pytest.Item) -> bool:
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    module_file = str(getattr(item, "fspath", ""))
    for defs in info.name2fixturedefs.values():
        fixture = defs[-1]
        if fixture.scope in ("module", "package", "session") and str(getattr(fixture, "baseid", "")) != "" \
                and module_file.endswith(fixture.baseid.split("::")[0]):
            return True
    return False


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if _shares_a_module_fixture(item):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))
    # Stable: within each half, collection order (and so each module's order) is kept.
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
