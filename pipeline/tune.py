"""``aoa-run`` with Hydra's optuna sweeper (``hydra/sweeper=optuna``; the ``tune`` extra).

    aoa-run -m experiment=rig_optuna          # conf/experiment/rig_optuna.yaml; resumes

The sweeper asks its study for a trial, ``aoa-run`` runs that trial's cell as any other cell
(in ``<hydra.sweep.dir>/<override_dirname>``) and hands back :func:`trial_value`: log10 of the
cell's final-window average objective (``avg_objective`` of its ``metrics.json``, which the
task writes with :func:`analysis.cli.analyze_cell`). Three things differ from the basic
sweeper:

- the precheck cannot list the cells (the study chooses them), so it checks every value at
  the edge of each searched range one parameter at a time (:func:`edge_cells`);
- a re-run resumes the study in its storage (``sqlite:///<sweep dir>/optuna.db`` in the
  experiment files) and asks only for the trials still missing: ``hydra.sweeper.n_trials``
  is lowered by the completed trials already stored (:func:`remaining_trials`), where the
  sweeper itself would run ``n_trials`` more every time; a seeded sampler is reseeded with
  ``seed + completed trials`` (:func:`resume_overrides`), or it would draw the same startup
  points as the first session and ask again for trials already done. A trial that was
  interrupted stays
  ``RUNNING`` in the study and does not count; its cell resumes if a later trial asks for the
  same parameters;
- ``hydra.sweeper.custom_search_space`` (code named by a config) is refused, and the one
  nested ``_target_`` allowed is ``hydra.sweeper.sampler._target_`` naming an
  ``optuna.samplers`` class.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: ``hydra.sweeper._target_`` of the optuna sweeper plugin.
OPTUNA_SWEEPER = "hydra_plugins.hydra_optuna_sweeper.optuna_sweeper.OptunaSweeper"
#: The metrics.json key a trial's value is log10 of.
TRIAL_METRIC = "avg_objective"
#: Samplers a config may name as ``hydra.sweeper.sampler._target_``.
SAMPLER_PREFIX = "optuna.samplers."


@dataclass(frozen=True)
class Study:
    """Where the optuna study of a sweep lives: ``storage`` URL, ``name``, ``n_trials`` asked,
    and the sampler's ``seed`` (None: unseeded)."""

    storage: str
    name: str
    n_trials: int
    seed: int | None = None


def is_optuna(hydra_node) -> bool:
    """Whether the composed ``hydra`` node selects the optuna sweeper."""
    sweeper = hydra_node.get("sweeper") if hydra_node is not None else None
    return sweeper is not None and str(sweeper.get("_target_", "")) == OPTUNA_SWEEPER


def allowed_target(key: str, value: Any) -> bool:
    """Whether a nested ``_target_`` of the ``hydra`` node is the optuna sampler's."""
    return key == "hydra.sweeper.sampler._target_" and str(value).startswith(SAMPLER_PREFIX)


def study_of(hydra_node) -> Study:
    """The :class:`Study` of an optuna sweep; ValueError (naming the key) when the config
    would not give a resumable study or names code."""
    from pipeline.schema import ConfigError

    sw = hydra_node.sweeper
    if sw.get("custom_search_space") is not None:
        raise ConfigError("hydra.sweeper.custom_search_space", "is not allowed (configs never "
                          "name code to call)")
    if not sw.get("storage") or not sw.get("study_name"):
        raise ConfigError("hydra.sweeper.storage" if not sw.get("storage") else
                          "hydra.sweeper.study_name", "must be set, so that a re-run resumes "
                          "the study (e.g. storage: sqlite:///${hydra.sweep.dir}/optuna.db)")
    seed = (sw.get("sampler") or {}).get("seed")
    return Study(str(sw.storage), str(sw.study_name), int(sw.n_trials),
                 None if seed is None else int(seed))


def edge_cells(swept) -> list[list[str]]:
    """The cells the precheck checks for an optuna sweep: every searched parameter at each of
    its edge values (``interval(a, b)``: a and b; ``choice``/``range``: every value), the
    others at their first; fixed parameters as given. ``swept``: parsed Hydra overrides, the
    sweeper's params then the command line's (a later one of the same key replaces it, as
    in the sweeper)."""
    from hydra.core.override_parser.types import IntervalSweep

    by_key: dict[str, list[str]] = {}  # a later override of the same key replaces it
    for o in swept:
        key = o.get_key_element()
        if not o.is_sweep_override():
            by_key[key] = [o.get_value_element_as_str()]
        elif isinstance(o.value(), IntervalSweep):
            by_key[key] = [repr(o.value().start), repr(o.value().end)]
        else:
            by_key[key] = list(o.sweep_string_iterator())
    values = list(by_key.items())
    first = [f"{k}={vs[0]}" for k, vs in values]
    cells = [first]
    for i, (k, vs) in enumerate(values):
        for v in vs[1:]:
            cells.append(first[:i] + [f"{k}={v}"] + first[i + 1:])
    return cells


def sqlite_path(storage: str) -> Path | None:
    """The database file of a ``sqlite:///PATH`` storage URL (None for other storages)."""
    prefix = "sqlite:///"
    return Path(storage[len(prefix):]) if storage.startswith(prefix) else None


def completed_trials(study: Study) -> int:
    """Completed trials already stored for ``study`` (0 when neither database nor study exists)."""
    import optuna

    db = sqlite_path(study.storage)
    if db is not None and not db.exists():
        return 0
    try:
        loaded = optuna.load_study(study_name=study.name, storage=study.storage)
    except KeyError:  # optuna: no study of that name in the storage
        return 0
    return sum(1 for t in loaded.trials if t.state == optuna.trial.TrialState.COMPLETE)


def remaining_trials(study: Study) -> int:
    """Trials still to run: ``n_trials`` minus the completed ones, >= 0. Creates the sqlite
    file's directory (the sweeper opens the storage before Hydra creates the sweep directory)."""
    db = sqlite_path(study.storage)
    if db is not None:
        db.parent.mkdir(parents=True, exist_ok=True)
    return max(0, study.n_trials - completed_trials(study))


def resume_overrides(study: Study) -> list[str]:
    """The ``hydra.sweeper`` overrides that resume ``study``: ``n_trials`` still to run
    (:func:`remaining_trials`) and, for a seeded sampler, ``sampler.seed`` advanced by the
    completed trials (deterministic for a given history)."""
    todo = remaining_trials(study)
    out = [f"hydra.sweeper.n_trials={todo}"]
    if study.seed is not None:
        out.append(f"hydra.sweeper.sampler.seed={study.seed + study.n_trials - todo}")
    return out


def trial_value(cell_dir) -> float:
    """Analyse the trial's cell (writes its ``metrics.json``, no figures) and return
    ``log10(metrics["avg_objective"])``; ValueError when the cell has no finite value (the
    trial then fails in the study)."""
    from analysis.cli import analyze_cell

    metrics, _ = analyze_cell(cell_dir, figures=False)
    value = metrics.get(TRIAL_METRIC)
    if value is None or not value > 0:
        reason = (metrics.get("missing") or {}).get(TRIAL_METRIC, "not positive")
        raise ValueError(f"{cell_dir}: no {TRIAL_METRIC} for the study ({reason})")
    return math.log10(value)
