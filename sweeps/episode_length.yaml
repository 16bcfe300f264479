# @package _global_
# Episode length (the study's sessions compare 30, 100, 500 and 1000 steps), 3 seeds each.
#   python -m sacpipe.main +sweeps=episode_length [alpha=fixed] [hydra/launcher=joblib]
# Every setting is evaluated on 1000-step episodes (the MuJoCo envs' own length; set eval.max_episode_steps
# to another env's), so that the eval returns of runs trained on different episode lengths are on one scale.
eval:
  max_episode_steps: 1000

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      env.max_episode_steps: 30,100,500,1000
      seed: 0,1,2
