# One session: episodes of env.max_episode_steps (the env's own limit by default) until total_steps.
defaults:
  - /schema_schedule@_here_
  - _self_
name: single
sessions:
  - {episodes: null, max_episode_steps: null, reset_alpha: false}
