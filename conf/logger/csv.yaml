defaults:
  - /schema_logger@_here_
  - _self_
name: csv
backends: [csv]
