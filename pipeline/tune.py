"""``aoa-run`` driving an Optuna study (``hydra/sweeper=optuna_study``; the ``tune`` extra).

    aoa-run -m experiment=rig_optuna          # conf/experiment/rig_optuna.yaml; resumes

The sweeper (:class:`hydra_plugins.aoa_ipp_sweeper.study_sweeper.StudySweeper`, a Hydra
plugin that hands every step to :func:`run_study`) asks the study for a trial, ``aoa-run``
runs that trial's cell as any other cell (in ``<hydra.sweep.dir>/<override_dirname>``, through
the launcher, so with the real runner) and tells the study :func:`trial_value`: log10 of the
cell's final-window average objective (``avg_objective`` of its ``metrics.json``, which the
task writes with :func:`analysis.cli.analyze_cell`). The study's settings
(``hydra.sweeper.*``) are declared once, in :class:`StudyParams`; the searched parameters are
``hydra.sweeper.params`` in Hydra's sweep syntax (:func:`search_space`). What differs from the
basic sweeper:

- the precheck cannot list the cells (the study chooses them), so it checks every value at
  the edge of each searched range one parameter at a time (:func:`edge_cells`);
- the study lives in SQLite, ``<hydra.sweep.dir>/optuna.db`` (:func:`storage_url`), and a
  re-run resumes it: it runs only the trials still missing to ``n_trials``
  (:func:`remaining_trials`), and a seeded sampler is seeded with ``seed + completed
  trials``, or it would draw the first session's start-up points again. A trial that was
  interrupted stays ``RUNNING`` in the study and does not count; its cell resumes if a later
  trial asks for the same parameters. A trial whose cell has no value is stored as ``FAIL``
  and stops the sweep (the same command goes on from there);
- configs never name code: the sampler is chosen by name (:data:`SAMPLERS`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, Optional

from aoa_ipp.schema import ParamError, Params, param, rules

#: ``hydra.sweeper._target_`` of the study sweeper (Hydra plugins live in ``hydra_plugins``).
SWEEPER_TARGET = "hydra_plugins.aoa_ipp_sweeper.study_sweeper.StudySweeper"
#: The option of the Hydra group ``hydra/sweeper`` that selects it.
SWEEPER_OPTION = "optuna_study"
#: The metrics.json key a trial's value is log10 of.
TRIAL_METRIC = "avg_objective"
#: The study's file in the sweep directory.
STUDY_FILE = "optuna.db"
#: The best trial, written to the sweep directory after each session.
RESULTS_FILE = "optimization_results.yaml"
#: Samplers by name (``optuna.samplers`` classes).
SAMPLERS = {"tpe": "TPESampler", "random": "RandomSampler"}


@dataclass(frozen=True)
class StudyParams(Params):
    """The settings of an Optuna study over the cells of a sweep (``hydra.sweeper.*``)."""

    study_name: str = param("study", doc="the study's name in its storage")
    direction: str = param("minimize", rules.one_of("minimize", "maximize"),
                           doc="minimize or maximize the trial value (log10 avg_objective)")
    n_trials: int = param(10, rules.at_least(1), unit="trials",
                          doc="completed trials the study should hold; a re-run runs only "
                          "the missing ones")
    sampler: str = param("tpe", rules.one_of(*SAMPLERS),
                         doc="tpe (Optuna's TPESampler) or random (RandomSampler)")
    seed: int | None = param(None, rules.optional(rules.at_least(0)),
                             doc="the sampler's seed (a resumed session adds the completed "
                             "trials); null = unseeded")
    n_startup_trials: int = param(10, rules.at_least(0), unit="trials",
                                  doc="tpe: random trials before the model is used")

    def check(self):
        if not self.study_name.strip():
            raise ParamError("study_name", "must be a non-empty name")


@dataclass(frozen=True)
class Study:
    """The optuna study of a sweep: its ``storage`` URL and its :class:`StudyParams`."""

    storage: str
    params: StudyParams

    @property
    def name(self) -> str:
        return self.params.study_name

    @property
    def n_trials(self) -> int:
        return self.params.n_trials


def sweeper_schema():
    """The structured config of ``hydra/sweeper=optuna_study``: the plugin's ``_target_``,
    the fields of :class:`StudyParams` and ``params`` (searched key -> Hydra sweep string).
    Registered by :func:`pipeline.schema.register_configs`."""
    import dataclasses

    from pipeline.schema import _derived_fields

    fields = [("_target_", str, dataclasses.field(default=SWEEPER_TARGET))]
    fields += _derived_fields(StudyParams)
    fields.append(("params", Optional[Dict[str, str]], dataclasses.field(default=None)))
    return dataclasses.make_dataclass("StudySweeperConfig", fields)


def is_optuna(hydra_node) -> bool:
    """Whether the composed ``hydra`` node selects the study sweeper."""
    sweeper = hydra_node.get("sweeper") if hydra_node is not None else None
    return sweeper is not None and str(sweeper.get("_target_", "")) == SWEEPER_TARGET


def storage_url(sweep_dir) -> str:
    """The SQLite storage of the study of the sweep in ``sweep_dir``."""
    return f"sqlite:///{Path(sweep_dir) / STUDY_FILE}"


def study_params(sweeper) -> StudyParams:
    """The :class:`StudyParams` of a ``hydra.sweeper`` node (or mapping); ConfigError naming
    the full key."""
    from omegaconf import DictConfig, OmegaConf

    from pipeline.schema import ConfigError

    values = OmegaConf.to_container(sweeper, resolve=True) if isinstance(sweeper, DictConfig) \
        else dict(sweeper)
    values = {k: v for k, v in values.items() if k not in ("_target_", "params")}
    try:
        return StudyParams.from_dict(values)
    except ParamError as err:
        raise ConfigError(f"hydra.sweeper.{err.key}", err.rule) from None


def study_of(hydra_node) -> Study:
    """The :class:`Study` of a sweep whose ``hydra`` node selects the study sweeper."""
    return Study(storage_url(hydra_node.sweep.dir), study_params(hydra_node.sweeper))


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


@dataclass(frozen=True)
class Dimension:
    """One searched parameter: its optuna ``distribution`` and, for a categorical one, the
    override string of each choice (``strings``, in the distribution's order)."""

    distribution: Any
    strings: tuple[str, ...] = ()

    def override(self, key: str, value) -> str:
        """The override ``key=value`` for a value the study suggested."""
        if self.strings:
            choices = self.distribution.choices
            i = next(i for i, c in enumerate(choices) if type(c) is type(value) and c == value)
            return f"{key}={self.strings[i]}"
        return f"{key}={int(value)}" if isinstance(value, int) else f"{key}={value!r}"


def search_space(swept) -> tuple[dict[str, Dimension], dict[str, str]]:
    """The searched parameters (key -> :class:`Dimension`) and the fixed overrides (key ->
    ``key=value``) of ``swept`` (parsed Hydra overrides, later ones replacing earlier ones of
    the same key): ``interval(a, b)`` is uniform over [a, b] (integer when both ends are
    integers, e.g. ``int(interval(5, 100))``; log-uniform when tagged ``log``:
    ``tag(log, interval(1, 100))``); an integer ``range(a, b, s)`` is its values
    a, a+s, ... < b; ``choice(...)`` and any other range are categorical."""
    from hydra.core.override_parser.types import IntervalSweep, RangeSweep, Transformer
    from optuna.distributions import (CategoricalDistribution, FloatDistribution,
                                      IntDistribution)

    from pipeline.schema import ConfigError

    searched: dict[str, Dimension] = {}
    fixed: dict[str, str] = {}
    for o in swept:
        key = o.get_key_element()
        searched.pop(key, None)
        fixed.pop(key, None)
        if not o.is_sweep_override():
            fixed[key] = f"{key}={o.get_value_element_as_str()}"
            continue
        value = o.value()
        try:
            if isinstance(value, IntervalSweep):
                log = "log" in value.tags
                if isinstance(value.start, int) and isinstance(value.end, int):
                    dist = IntDistribution(value.start, value.end, log=log)
                else:
                    dist = FloatDistribution(float(value.start), float(value.end), log=log)
                searched[key] = Dimension(dist)
                continue
            strings = tuple(o.sweep_string_iterator())
            if not strings:
                raise ValueError("has no values")
            if isinstance(value, RangeSweep) and not value.shuffle and all(
                    isinstance(v, int) for v in (value.start, value.stop, value.step)) \
                    and value.step > 0:
                searched[key] = Dimension(IntDistribution(int(strings[0]), int(strings[-1]),
                                                          step=value.step))
                continue
            choices = tuple(o.sweep_iterator(transformer=Transformer.encode))
            searched[key] = Dimension(CategoricalDistribution(choices), strings)
        except ValueError as exc:  # optuna's word on a range it cannot search
            raise ConfigError(key, f"cannot search {o.input_line!r}: {exc}") from None
    if not searched:
        raise ConfigError("hydra.sweeper.params", "nothing to search (give a range or a "
                          "choice, e.g. planner.step='interval(0.5, 4.0)')")
    return searched, fixed


def _trials(study, state: str) -> list:
    import optuna

    return study.get_trials(deepcopy=False, states=(getattr(optuna.trial.TrialState, state),))


def completed_trials(study: Study) -> int:
    """Completed trials already stored for ``study`` (0 when neither database nor study exists)."""
    import optuna

    db = Path(study.storage.removeprefix("sqlite:///"))
    if not db.exists():
        return 0
    try:
        loaded = optuna.load_study(study_name=study.name, storage=study.storage)
    except KeyError:  # optuna: no study of that name in the storage
        return 0
    return len(_trials(loaded, "COMPLETE"))


def remaining_trials(study: Study) -> int:
    """Trials still to run: ``n_trials`` minus the completed ones, >= 0."""
    return max(0, study.n_trials - completed_trials(study))


def make_sampler(params: StudyParams, done: int):
    """The sampler of a session that starts with ``done`` completed trials: a seeded one is
    seeded with ``seed + done`` (deterministic for a given history)."""
    import optuna

    seed = None if params.seed is None else params.seed + done
    if params.sampler == "tpe":
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=params.n_startup_trials)
    return optuna.samplers.RandomSampler(seed=seed)


