"""Keep triton from loading into a process where Mesa's software EGL already mapped its LLVM.

MuJoCo renders headless through EGL; on machines without a GPU that is Mesa's llvmpipe, which maps
``libLLVM``. triton (pulled in lazily by torch: ``torch._dynamo`` imports it the first time an
optimizer is built, and by open_clip) links its own LLVM, and loading it *after* Mesa's segfaults
the process (measured here: render then ``import triton`` -> rc 139; ``import triton`` then render
-> fine). Nothing here compiles triton kernels, so the fix is an import hook: a meta-path finder,
installed when ``vlmsafe_wrappers`` is imported, that looks at the process's mapped libraries at
the moment anything imports triton and, when Mesa's LLVM is already there, makes the import fail
with a ``ModuleNotFoundError`` that says why. torch then treats triton as absent, which is what it
is on a CPU anyway. The check runs at import time rather than once at start-up because the
dangerous order (render first, optimizer later) is decided long after ``vlmsafe_wrappers`` loads.
"""

from __future__ import annotations

import importlib.abc
import sys

#: substrings of /proc/self/maps lines that mean Mesa's LLVM is mapped (Mesa links libLLVM; newer
#: Mesa releases load it through libgallium)
MESA_LLVM_MARKERS = ("libLLVM", "libgallium")


def mesa_llvm_is_loaded() -> bool:
    """Whether a Mesa LLVM library is mapped into this process (False where /proc is missing).

    Example:
        >>> isinstance(mesa_llvm_is_loaded(), bool)
        True
    """
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as maps:
            return any(marker in line for line in maps for marker in MESA_LLVM_MARKERS)
    except OSError:  # not Linux: no Mesa EGL from MuJoCo to clash with
        return False


class TritonAfterMesaBlocker(importlib.abc.MetaPathFinder):
    """Refuses ``import triton`` (and its submodules) once Mesa's LLVM is mapped.

    Sits first on ``sys.meta_path``; for every other module it returns None at once, so it costs
    nothing outside triton imports.

    Example:
        >>> TritonAfterMesaBlocker().find_spec("json", None) is None
        True
    """

    def find_spec(self, fullname, path=None, target=None):  # noqa: D102 - importlib protocol
        if fullname != "triton" and not fullname.startswith("triton."):
            return None
        if "triton" in sys.modules and sys.modules["triton"] is not None:
            return None  # triton loaded before Mesa: that order is safe, let its submodules load
        if not mesa_llvm_is_loaded():
            return None
        raise ModuleNotFoundError(
            f"vlmsafe_wrappers refuses to import {fullname!r}: Mesa's software EGL (MuJoCo's headless renderer) "
            f"already mapped libLLVM into this process, and loading triton's LLVM next to it segfaults. "
            f"torch works without triton on a CPU; to use triton, import it (or torch._dynamo) before the first "
            f"MuJoCo render.", name=fullname)


_BLOCKER = TritonAfterMesaBlocker()


def install_triton_guard() -> TritonAfterMesaBlocker:
    """Put the blocker first on ``sys.meta_path`` (idempotent) and return it.

    Example:
        >>> install_triton_guard() is install_triton_guard() is sys.meta_path[0]
        True
    """
    if sys.meta_path[:1] != [_BLOCKER]:
        if _BLOCKER in sys.meta_path:
            sys.meta_path.remove(_BLOCKER)
        sys.meta_path.insert(0, _BLOCKER)
    return _BLOCKER


def hide_triton_if_mesa_llvm_is_loaded() -> bool:
    """Install the guard; return True when triton is blocked right now (Mesa's LLVM mapped, triton not loaded).

    Kept for the modules that called it before importing torch; the guard itself now decides at
    each ``import triton``.

    Example:
        >>> isinstance(hide_triton_if_mesa_llvm_is_loaded(), bool)
        True
    """
    install_triton_guard()
    if sys.modules.get("triton") is not None:
        return False
    return mesa_llvm_is_loaded()
