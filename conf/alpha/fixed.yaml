defaults:
  - /schema_alpha_fixed@_here_
  - _self_
value: 1.0