#: ``launch(overrides, job_index) -> hydra.core.utils.JobReturn``: run one trial's cell.
Launch = Callable[[list, int], Any]


def run_study(study: Study, swept, launch: Launch, sweep_dir) -> None:
    """Run the trials of ``study`` still missing (see the module's docstring).

    ``swept``: the parsed overrides (``hydra.sweeper.params``, then the command line's);
    every trial's cell gets the fixed ones and the study's values of the searched ones.
    Writes :data:`RESULTS_FILE` (best parameters and value) into ``sweep_dir``."""
    import optuna

    searched, fixed = search_space(swept)
    sweep_dir = Path(sweep_dir)
    sweep_dir.mkdir(parents=True, exist_ok=True)
    done = completed_trials(study)
    todo = max(0, study.n_trials - done)
    print(f"aoa-run: optuna study {study.name!r} ({sweep_dir / STUDY_FILE}): {done} of "
          f"{study.n_trials} trials done, {todo} to run", flush=True)
    loaded = optuna.create_study(study_name=study.name, storage=study.storage,
                                 sampler=make_sampler(study.params, done),
                                 direction=study.params.direction, load_if_exists=True)
    if loaded.direction.name.lower() != study.params.direction:
        raise ValueError(f"hydra.sweeper.direction: the study in {sweep_dir / STUDY_FILE} "
                         f"is to {loaded.direction.name.lower()} (a new study needs a new "
                         "out= or study_name)")
    distributions = {k: d.distribution for k, d in searched.items()}
    job = len(loaded.trials)
    for _ in range(todo):
        trial = loaded.ask(fixed_distributions=distributions)
        overrides = [searched[k].override(k, trial.params[k]) for k in searched]
        overrides += list(fixed.values())
        ret = launch(overrides, job)
        job += 1
        try:
            value = float(ret.return_value)  # raises the task's exception if it failed
        except BaseException:
            loaded.tell(trial, state=optuna.trial.TrialState.FAIL)
            raise
        loaded.tell(trial, value)
    write_results(loaded, sweep_dir)


def write_results(study, sweep_dir) -> None:
    """``<sweep_dir>/optimization_results.yaml``: the best trial's parameters and value."""
    from omegaconf import OmegaConf

    if not _trials(study, "COMPLETE"):
        return
    best = study.best_trial
    OmegaConf.save(OmegaConf.create({"name": "optuna", "best_params": best.params,
                                     "best_value": best.value}),
                   Path(sweep_dir) / RESULTS_FILE)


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
