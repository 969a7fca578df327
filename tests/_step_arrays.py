"""Hand-built run arrays completed from the field declaration, so that a test that writes
arrays of its own keeps working when a per-step field is added to
:data:`aoa_ipp.trajectory.STEP_FIELDS`."""
from __future__ import annotations

import numpy as np

from aoa_ipp.trajectory import STEP_FIELDS, dimension_sizes


def with_every_field(row: dict, seed: int = 0, fields=STEP_FIELDS) -> dict:
    """``row`` (one run's arrays, as :meth:`Trajectory.run` gives them) with a random array
    of the declared shape and dtype added for every declared field it lacks (normal floats,
    integers in [0, 10), fair bools); the sizes of K+1, B, P are read off ``row``."""
    sizes = dimension_sizes(fields, {name: np.shape(value) for name, value in row.items()})
    rng = np.random.default_rng(seed)
    for f in fields:
        if f.scope == "index" or f.name in row:
            continue
        shape, kind = f.shape(sizes), np.dtype(f.dtype).kind
        if kind == "b":
            row[f.name] = rng.random(shape) < 0.5
        elif kind in "iu":
            row[f.name] = rng.integers(0, 10, shape).astype(f.dtype)
        else:
            row[f.name] = rng.normal(size=shape).astype(f.dtype)
    return row
