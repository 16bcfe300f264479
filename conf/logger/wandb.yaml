defaults:
  - /schema_logger@_here_
  - _self_
name: wandb
backends: [csv, wandb]
mode: offline   # no network needed; upload later with `wandb sync`
project: sacpipe
