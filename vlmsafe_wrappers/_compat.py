"""Module paths from before the package layout of 0.2 (issue 17), mapped to where the code lives now.

SB3 model zips pickle classes by module path (``policy_class``, ``rollout_buffer_class``, CPO's
``last_step``), and user scripts import by path, so a file saved by an older vlmsafe-wrappers
names modules that no longer exist. ``install`` (run by ``import vlmsafe_wrappers``) puts a finder
at the end of ``sys.meta_path`` that answers each old path with the module it became, so those
zips load and those imports keep working, with a ``DeprecationWarning`` naming the new path.

Example:
    >>> import importlib, warnings, vlmsafe_wrappers
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("ignore", DeprecationWarning)
    ...     old = importlib.import_module("vlmsafe_wrappers.evaluation.seeds")
    >>> old is importlib.import_module("vlmsafe_wrappers.wrappers.held_out_seeds")
    True
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings
from types import ModuleType

#: old module path -> the module that holds its code now (the one place these are listed)
MOVED_MODULES: dict[str, str] = {
    "vlmsafe_wrappers.sb3.ppolag": "vlmsafe_wrappers.algos.ppolag",
    "vlmsafe_wrappers.sb3.cpo": "vlmsafe_wrappers.algos.cpo",
    "vlmsafe_wrappers.sb3.cost_buffer": "vlmsafe_wrappers.algos.cost_buffer",
    "vlmsafe_wrappers.sb3.policies": "vlmsafe_wrappers.algos.policies",
    "vlmsafe_wrappers.sb3.training": "vlmsafe_wrappers.runner.training",
    "vlmsafe_wrappers.sb3.checkpoint": "vlmsafe_wrappers.runner.checkpoint",
    "vlmsafe_wrappers.sb3.logs": "vlmsafe_wrappers.runner.logs",
    "vlmsafe_wrappers.config": "vlmsafe_wrappers.runner.config",
    "vlmsafe_wrappers.methods": "vlmsafe_wrappers.runner.methods",
    "vlmsafe_wrappers.rundir": "vlmsafe_wrappers.runner.rundir",
    "vlmsafe_wrappers.sweep": "vlmsafe_wrappers.runner.sweep",
    "vlmsafe_wrappers.zoo": "vlmsafe_wrappers.runner.zoo",
    "vlmsafe_wrappers.evaluation.report": "vlmsafe_wrappers.runner.report",
    "vlmsafe_wrappers.evaluation.diagnose": "vlmsafe_wrappers.runner.diagnose",
    "vlmsafe_wrappers.evaluation.seeds": "vlmsafe_wrappers.wrappers.held_out_seeds",
}


class MovedModuleFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Imports an old module path as the module it moved to (the same module object, not a copy).

    Example:
        >>> any(isinstance(f, MovedModuleFinder) for f in sys.meta_path)
        True
    """

    def find_spec(self, fullname: str, path=None, target=None):
        if fullname not in MOVED_MODULES:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec) -> ModuleType:
        new = MOVED_MODULES[spec.name]
        warnings.warn(f"{spec.name} moved to {new}; import it from there (the old path keeps working for files "
                      f"saved by vlmsafe-wrappers 0.1)", DeprecationWarning, stacklevel=2)
        return importlib.import_module(new)

    def exec_module(self, module: ModuleType) -> None:
        pass  # the new module is already executed


def install() -> None:
    """Add the finder once, after the regular ones (a module that exists is always found first)."""
    if not any(isinstance(f, MovedModuleFinder) for f in sys.meta_path):
        sys.meta_path.append(MovedModuleFinder())
