# aoa-run's primary config. The schemas (types, defaults) are derived from the science's
# parameter classes by pipeline/schema.py and registered in Hydra's ConfigStore: `aoa_schema`,
# and one option per registered planner (`planner=lsla|rig|straight|loiter|<plugin>`) and
# estimator (`estimator=ukf|...`), so those groups need no YAML. Every value is validated by
# pipeline.schema.resolve before a run.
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

# `out` (default results/single) is a single run's cell directory, or a sweep's root (cells in
# <out>/<override_dirname>, e.g. results/table2_3/planner.l=1,planner.m=3); experiment files
# set it to results/<experiment>. `runs`, `seed`, `out`: pipeline/schema.py JobParams.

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
