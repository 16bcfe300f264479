defaults:
  - /schema_env@_here_
  - _self_
name: inverted_pendulum
id: InvertedPendulum-v5
max_episode_steps: null   # the env's own: 1000
