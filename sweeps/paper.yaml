# @package _global_
# The study's comparisons on HalfCheetah with value-SAC: fixed α = 1 vs auto α (Figures 3, 5), each
# with one long session and with the study's session schedules (paper_fixed: Figure 4, paper_auto:
# Figures 6, 7); the full cross product, so 6 settings × 3 seeds.
#   python -m sacpipe.main +sweeps=paper [total_steps=...] [hydra/launcher=joblib]
defaults:
  - override /env: halfcheetah
  - override /loss: value_sac

optim:   # the study's settings, not sacpipe's defaults
  actor_lr: 3.0e-4
  critic_lr: 3.0e-4
prefill:
  episodes: 50
  steps: 500

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      alpha: fixed,auto
      schedule: single,paper_fixed,paper_auto
      seed: 0,1,2
