defaults:
  - /schema_env@_here_
  - _self_
name: hopper
id: Hopper-v5
max_episode_steps: null   # the env's own: 1000 (a fall ends an episode earlier: a termination)
