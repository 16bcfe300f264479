# @package _global_
# The study's validation (sec. 4.1): pybullet's inverted pendulum, value-network SAC, fixed alpha = 1.
#   python -m sacpipe.main experiment=inverted_pendulum_bullet
# Seed 0's run (docs/RESULTS.md, Figure 1): deterministic eval first 1000 at 24k env steps, 1000 at
# every later evaluation but one (982.8 at 38k), 173 episodes. With the study's lr 3e-4 instead (an
# older seed-1 run) it peaked at 872 by 40k. tests/learning/test_bullet_pendulum.py runs this preset.
defaults:
  - override /env: inverted_pendulum_bullet
  - override /loss: value_sac
  - override /alpha: fixed

alpha:
  value: 1.0
total_steps: 40000
prefill:   # the study's 50 random episodes (of at most 500 steps): the budget was measured with it
  episodes: 50
  steps: 500
  min_steps: 0   # 50 episodes however short (a random pendulum falls within ~10 steps), as measured
optim:
  actor_lr: 1.0e-3
  critic_lr: 1.0e-3
eval:
  every: 2000
  episodes: 5
checkpoint:
  every: 10000
threads: 1
