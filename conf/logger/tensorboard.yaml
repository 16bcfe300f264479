defaults:
  - /schema_logger@_here_
  - _self_
name: tensorboard
backends: [csv, tensorboard]
