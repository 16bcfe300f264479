# @package _global_
# Episode length (the study's sessions compare 30, 100, 500 and 1000 steps), 3 seeds each.
#   python -m sacpipe.main +sweeps=episode_length [alpha=fixed] [hydra/launcher=joblib]
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      env.max_episode_steps: 30,100,500,1000
      seed: 0,1,2
