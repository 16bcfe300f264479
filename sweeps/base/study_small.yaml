# @package _global_
# What the two study_small sweeps share (sweeps/study_small_fixed.yaml, sweeps/study_small_auto.yaml):
# the study's HalfCheetah comparisons (Figures 3-7) at a tenth of its episode counts, to fit a CPU
# (docs/RESULTS.md): value-SAC with the study's settings (lr 3e-4, 50 x 500 random prefill steps),
# 175k env steps at most (the paper_auto_small schedule's length, prefill included).
# At these settings with auto alpha, value-SAC seed 0 collapsed at ~100-130k env steps and recovered;
# seeds 1-2, a rerun of seed 0 with later code and 3 twin-Q seeds did not (sweeps/study_stability.yaml,
# docs/RESULTS.md).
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
