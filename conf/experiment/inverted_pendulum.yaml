# @package _global_
# InvertedPendulum-v5 to a deterministic eval return of 1000 in minutes on a CPU:
#   python -m sacpipe.main experiment=inverted_pendulum
# The learning test (tests/learning/test_pendulum.py) runs exactly this. The faster learning
# rates (1e-3 instead of the study's 3e-4) are what make the 15k-step budget enough.
defaults:
  - override /env: inverted_pendulum
  - override /alpha: auto

total_steps: 15000
prefill:   # the study's 50 random episodes (of at most 500 steps): the budget was measured with it
  episodes: 50
  steps: 500
  min_steps: 0   # 50 episodes however short (a random pendulum falls within ~10 steps), as measured
optim:
  actor_lr: 1.0e-3
  critic_lr: 1.0e-3
alpha:
  lr: 1.0e-3
eval:
  every: 1000
  episodes: 5
checkpoint:
  every: 5000
# One thread: as fast as two for these small networks here (66 vs 71 updates/s), and the budget
# above was measured with it (seeds 0, 1, 2 first reached 1000 at 10k, 9k and 14k env steps).
threads: 1
