# @package _global_
# Ant-v5, where a fall ends an episode (a termination, not bootstrapped) before the 1000-step time
# limit (a truncation, bootstrapped); docs/RESULTS.md reports 5 seeds at 50k and 100k env steps:
#   python -m sacpipe.main experiment=ant [seed=N]
#   python -m sacpipe.main --multirun experiment=ant seed=0,1,2,3,4 hydra/launcher=joblib threads=1
# The same SAC as experiment=halfcheetah (lr 1e-3, twin Q, auto α, UTD 1, batch 256, 2x256).
# The prefill is 10k random env steps, as on HalfCheetah: random Ant-v5 episodes last ~150-210
# steps on average (seeds 0-4: 52-66 episodes for 10,010-10,765 steps), so 10 episodes alone would
# store far fewer (prefill.min_steps: null, the default, counts episodes x steps). Published medians at 100k (10 seeds, v4, SimbaV2's CSVs):
# SAC 792, CrossQ 1,731.
defaults:
  - override /env: ant
  - override /alpha: auto

total_steps: 100000   # total_steps=300000 on the same sweep command trains its runs further
optim:
  actor_lr: 1.0e-3
  critic_lr: 1.0e-3
prefill:
  episodes: 10
  steps: 1000
  min_steps: null   # episodes x steps = 10k env steps, however many random episodes that takes
eval:
  every: 5000
  episodes: 5
checkpoint:
  every: 10000
