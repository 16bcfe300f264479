# The study's SAC (v1): soft value network V(s) with a moving-average target, twin Q-networks
# (sacpipe/losses/value_sac/loss.py, eq. 5-9).
defaults:
  - /schema_loss_value_sac@_here_
  - _self_
gamma: 0.99
tau: 0.005        # V_target follows V through SoftUpdate
loss_function: l2
num_qvalue_nets: 2
