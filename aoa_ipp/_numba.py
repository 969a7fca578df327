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
all three return the function unchanged and ``HAVE_NUMBA`` is False; callers with a numpy path use it then.
"""
from __future__ import annotations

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

__all__ = ["HAVE_NUMBA", "NJIT_OPTIONS", "NJIT_VECTOR_OPTIONS", "njit", "njit_inline", "njit_vector"]
