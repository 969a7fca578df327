# @package _global_
# RIG study (docs/REPRODUCTION.md "RIG study"): tune the RIG parameters the paper does not
# give with an Optuna study (the `tune` extra: pip install -e '.[tune]'; docs/RUNNING.md
# "Tuning"). Scenario 2, 27 samples, r_near = 10 km; each trial is one cell of `runs` runs
# (seed 0, so every trial sees the same beacons and noises) and its value is log10 of the
# cell's final-window average objective (pipeline/tune.py). The study lives in
# <out>/optuna.db and resumes: the same command again runs only the trials still missing.
#   aoa-run -m experiment=rig_optuna
defaults:
  - override /scenario: s2
  - override /planner: rig
  - override /hydra/sweeper: optuna_study

experiment: rig_optuna
out: results/${experiment}
runs: 10
planner:
  n_samples: 27
  r_near: 10.0

hydra:
  sweeper:
    study_name: rig_optuna
    sampler: tpe
    seed: 0
    n_startup_trials: 6
    direction: minimize
    n_trials: 12
    params:
      planner.step: interval(0.5, 4.0)
      planner.budget: interval(1.0, 8.0)
      planner.around_vehicle: interval(1.0, 8.0)
      planner.replan_every: int(interval(5, 100))
      planner.prune_radius: interval(0.1, 2.0)
