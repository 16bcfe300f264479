# @package _global_
# The study's Figures 3 and 4 at a tenth of its episode counts: fixed α, one long session of 1000-step
# episodes vs the schedule paper_fixed_small, value-SAC with the study's settings (sweeps/base/study_small.yaml).
#   python -m sacpipe.main +sweeps=study_small_fixed [seed=0] hydra.sweep.dir=outputs/study_small
# (+sweeps=study_small_fixed and +sweeps=study_small_auto share that folder; add
# hydra/launcher=joblib hydra.launcher.n_jobs=2 threads=1 to run two at a time; rerunning the
# command continues its unfinished runs from their checkpoints.)
defaults:
  - base/study_small
  - _self_

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      alpha: fixed
      schedule: single,paper_fixed_small
      seed: 0,1,2
