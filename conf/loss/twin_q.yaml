# SAC v2: twin Q-networks with target critics, no value network (sacpipe/losses/twin_q/loss.py).
# loss=twin_q_torchrl runs the same objective through TorchRL's SACLoss.
defaults:
  - /schema_loss_twin_q@_here_
  - _self_
gamma: 0.99
tau: 0.005
loss_function: l2
num_qvalue_nets: 2
