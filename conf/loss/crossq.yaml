# CrossQ (Bhatt et al., ICLR 2024): batch-renormalized critics and actor, no target networks, the
# actor and α updated every 3rd update, Adam β = (0.5, 0.999), α at optim.actor_lr (1e-3), as the
# authors' code and SBX run it (sacpipe/losses/crossq/). The paper's critics: [2048, 2048].
defaults:
  - /schema_loss_crossq@_here_
  - _self_
gamma: 0.99
loss_function: l2
num_qvalue_nets: 2
critic_hidden_sizes: [256, 256]
policy_delay: 3
adam_betas: [0.5, 0.999]
renorm:
  momentum: 0.01
  eps: 0.001
  max_r: 3.0
  max_d: 5.0
  warmup_steps: 100000
