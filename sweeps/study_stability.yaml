# @package _global_
# Is value-SAC stable at the study's settings? Value-SAC against twin-Q SAC with everything else the
# same (sweeps/base/study_small.yaml: lr 3e-4, 50 x 500 random prefill steps, auto alpha from 1), one
# session of 1000-step episodes to 150k env steps, with the collapse diagnostics logged
# (loss.diagnostics: targets, TD errors, the policy's log-std, gradient norms) and an eval every 5k.
#   python -m sacpipe.main +sweeps=study_stability [loss=value_sac] [seed=1] hydra.sweep.dir=outputs/study_stability
# 83-102 min per run on one thread here, two runs at a time on 2 cores (22-29 env steps/s); rerunning
# the command continues unfinished runs. Results: docs/RESULTS.md (none of 6 runs collapsed).
defaults:
  - base/study_small
  - _self_

total_steps: 150000
threads: 1
progress: false
alpha:
  init: 1.0
loss:
  diagnostics: true
eval:
  every: 5000

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      alpha: auto
      schedule: single
      loss: value_sac,twin_q
      seed: 0,1,2
