# @package _global_
# The study's Figures 5, 6 and 7 at a tenth of its episode counts: auto α, one long session of 1000-step
# episodes vs the schedule paper_auto_small, value-SAC with the study's settings (sweeps/base/study_small.yaml).
#   python -m sacpipe.main +sweeps=study_small_auto [seed=0] hydra.sweep.dir=outputs/study_small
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
      alpha: auto
      schedule: single,paper_auto_small
      seed: 0,1,2
