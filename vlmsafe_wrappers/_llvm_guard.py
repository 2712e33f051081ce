"""Keep triton from loading into a process where Mesa's software EGL already mapped its LLVM.

MuJoCo renders headless through EGL; on machines without a GPU that is Mesa's llvmpipe, which maps
``libLLVM``. triton (pulled in by torch, torchvision and so open_clip) links its own LLVM, and
loading it after Mesa's segfaults the process. Nothing here compiles triton kernels, so where
Mesa's LLVM is already mapped and triton is not yet loaded, ``import triton`` is made to fail
cleanly instead: torch then treats triton as absent, which is what it is on a CPU anyway.
"""

from __future__ import annotations

import sys


def hide_triton_if_mesa_llvm_is_loaded() -> bool:
    """Return True when triton was hidden (Mesa's libLLVM mapped, triton not imported yet).

    Example:
        >>> isinstance(hide_triton_if_mesa_llvm_is_loaded(), bool)
        True
    """
    if "triton" in sys.modules:
        return False
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as maps:
            mesa_llvm = any("libLLVM" in line for line in maps)
    except OSError:  # not Linux: no Mesa EGL from MuJoCo to clash with
        return False
    if mesa_llvm:
        sys.modules["triton"] = None  # type: ignore[assignment]  # makes `import triton` raise ImportError
    return mesa_llvm
