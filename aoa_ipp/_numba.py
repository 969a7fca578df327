"""The one decorator of every compiled function in the project (numba), and whether numba is there.

``njit`` is ``numba.njit(cache=True, fastmath=False, nogil=True)``: machine code cached
next to each module (compiled once per machine), IEEE arithmetic exactly as written (no
``fastmath`` reassociation, so compiled and numpy paths can agree bit for bit), and the GIL
released while it runs. Without numba, ``njit`` returns the function unchanged and
``HAVE_NUMBA`` is False; callers with a numpy path use it then.
"""
from __future__ import annotations

#: The options of :data:`njit`.
NJIT_OPTIONS = {"cache": True, "fastmath": False, "nogil": True}

try:  # numba is a runtime dependency; the numpy paths remain if it is unavailable
    import numba

    njit = numba.njit(**NJIT_OPTIONS)
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only without numba installed
    HAVE_NUMBA = False

    def njit(f):
        return f

__all__ = ["HAVE_NUMBA", "NJIT_OPTIONS", "njit"]
