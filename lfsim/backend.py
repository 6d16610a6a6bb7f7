"""The one place that chooses Dr.Jit's backend (STYLE §5: pick the backend once, at the edge).

CUDA when a GPU is usable, else LLVM; ``--backend`` or ``LFSIM_BACKEND`` override. Library code takes
array types from its inputs or from :func:`array_module`, never imports a backend itself.
"""

from __future__ import annotations

import glob
import os
import re
from types import ModuleType

from .errors import LfsimError

_CHOICES = ("auto", "llvm", "cuda")
_chosen: str | None = None


def _find_libllvm() -> str | None:
    """Newest libLLVM >= 16 on the usual library paths (Dr.Jit's LLVM backend needs one)."""
    best = None
    for path in glob.glob("/usr/lib/*/libLLVM*.so*") + glob.glob("/usr/lib/llvm-*/lib/libLLVM*.so*"):
        m = re.search(r"libLLVM-?(\d+)", os.path.basename(path))
        if m and int(m.group(1)) >= 16 and (best is None or int(m.group(1)) > best[0]):
            best = (int(m.group(1)), path)
    return best[1] if best else None


def _configure_llvm_path() -> None:
    if "DRJIT_LIBLLVM_PATH" not in os.environ:
        lib = _find_libllvm()
        if lib:
            os.environ["DRJIT_LIBLLVM_PATH"] = lib


def select(name: str | None = None) -> str:
    """Choose the backend (``'llvm'`` or ``'cuda'``) for this process and return it.

    ``name`` is ``'auto'``, ``'llvm'`` or ``'cuda'``; ``None`` reads ``LFSIM_BACKEND`` (default
    ``'auto'``). Raises :class:`LfsimError` with a fix if the chosen backend cannot start.
    """
    global _chosen
    name = (name or os.environ.get("LFSIM_BACKEND") or "auto").lower()
    if name not in _CHOICES:
        raise LfsimError(f"unknown backend {name!r}; use one of {', '.join(_CHOICES)} "
                         "(--backend or LFSIM_BACKEND)")
    _configure_llvm_path()
    import drjit as dr

    if name in ("auto", "cuda") and dr.has_backend(dr.JitBackend.CUDA):
        _chosen = "cuda"
    elif name == "cuda":
        raise LfsimError("the CUDA backend is not available (no usable NVIDIA GPU/driver); "
                         "use --backend llvm")
    elif dr.has_backend(dr.JitBackend.LLVM):
        _chosen = "llvm"
    else:
        raise LfsimError(
            "Dr.Jit's LLVM backend could not start: it needs LLVM >= 16 as a shared library. "
            "Install one (Debian: apt-get install libllvm19) or point DRJIT_LIBLLVM_PATH at "
            "libLLVM.so (current: " + os.environ.get("DRJIT_LIBLLVM_PATH", "unset") + ")")
    if _chosen == "llvm":
        dr.set_thread_count(max(1, len(os.sched_getaffinity(0))))  # the pool sizes from the host
    return _chosen


def current() -> str:
    """The backend chosen so far (choosing the default one if none was)."""
    return _chosen or select()


def array_module(name: str | None = None) -> ModuleType:
    """``drjit.cuda`` or ``drjit.llvm``: the array namespace of the chosen backend."""
    backend = select(name) if name else current()
    import drjit

    return getattr(drjit, backend)


def mitsuba_variant(name: str | None = None) -> str:
    """The Mitsuba variant matching the backend (``cuda_ad_rgb`` or ``llvm_ad_rgb``)."""
    return f"{select(name) if name else current()}_ad_rgb"
