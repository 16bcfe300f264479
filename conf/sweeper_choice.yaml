# @package _global_
# sacpipe's sweeper (conf/hydra/sweeper/sacpipe.yaml): every job checked before the first runs, and
# --dry-run. In a file of its own, before hparams_search in conf/config.yaml's defaults list: of two
# overrides of a group, the later wins, so an Optuna search (hparams_search=...) keeps its own sweeper.
defaults:
  - override /hydra/sweeper: sacpipe
