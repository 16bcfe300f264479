# @package _global_
# α mode × episode length × prefill size, crossed with 3 seeds: 2 × 4 × 3 settings, 72 jobs.
#   python -m sacpipe.main +sweeps=alpha_length_prefill hydra/launcher=joblib total_steps=100000
prefill:
  steps: 500   # episodes of at most 500 steps, as the study's

# Every setting is evaluated on 1000-step episodes (the MuJoCo envs' own length; set eval.max_episode_steps
# to another env's), so that the eval returns of runs trained on different episode lengths are on one scale.
eval:
  max_episode_steps: 1000

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      alpha: fixed,auto
      env.max_episode_steps: 30,100,500,1000
      prefill.episodes: 0,10,50
      seed: 0,1,2
