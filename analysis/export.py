"""``aoa-analyze PATH --export parquet``: the dataset as two tidy Parquet tables.

- ``PATH/steps.parquet``: one row per (cell, run, step). Columns: ``cell`` (its path
  relative to PATH, ``.`` for PATH itself), ``file``, ``run`` (the run index), ``problem``
  (null for a run the analysis stacks, else what :mod:`analysis.load` says of the file),
  then one column per per-step field of :data:`aoa_ipp.trajectory.STEP_FIELDS`
  (:func:`step_columns`: a vector as fixed-width columns such as ``truth_x``, ``cov_00`` ..
  ``cov_22``, ``bearing_0`` ..), then the cell's config keys (``scenario.sigma2``,
  ``planner.l``, ...; a list value as JSON text).
- ``PATH/cells.parquet``: one row per analysed cell: ``cell``, the ``metrics.json`` keys (a
  key of lists of numbers as a list column, other structured values as JSON text) and the config
  keys (a config key that is also a metrics.json key, such as ``runs``, as ``config.runs``).

A damaged, incomplete or failed run file contributes the steps that were recovered from it
(its ``problem`` says why it is not in the analysis), as the analysis names it; an
unreadable, foreign or duplicate file contributes nothing. Cells that cannot be analysed are
left out (``aoa-analyze`` names them).
"""
from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np

from aoa_ipp.trajectory import STEP_FIELDS, StepField
from pipeline.log_reader import LogError, read_run

#: Short column prefixes of fields whose names are plural or long.
COLUMN_PREFIX = {"covariance": "cov", "bearings": "bearing", "beacons": "beacon"}
#: Names of the components of a trailing fixed axis of size 2 (a point) or 3 (a state).
AXIS_NAMES = {2: ("x", "y"), 3: ("x", "y", "phi")}
#: Kinds of :class:`analysis.load.FileProblem` whose recovered steps are exported.
EXPORTED_PROBLEMS = ("damaged", "incomplete", "failed", "length")


def _component_names(f: StepField, shape: tuple) -> list[tuple[str, tuple]]:
    """(column suffix, index into one step's value) for every component of a field.

    A square fixed matrix gets its two indices (``00`` .. ``22``); a trailing fixed axis of
    2 or 3 gets :data:`AXIS_NAMES`; a symbolic axis (beacons, plan points) its index.
    """
    dims = f.dims[1:]
    if len(dims) == 2 and all(isinstance(d, int) for d in dims):
        return [(f"{i}{j}", (i, j)) for i in range(dims[0]) for j in range(dims[1])]
    out = []
    for idx in np.ndindex(*shape):
        parts = []
        for d, i in zip(dims, idx):
            parts.append(AXIS_NAMES[d][i] if isinstance(d, int) and d in AXIS_NAMES else str(i))
        out.append(("_".join(parts), idx))
    return out


def step_columns(f: StepField, shape: tuple) -> list[tuple[str, tuple]]:
    """(column name, index) of each column of field ``f`` whose one-step shape is ``shape``:
    the field's own name for a per-step scalar, else its prefix and component."""
    if f.scalar:
        return [(f.name, ())]
    prefix = COLUMN_PREFIX.get(f.name, f.name)
    return [(f"{prefix}_{suffix}", idx) for suffix, idx in _component_names(f, shape)]


def flat_config(config: dict, prefix: str = "") -> dict:
    """Nested config -> {dotted key: scalar}; a list (or tuple) becomes its JSON text."""
    out = {}
    for key, value in (config or {}).items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flat_config(value, name + "."))
        elif isinstance(value, (list, tuple)):
            out[name] = json.dumps(value)
        else:
            out[name] = value
    return out


def run_columns(arrays: dict, t, run_index, files, problems, cell: str) -> dict:
    """Columns of the step rows of stacked runs: arrays name -> (N, K+1, ...), t (K+1,),
    run_index / files / problems (N,) -> {column: (N (K+1),) array}, run-major."""
    n, K1 = len(run_index), len(t)
    cols = {"cell": np.full(n * K1, cell, dtype=object),
            "file": np.repeat(np.asarray(files, dtype=object), K1),
            "run": np.repeat(np.asarray(run_index, dtype=np.int64), K1),
            "problem": np.repeat(np.asarray(problems, dtype=object), K1)}
    for f in STEP_FIELDS:
        if f.scope == "index":
            cols[f.name] = np.tile(np.arange(K1, dtype=np.uint32), n)
        elif f.scope == "batch":
            cols[f.name] = np.tile(np.asarray(t), n)
        elif f.name in arrays:
            a = np.asarray(arrays[f.name])
            for name, idx in step_columns(f, a.shape[2:]):
                cols[name] = a[(slice(None), slice(None)) + idx].reshape(n * K1)
    return cols


