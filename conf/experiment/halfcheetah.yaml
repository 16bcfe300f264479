# @package _global_
# HalfCheetah-v5 at the sample efficiency of the best published SAC curves (docs/RESULTS.md):
#   python -m sacpipe.main experiment=halfcheetah [seed=N]
#   python -m sacpipe.main --multirun experiment=halfcheetah seed=0,1,2 hydra/launcher=joblib
# What differs from the study's SAC (lr 3e-4, 50 x 500 random prefill steps): the learning rates
# of actor and critics are 1e-3 (as in Tianshou's MuJoCo SAC), and the random prefill is 10k steps
# in full 1000-step episodes; both are also sacpipe's defaults, so that `env=halfcheetah alpha=auto`
# trains this SAC (for 1M steps). The rest is the default too: twin Q, auto α (lr 3e-4, target
# entropy -|A|), UTD 1, batch 256, 2x256 networks, tau 0.005, gamma 0.99. Written out here so that
# the preset stays what docs/RESULTS.md measured if a default changes.
defaults:
  - override /env: halfcheetah
  - override /alpha: auto

total_steps: 300000
optim:
  actor_lr: 1.0e-3
  critic_lr: 1.0e-3
prefill:
  episodes: 10
  steps: 1000
eval:
  every: 10000
  episodes: 5
checkpoint:
  every: 10000
