# python -m sacpipe.evaluate checkpoint=PATH episodes=10 [video=true]
# The keys, their types and defaults: sacpipe.config.EvaluateConfig; their allowed values: sacpipe.validation.
defaults:
  - schema_evaluate
  - _self_
  - override hydra/job_logging: none
  - override hydra/hydra_logging: none
  - override hydra/help: evaluate   # --help: conf/hydra/help/evaluate.yaml

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