def cell_step_table(cell, rel: str):
    """A pyarrow table of the step rows of one loaded :class:`analysis.load.Cell`: its
    stacked runs, then the recovered steps of its damaged / incomplete / failed files;
    and [(file name, steps recovered)] of those files."""
    import pyarrow as pa

    from pipeline.log_format import run_file_name

    files = [run_file_name(int(i)) for i in cell.run_index]
    parts = [run_columns(cell.arrays, cell.t, cell.run_index, files, [None] * len(files), rel)]
    recovered = []
    for p in cell.problems:
        if p.kind not in EXPORTED_PROBLEMS:
            continue
        try:
            log = read_run(cell.path / p.file)
        except LogError:
            continue
        if log.n_steps == 0:
            continue
        arrays = {k: np.asarray(v)[None] for k, v in log.arrays.items()}
        parts.append(run_columns(arrays, log.arrays["t"], [log.run_index], [p.file], [str(p)], rel))
        recovered.append((p.file, int(log.n_steps)))
    config = flat_config(cell.config)
    tables = []
    for cols in parts:
        n = len(cols["run"])
        for key, value in config.items():
            cols.setdefault(key, np.full(n, value, dtype=object))
        tables.append(pa.table({k: pa.array(list(v) if v.dtype == object else v)
                                for k, v in cols.items()}))
    return pa.concat_tables(tables, promote_options="permissive"), recovered


def _numbers(value) -> bool:
    return isinstance(value, (list, tuple)) and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)


def cells_columns(rows: list[dict]) -> dict[str, list]:
    """The columns of cells.parquet from its rows (keys missing in a row are null): a key
    whose every value is a list of numbers is a list column, a key with any other
    structured value is JSON text."""
    cols = {}
    for key in dict.fromkeys(k for row in rows for k in row):
        values = [row.get(key) for row in rows]
        structured = [v for v in values if isinstance(v, (dict, list, tuple))]
        if structured and all(_numbers(v) for v in structured):
            values = [None if v is None else [float(x) for x in v] for v in values]
        elif structured:
            values = [None if v is None else json.dumps(v) for v in values]
        cols[key] = values
    return cols


def cell_row(rel: str, metrics: dict, config: dict) -> dict:
    """One row of cells.parquet: ``cell``, the metrics.json keys, the config keys."""
    row = {"cell": rel, **metrics}
    for key, value in flat_config(config).items():
        row[f"config.{key}" if key in row else key] = value
    return row


class ParquetExport:
    """Collects the cells of one ``aoa-analyze`` call and writes ``steps.parquet`` and
    ``cells.parquet`` in ``root``. Each cell's steps go to a part file as it is analysed
    (memory holds one cell), merged at :meth:`close` under the union of the cells' columns
    (a column a cell lacks, e.g. a fourth beacon, is null there)."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.tmp = Path(tempfile.mkdtemp(prefix=".export-", dir=self.root))
        self.parts: list[Path] = []
        self.rows: list[dict] = []

    def add(self, rel: str, cell, metrics: dict) -> list[tuple[str, int]]:
        """Export one analysed cell; returns [(file, steps recovered)] of the run files
        that are not in the analysis but contribute their recovered steps."""
        import pyarrow.parquet as pq

        part = self.tmp / f"part{len(self.parts):05d}.parquet"
        table, recovered = cell_step_table(cell, rel)
        pq.write_table(table, part)
        self.parts.append(part)
        self.rows.append(cell_row(rel, metrics, cell.config))
        return recovered

    def close(self) -> list[Path]:
        """Write both files (atomically: through a temporary name); return their paths."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        try:
            if not self.parts:
                return []
            steps, cells = self.root / "steps.parquet", self.root / "cells.parquet"
            schemas = [pq.read_schema(p) for p in self.parts]
            schema = pa.unify_schemas(schemas, promote_options="permissive")
            tmp_steps = self.tmp / "steps.parquet"
            with pq.ParquetWriter(tmp_steps, schema) as writer:
                for part in self.parts:
                    t = pq.read_table(part)
                    for name in schema.names:
                        if name not in t.column_names:
                            t = t.append_column(name, pa.nulls(len(t), schema.field(name).type))
                    writer.write_table(t.select(schema.names).cast(schema))
            tmp_cells = self.tmp / "cells.parquet"
            pq.write_table(pa.table(cells_columns(self.rows)), tmp_cells)
            tmp_steps.replace(steps)
            tmp_cells.replace(cells)
            return [steps, cells]
        finally:
            shutil.rmtree(self.tmp, ignore_errors=True)
