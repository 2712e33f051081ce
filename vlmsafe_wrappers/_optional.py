"""Optional dependencies: import one, or fail naming the extra of vlmsafe-wrappers that installs it.

``import vlmsafe_wrappers`` needs only gymnasium, numpy and OpenCV; each heavier part needs an
extra (``pip install "vlmsafe-wrappers[sb3]"``). The parts call ``require`` where they import one,
so a missing package says which extra to install instead of a bare ``No module named ...``.
"""

from __future__ import annotations

import importlib
from types import ModuleType

#: Optional packages by the module a ``ModuleNotFoundError`` names: (distribution, the extra of
#: vlmsafe-wrappers that installs it), read from pyproject.toml's ``[project.optional-dependencies]``
#: (tests/test_cli_errors.py checks that they agree).
#: The one table of module -> extra: ``vlmsafe_wrappers.cli.errors`` names the extra of a failed
#: import with it, and ``EXTRAS`` (what ``require`` may name) is read from it.
OPTIONAL_MODULES: dict[str, tuple[str, str]] = {
    "torch": ("torch", "clip"),
    "torchvision": ("torchvision", "clip"),
    "open_clip": ("open_clip_torch", "clip"),
    "safetensors": ("safetensors", "clip"),
    "transformers": ("transformers", "vlm"),
    "PIL": ("pillow", "vlm"),
    "stable_baselines3": ("stable-baselines3", "sb3"),
    "sb3_contrib": ("sb3-contrib", "sb3"),
    "rich": ("rich", "sb3"),
    "tensorboard": ("tensorboard", "sb3"),
    "highway_env": ("highway-env", "highway"),
    "mujoco": ("mujoco", "mujoco"),
    "imageio": ("imageio", "mujoco"),
    "pybullet": ("pybullet", "bullet"),
    "metadrive": ("metadrive-simulator", "metadrive"),
    "scipy": ("scipy", "stats"),
    "h5py": ("h5py", "record"),
    "wandb": ("wandb", "track"),
    "matplotlib": ("matplotlib", "stats"),
    "ray": ("ray", "sweep"),
    "rl_zoo3": ("rl_zoo3", "zoo"),
    "moviepy": ("moviepy", "video"),
    "psutil": ("psutil", "bench"),
}

#: the extras of pyproject.toml that ``require`` may name (a typo in a call site fails loudly).
EXTRAS = frozenset(extra for _, extra in OPTIONAL_MODULES.values())


class MissingOptionalDependency(ImportError):
    """An optional package is not installed; the message names the extra that installs it.

    Example:
        >>> raise MissingOptionalDependency("plots need matplotlib ...", name="matplotlib")  # doctest: +SKIP
    """


def install_command(extra: str) -> str:
    """The pip command that installs ``extra``.

    Example:
        >>> install_command("sb3")
        'pip install "vlmsafe-wrappers[sb3]"'
    """
    if extra not in EXTRAS:
        raise ValueError(f"unknown extra {extra!r}; vlmsafe-wrappers has {sorted(EXTRAS)}")
    return f'pip install "vlmsafe-wrappers[{extra}]"'


def require(module: str, extra: str, what: str) -> ModuleType:
    """Import ``module`` for ``what``, or raise ``MissingOptionalDependency`` saying to install ``extra``.

    The original ``ImportError`` (which may name a dependency of ``module`` rather than ``module``
    itself) is kept as the cause and quoted in the message.

    Example:
        >>> require("json", "stats", "this example").__name__
        'json'
        >>> require("no_such_module_here", "stats", "this example")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers._optional.MissingOptionalDependency: this example needs no_such_module_here (the 'stats' extra), which could not be imported: No module named 'no_such_module_here'. Install it with: pip install "vlmsafe-wrappers[stats]"
    """
    command = install_command(extra)
    try:
        return importlib.import_module(module)
    except ImportError as error:
        raise MissingOptionalDependency(
            f"{what} needs {module} (the {extra!r} extra), which could not be imported: {error}. "
            f"Install it with: {command}", name=module
        ) from error
