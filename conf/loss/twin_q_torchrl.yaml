# SAC v2 through TorchRL's own SACLoss (vmapped functional Q copies): the reference that
# loss=twin_q (the same objective, sacpipe/losses/twin_q/loss.py) is checked and timed against.
defaults:
  - /schema_loss_twin_q_torchrl@_here_
  - _self_
name: twin_q_torchrl
gamma: 0.99
tau: 0.005
loss_function: l2
num_qvalue_nets: 2
