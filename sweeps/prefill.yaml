# @package _global_
# Replay prefill by the uniformly random policy: 0, 10 and 50 episodes of 500 steps (the study: 50), 3 seeds.
#   python -m sacpipe.main +sweeps=prefill [hydra/launcher=joblib]
prefill:
  steps: 500   # episodes of at most 500 steps, as the study's

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      prefill.episodes: 0,10,50
      seed: 0,1,2
