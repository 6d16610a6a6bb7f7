"""The one place that knows Dr.Jit's backends apart (STYLE §5: pick the backend once, at the edge).

Choosing, once per process: CUDA when a GPU is usable, else LLVM; ``--backend`` or
``LFSIM_BACKEND`` override (:func:`select`, :func:`current`, :func:`array_module`,
:func:`mitsuba_variant`).

Dispatching on an input, for library code: :func:`module_of` (the array namespace an array lives
in, so a function builds its other types from its inputs, as Dr.Jit's own ``dda.py`` does),
:func:`backend_of`, :func:`mitsuba_variant_of` and :func:`texture_filtering` (the one question
whose answer differs between LLVM and CUDA: the brick atlas layout). No other module names a
backend or imports ``drjit.llvm`` / ``drjit.cuda``.
"""

from __future__ import annotations

import glob
import os
import re
import sys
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
    return _variant(select(name) if name else current())


# -- dispatch on an input (no process-wide state) ------------------------------------------------
def module_of(value) -> ModuleType:
    """The Dr.Jit array namespace (``drjit.llvm``, ``drjit.cuda``, ``drjit.llvm.ad``, ...) that the
    array ``value`` (or array type) belongs to: its ``Float``, ``Array3f``, ``UInt32`` ... are
    the types to build companions of ``value`` with."""
    import drjit as dr

    t = value if isinstance(value, type) else type(value)
    if not dr.is_array_v(t):
        raise TypeError(f"{t.__name__} is not a Dr.Jit array type")
    return sys.modules[t.__module__]


def backend_of(value) -> str:
    """``'llvm'`` or ``'cuda'``: the backend of a Dr.Jit array, array type or array namespace."""
    import drjit as dr

    if isinstance(value, ModuleType):
        value = value.Float
    name = {dr.JitBackend.LLVM: "llvm", dr.JitBackend.CUDA: "cuda"}.get(dr.backend_v(value))
    if name is None:
        raise TypeError(f"{value!r} is not an array of Dr.Jit's LLVM or CUDA backend")
    return name


def mitsuba_variant_of(value) -> str:
    """The Mitsuba variant (``llvm_ad_rgb`` / ``cuda_ad_rgb``) on the backend of ``value``."""
    return _variant(backend_of(value))


def texture_filtering(value) -> bool:
    """Whether Dr.Jit textures filter in hardware on the backend of ``value`` (CUDA's texture
    units); on LLVM a texture lookup is software gathers, no faster than an array's
    (DRJIT_NOTES.md, "Textures")."""
    return backend_of(value) == "cuda"


def _variant(backend: str) -> str:
    return f"{backend}_ad_rgb"
