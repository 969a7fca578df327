"""The decorators of every compiled function in the project (numba), and whether numba is there.

``njit`` is ``numba.njit(cache=True, fastmath=False, nogil=True)``: machine code cached
next to each module (compiled once per machine), IEEE arithmetic exactly as written (no
``fastmath`` reassociation, so compiled and numpy paths can agree bit for bit), and the GIL
released while it runs. ``njit_vector`` adds numpy's error model: a float division by zero
gives inf or NaN as IEEE says instead of raising ``ZeroDivisionError``, so a loop that
divides has no branch and LLVM vectorizes it across nodes; the look-ahead engine, whose
loops run over blocks of tree nodes, uses it. ``njit_inline`` is ``njit`` inlined into every
caller at numba's level (``inline="always"``), for a small function called in such a loop,
which it must not leave as a call; it then takes its caller's error model. Without numba,
all three return the function unchanged and ``HAVE_NUMBA`` is False; callers with a numpy
path use it then.

Numba checks each cached function against its own module's source only, not against the
compiled functions it calls from other modules; so on import this module discards the cache
files of every compiled module of the project when any of their sources has changed
(:func:`invalidate_stale_caches`). The next calls compile again, once.

Numba compiles a function once per combination of its arguments' types, and a read-only
array is another type than a writeable one, a constant another type than a variable: the
engine compiled for each would cost tens of seconds more on a fresh machine for nothing. So
the Python callers of compiled functions pass their arrays through :func:`kernel_array`
(C-contiguous and writeable), and compiled callers pass a constant argument as the type a
Python call gives (``np.int64(1)``, ``np.bool_(True)``), never as a literal.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

#: The options of :data:`njit`.
NJIT_OPTIONS = {"cache": True, "fastmath": False, "nogil": True}
#: The options of :data:`njit_vector`.
NJIT_VECTOR_OPTIONS = {**NJIT_OPTIONS, "error_model": "numpy"}

try:  # numba is a runtime dependency; the numpy paths remain if it is unavailable
    import numba

    njit = numba.njit(**NJIT_OPTIONS)
    njit_vector = numba.njit(**NJIT_VECTOR_OPTIONS)
    njit_inline = numba.njit(inline="always", **NJIT_OPTIONS)
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only without numba installed
    HAVE_NUMBA = False

    def njit(f):
        return f

    njit_vector = njit
    njit_inline = njit


#: the project's packages whose modules may hold compiled functions (beside this one's)
PACKAGES = ("aoa_ipp", "pipeline", "analysis")
#: where the digest of the compiled modules' sources is kept, beside numba's cache files
MARKER = Path(__file__).resolve().parent / "__pycache__" / "numba-sources.sha256"


def compiled_sources(root: Path | None = None) -> list[Path]:
    """The project's modules that compile functions (they import this module), sorted."""
    root = Path(__file__).resolve().parents[1] if root is None else root
    found = []
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            try:
                if "_numba import" in path.read_text(encoding="utf-8"):
                    found.append(path)
            except (OSError, UnicodeDecodeError):
                continue
    return found


def invalidate_stale_caches(sources: list[Path], marker: Path) -> bool:
    """Remove numba's cache files of ``sources`` (``__pycache__/<module>.*.nbi`` and
    ``.nbc`` beside each) unless ``marker`` holds the digest of exactly these sources, then
    record it; True if it removed them. Numba checks a cached function against its own
    module's file only, not against the compiled functions it calls from other modules: after
    a change to the engine, a planner's cached search would go on running the old engine.
    Any change to one of the sources therefore discards the caches of all. Best effort: a
    directory that cannot be written is left as it is."""
    digest = hashlib.sha256()
    for path in sources:
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    want = digest.hexdigest()
    try:
        if marker.read_text(encoding="ascii").strip() == want:
            return False
    except OSError:
        pass
    try:
        for path in sources:
            for cached in (path.parent / "__pycache__").glob(f"{path.stem}.*.nb[ic]"):
                cached.unlink(missing_ok=True)
        marker.parent.mkdir(parents=True, exist_ok=True)
        part = marker.with_name(f"{marker.name}.{os.getpid()}.part")
        part.write_text(want + "\n", encoding="ascii")
        os.replace(part, marker)
    except OSError:
        pass
    return True


def kernel_array(a, dtype=None) -> np.ndarray:
    """``a`` as a compiled function takes it: a C-contiguous, writeable array (of ``dtype``),
    ``a`` itself when it is one already, else a copy (np.broadcast_to's read-only view, say,
    which is C-contiguous when it holds one element), so that each function is compiled for
    one type of array whatever its callers pass (module docstring)."""
    if (type(a) is np.ndarray and (dtype is None or a.dtype == dtype) and a.flags.c_contiguous
            and a.flags.writeable):
        return a  # the common case, without np.require's checks of its arguments
    return np.require(a, dtype=dtype, requirements=("C", "W"))


if HAVE_NUMBA:
    invalidate_stale_caches(compiled_sources(), MARKER)

__all__ = ["HAVE_NUMBA", "MARKER", "NJIT_OPTIONS", "NJIT_VECTOR_OPTIONS", "PACKAGES", "compiled_sources",
           "invalidate_stale_caches", "kernel_array", "njit", "njit_inline", "njit_vector"]
