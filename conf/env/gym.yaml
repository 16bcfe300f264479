# Any continuous-action gymnasium id: env=gym env.id=Hopper-v5
defaults:
  - /schema_env@_here_
  - _self_
name: gym
id: ???
max_episode_steps: null
