# eq. 9: alpha learned toward a target entropy.
defaults:
  - /schema_alpha_auto@_here_
  - _self_
init: 1.0
target_entropy: null   # null: -dim(A)
lr: 3.0e-4
