"""The Hydra sweeper that runs an Optuna study over ``aoa-run``'s cells (``hydra/sweeper=
optuna_study``). Hydra instantiates plugins from the ``hydra_plugins`` namespace only; the
work is :func:`pipeline.tune.run_study`. Nothing here imports optuna until a sweep starts
(Hydra imports every plugin module on each start)."""
from __future__ import annotations

from typing import Any, Dict, List, Optional

from hydra.plugins.sweeper import Sweeper


class StudySweeper(Sweeper):
    """Asks the study for a trial, launches its cell, tells the study its value."""

    def __init__(self, params: Optional[Dict[str, str]] = None, **study: Any) -> None:
        super().__init__()
        self.params = dict(params or {})
        self.study = study
        self.config = self.launcher = self.hydra_context = None

    def setup(self, *, hydra_context, task_function, config) -> None:
        from hydra.core.plugins import Plugins

        self.hydra_context, self.config = hydra_context, config
        self.launcher = Plugins.instance().instantiate_launcher(
            hydra_context=hydra_context, task_function=task_function, config=config)

    def sweep(self, arguments: List[str]) -> Any:
        from hydra.core.override_parser.overrides_parser import OverridesParser

        from pipeline.tune import Study, run_study, storage_url, study_params

        sweep_dir = str(self.config.hydra.sweep.dir)
        study = Study(storage_url(sweep_dir), study_params(self.study))
        lines = [f"{k}={v}" for k, v in self.params.items()] + list(arguments)
        swept = OverridesParser.create(config_loader=self.hydra_context.config_loader) \
            .parse_overrides(lines)

        def launch(overrides: list, job: int):
            (ret,) = self.launcher.launch([tuple(overrides)], initial_job_idx=job)
            return ret

        run_study(study, swept, launch, sweep_dir)
