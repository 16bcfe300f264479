# The study's validation task: pybullet's InvertedPendulumBulletEnv-v0, rebuilt on gymnasium
# (sacpipe/bullet_pendulum.py).
defaults:
  - /schema_env@_here_
  - _self_
name: inverted_pendulum_bullet
id: sacpipe/InvertedPendulumBullet-v0
max_episode_steps: null   # the registered limit: 1000
