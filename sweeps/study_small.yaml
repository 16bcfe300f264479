# @package _global_
# The study's HalfCheetah comparisons (Figures 3-7) at a tenth of its episode counts, to fit a CPU
# (docs/RESULTS.md): value-SAC with the study's settings (lr 3e-4, 50 x 500 random prefill steps),
# fixed alpha = 1 vs auto alpha in one long session of 1000-step episodes, and each alpha mode with
# its session schedule, 175k env steps at most (the paper_auto_small schedule's length, prefill
# included). The study paired fixed alpha with paper_fixed and auto with paper_auto, so the sweep
# is two commands into one sweep folder:
#   python -m sacpipe.main +sweeps=study_small alpha=fixed schedule=single,paper_fixed_small hydra.sweep.dir=outputs/study_small
#   python -m sacpipe.main +sweeps=study_small alpha=auto schedule=single,paper_auto_small hydra.sweep.dir=outputs/study_small
# add hydra/launcher=joblib hydra.launcher.n_jobs=2 threads=1 to run two at a time; rerunning a
# command continues its unfinished runs from their checkpoints.
defaults:
  - override /env: halfcheetah
  - override /loss: value_sac

optim:   # the study's settings, not sacpipe's defaults
  actor_lr: 3.0e-4
  critic_lr: 3.0e-4
prefill:
  episodes: 50
  steps: 500
total_steps: 175000
eval:
  every: 10000
checkpoint:
  every: 10000

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      seed: 0
