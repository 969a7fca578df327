# aoa-run's primary config. Schemas (types, enums, defaults) are the dataclasses of
# pipeline/config.py, registered in Hydra's ConfigStore as `aoa_schema` and
# `schema/planner/<name>`; every value is validated by pipeline.config.resolve before a run.
#
#   aoa-run scenario=s2 planner=rig runs=20 out=results/try
#   aoa-run -m experiment=table2_3 out=results/table2_3
defaults:
  - aoa_schema
  - scenario: s1
  - planner: lsla
  - estimator: ukf
  - runner: local
  - _self_
  # after _self_ so that an experiment file overrides the values above
  - experiment: null
  - override hydra/job_logging: none
  - override hydra/hydra_logging: none

runs: 100
seed: 0
# the output directory: a single run's cell directory, or a sweep's root (cells in
# <out>/<override_dirname>, e.g. results/table2_3/planner.l=1,planner.m=3); experiment
# files set it to results/<experiment>
out: results/single
experiment: null

hydra:
  run:
    dir: ${out}
  sweep:
    dir: ${out}
    subdir: ${hydra:job.override_dirname}
  job:
    chdir: false
    config:
      override_dirname:
        # keys that do not change the results stay out of the cell directory's name
        exclude_keys:
          - runs
          - out
          - experiment
          - runner
          - runner.kind
          - runner.workers
          - runner.address
          - runner.batch_size
          - runner.progress
          - runner.log_every_s
