# @package _global_
# Optuna search (hydra-optuna-sweeper, `pip install -e ".[optuna]"`) maximising the final
# deterministic eval return that sacpipe.main returns:
#   python -m sacpipe.main hparams_search=halfcheetah_optuna total_steps=100000 [hydra.sweeper.n_trials=40]
defaults:
  - override /hydra/sweeper: optuna
  - override /hydra/sweeper/sampler: tpe

hydra:
  mode: MULTIRUN
  sweep:
    subdir: trial${hydra.job.num}   # every trial is its own setting
  sweeper:
    direction: maximize
    study_name: sacpipe_halfcheetah
    storage: null
    n_trials: 20
    n_jobs: 1
    sampler:
      seed: 0
    params:
      optim.actor_lr: tag(log, interval(1e-4, 3e-3))
      optim.critic_lr: tag(log, interval(1e-4, 3e-3))
      buffer.batch_size: choice(128, 256, 512)
      loss.tau: interval(0.002, 0.02)
      alpha.target_entropy: interval(-12.0, -1.0)
