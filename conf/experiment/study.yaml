# @package _global_
# The study's HalfCheetah experiment at its own scale (docs/RESULTS.md, "The study at full scale"):
# value-network SAC (2018a, eq. 5-9), auto α from 1 (alpha.init's default) reset at each session start, lr 3e-4 for actor,
# critics and V, a random prefill of 50 episodes x 500 steps, and Figure 6's sessions
# (500 x 1000, 5000 x 100, 1000 x 500 steps: 1.5M env steps after the prefill's 25k).
#   python -m sacpipe.main experiment=study                                  # Figure 6
#   python -m sacpipe.main experiment=study schedule=single                  # one long session, 1.5M steps
#   python -m sacpipe.main experiment=study alpha=fixed                      # Figure 4 (schedule=paper_fixed, ends at 825k)
# About 10 hours a run at ~40 env steps/s on one CPU thread.
defaults:
  - override /env: halfcheetah
  - override /loss: value_sac
  - override /alpha: auto
  - override /schedule: paper_${alpha}   # the study's sessions for the alpha chosen: paper_auto, paper_fixed

total_steps: 1525000   # the prefill's 25k plus 1.5M; a schedule that ends sooner ends the run
optim:
  actor_lr: 3.0e-4
  critic_lr: 3.0e-4
prefill:
  episodes: 50
  steps: 500
  min_steps: 0   # the study counts 50 episodes; on HalfCheetah none ends early, so 25k steps
eval:
  every: 25000
  episodes: 5
checkpoint:
  every: 25000
