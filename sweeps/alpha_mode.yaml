# @package _global_
# Fixed α = 1 vs auto α (the study's Figures 3 and 5), 3 seeds each.
#   python -m sacpipe.main +sweeps=alpha_mode [hydra/launcher=joblib] [total_steps=...]
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      alpha: fixed,auto
      seed: 0,1,2
